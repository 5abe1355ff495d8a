"""`hirlbench ...`: the command line."""

from __future__ import annotations

import sys

import typer

from hirlbench.errors import HirlbenchError

app = typer.Typer(
    help="hirlbench: a benchmark for realistic simulated teachers in human-interactive robot learning.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
groups = {
    "dataset": typer.Typer(help="Inspect, validate and generate teaching datasets.", no_args_is_help=True),
    "tasks": typer.Typer(help="Check that a task plugin's backends behave as its spec says.", no_args_is_help=True),
    "teach": typer.Typer(invoke_without_command=True),  # its callback is `hirlbench teach` itself
}
for _name, _group in groups.items():
    app.add_typer(_group, name=_name)

from hirlbench.cli import (  # noqa: E402  (each file is named after the command it holds)
    bench as cli_bench, check as cli_check, dataset as cli_dataset, evaluate as cli_evaluate, leaderboard as cli_leaderboard,
    list as cli_list, new as cli_new, plugins as cli_plugins, run as cli_run, tasks as cli_tasks, teach as cli_teach, tune as cli_tune,
)
from hirlbench.ui import err_console  # noqa: E402

#: every command, in the order of ``hirlbench --help``: (group, name, function); group None is the top level
COMMANDS = (
    (None, "list", cli_list.list_cmd),
    (None, "evaluate", cli_evaluate.evaluate),
    (None, "tune", cli_tune.tune),
    (None, "run", cli_run.run),
    (None, "leaderboard", cli_leaderboard.leaderboard),
    (None, "bench", cli_bench.bench),
    (None, "plugins", cli_plugins.plugins_cmd),
    (None, "check", cli_check.check),
    (None, "new", cli_new.new),
    ("teach", "init", cli_teach.init),
    ("teach", "pilot", cli_teach.pilot),
    ("dataset", "info", cli_dataset.info),
    ("dataset", "validate", cli_dataset.validate),
    ("dataset", "generate", cli_dataset.generate),
    ("tasks", "check", cli_tasks.check),
)

groups["teach"].callback(help=cli_teach.teach.__doc__)(cli_teach.teach)
for _group, _name, _fn in COMMANDS:
    (groups[_group] if _group else app).command(_name)(_fn)


def main() -> None:
    """Console-script entry point: every :class:`HirlbenchError` and every option the parser refuses
    (a value outside an option's choices, a missing argument) becomes one sentence and exit code 2."""
    # typer's click (vendored since typer 0.2x, the click package before): its UsageError and Abort
    usage_error = next(c for c in typer.BadParameter.__mro__ if c.__name__ == "UsageError")
    import warnings

    # joblib's loky restarts a worker whose memory grew (a fold's forests) and warns that "a worker
    # stopped while some jobs were given to the executor"; the jobs are resubmitted, nothing is lost
    warnings.filterwarnings("ignore", message="A worker stopped while some jobs were given to the executor")
    try:
        code = app(standalone_mode=False)
    except HirlbenchError as exc:
        err_console.print(f"[bold red]error:[/] {exc}", highlight=False, soft_wrap=True)
        sys.exit(2)
    except usage_error as exc:
        if type(exc).__name__ == "NoArgsIsHelpError":  # a bare group: its help, as click prints it
            exc.show()
            sys.exit(exc.exit_code)
        where = f" (see `{exc.ctx.command_path} --help`)" if exc.ctx is not None else ""
        message = " ".join(exc.format_message().replace("Value error, ", "").split())
        err_console.print(f"[bold red]error:[/] {message}{where}", highlight=False, soft_wrap=True)
        sys.exit(exc.exit_code)
    except (KeyboardInterrupt, typer.Abort):
        code = 130
    except OSError as exc:  # disk full, a file-size limit, a path that cannot be used: one sentence
        from hirlbench.errors import os_error_sentence

        message, exit_code = os_error_sentence(exc, sys.argv[1] if len(sys.argv) > 1 else "")
        err_console.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)
        sys.exit(exit_code)
    if code == 130:  # typer turns a KeyboardInterrupt into the return value 130, silently
        err_console.print("interrupted; the previous results are unchanged and finished records are kept, "
                          "rerun with --resume to continue", highlight=False)
    sys.exit(code if isinstance(code, int) else 0)

