"""`hirlbench ...`: the command line."""

from __future__ import annotations

import json
import sys
from typing import Optional

import typer
from rich.console import Console
from rich.table import Table

from hirlbench.errors import HirlbenchError
from hirlbench.registry import KINDS

app = typer.Typer(
    help="hirlbench: a benchmark for realistic simulated teachers in human-interactive robot learning.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
dataset_app = typer.Typer(help="Inspect, validate and generate teaching datasets.", no_args_is_help=True)
app.add_typer(dataset_app, name="dataset")

from hirlbench.ui import console, err_console, fail, registry  # noqa: E402


def _describe(kind: str, spec) -> dict:
    row = {
        "kind": kind[:-1],
        "name": spec.name,
        "plugin": spec.plugin,
        "version": spec.version,
        "description": spec.description,
    }
    if kind in ("teachers", "learners"):
        row["family"] = spec.family
        row["params"] = dict(spec.params)
    if kind == "learners":
        row["batched"] = spec.batch_factory is not None
    elif kind == "tasks":
        row["backends"] = list(spec.backends)
        row["batch_backends"] = list(spec.batch_backends)
        row["gym_id"] = spec.gym_id
    elif kind == "metrics":
        row["metric_kind"] = spec.kind
        row["higher_is_better"] = spec.higher_is_better
    elif kind == "datasets":
        row["path"] = spec.path
        row["default"] = spec.default
    return row


@app.command("list")
def list_cmd(
    kind: Optional[str] = typer.Argument(None, help="teachers, learners, tasks, metrics or datasets (default: all)"),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON list of objects."),
) -> None:
    """List the registered teachers, tasks, metrics and datasets, with the plugin of each."""
    if kind is not None and kind not in KINDS:
        from hirlbench.registry import unknown_message

        fail(unknown_message("kind", kind, KINDS).split(" (see")[0])
    reg = registry()
    kinds = [kind] if kind else list(KINDS)
    rows = [_describe(k, spec) for k in kinds for spec in reg.items(k)]
    if as_json:
        print(json.dumps(rows, indent=2, default=str))
        return
    for k in kinds:
        table = Table(title=k, title_justify="left", show_lines=False)
        for col in ("name", "plugin", "version", "description"):
            table.add_column(col, overflow="fold")
        for spec in reg.items(k):
            table.add_row(spec.name, spec.plugin, str(spec.version), spec.description)
        console.print(table)


def _register_commands() -> None:
    """Commands that live next to the code they drive register themselves here."""
    from hirlbench import cli_bench, cli_dataset, cli_plugins, cli_predict, cli_teach

    for module in (cli_dataset, cli_predict, cli_bench, cli_plugins, cli_teach):
        module.register(app, dataset_app)


_register_commands()


def main() -> None:
    """Console-script entry point: every :class:`HirlbenchError` becomes one sentence and exit code 2."""
    try:
        app()
    except HirlbenchError as exc:
        err_console.print(f"[bold red]error:[/] {exc}", highlight=False, soft_wrap=True)
        sys.exit(2)
    except KeyboardInterrupt:
        err_console.print("interrupted; finished records are kept, rerun with --resume to continue")
        sys.exit(130)


if __name__ == "__main__":  # pragma: no cover
    main()
