"""`hirlbench run`: the main job (fit, deploy, score; records, leaderboard and figures)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, List, Optional

import typer

from hirlbench.cli.choices import Backend, Decision, Executor, FitRows, default_backend, split_tasks, tasks_help
from hirlbench.sim.guard import DEFAULT_DECISION_TIME_LIMIT_S
from hirlbench.ui import console, err_console, fail, progress, registry


def _load_params(params_file: Optional[Path], teachers: list[str]) -> dict[str, dict]:
    """--params FILE (read by the one params-file reader, tune's): teacher -> params."""
    if params_file is None:
        return {}
    from hirlbench.fit.tune import TuneError, read_params_file

    try:
        owner, params = read_params_file(params_file)
    except TuneError as exc:
        fail(str(exc))
    if owner is not None:
        if owner not in teachers:
            fail(f"--params file {str(params_file)!r} is for teacher {owner!r}, which is not in this run")
        return {owner: params}
    if len(teachers) == 1:
        return {teachers[0]: params}
    fail(f"--params file {str(params_file)!r} must be a `hirlbench tune` result or, with one --teacher, a JSON object of parameters")


def run(
    teacher: List[str] = typer.Option([], "--teacher", "-t", help="Teacher to run (repeatable)."),
    all_teachers: bool = typer.Option(False, "--all", help="Run every registered teacher."),
    exclude: List[str] = typer.Option([], "--exclude", help="With --all: leave this teacher out (repeatable)."),
    learner: List[str] = typer.Option([], "--learner", "-l", help="Learner every teacher teaches (repeatable; default: the first registered learner, `hirlbench list learners`)."),
    all_learners: bool = typer.Option(False, "--all-learners", help="Every registered learner."),
    tasks: Optional[str] = typer.Option(None, "--tasks", metavar="TASK[,TASK...]", help=tasks_help()),
    sessions: int = typer.Option(30, "--sessions", min=1, help="Sessions per teacher and task."),
    seed: int = typer.Option(0, "--seed", min=0, help="Root seed (same seed, same numbers, whatever --jobs)."),
    dataset: Optional[str] = typer.Option(None, "--dataset", help="Dataset name or file (default: the bundled hirl-synth-v2)."),
    decision: Decision = typer.Option(Decision.argmax, "--decision", help="Learned teachers: argmax (the paper's), sample, or argmax,sample for both."),
    params_file: Optional[Path] = typer.Option(None, "--params", help="Teacher parameters (a `hirlbench tune` result)."),
    backend: Backend = typer.Option(default_backend(), "--backend", help="The tasks' simulator (`hirlbench list tasks --json` shows each task's backends)."),
    jobs: int = typer.Option(1, "--jobs", "-j", min=1, help="Worker processes."),
    executor: Executor = typer.Option(Executor.loky, "--executor", help="loky (this machine) or dask (a Dask cluster, with --scheduler)."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="Dask scheduler address (with --executor dask)."),
    out: Path = typer.Option(Path("hirlbench-results"), "--out", help="Output folder (hirlbench's own: a folder with other files is refused without --force)."),
    resume: bool = typer.Option(False, "--resume", help="Keep finished records and run only what is missing (same seed and dataset only)."),
    no_compile: bool = typer.Option(False, "--no-compile", help="Deploy the fitted scikit-learn model itself (slow; same numbers)."),
    folds: int = typer.Option(5, "--folds", min=2, help="Cross-fitting folds over participants: each fold's model meets only the fold's held-out people."),
    fit_rows: FitRows = typer.Option(FitRows.decision, "--fit-rows", help="Fit deployed models on decision points (default) or on all rows (the paper's)."),
    force: bool = typer.Option(False, "--force", help="Write into --out even if it holds files hirlbench did not write."),
    decision_time_limit: float = typer.Option(DEFAULT_DECISION_TIME_LIMIT_S, "--decision-time-limit", min=0.001,
                                              help="Seconds one teacher decision may take before that teacher's session fails."),
    as_json: bool = typer.Option(False, "--json", help="Print the run's summary and leaderboard rows as one JSON object (tables are not printed)."),
) -> None:
    """The main job: fit, deploy, score; records, leaderboard and figures in --out.

    Exit code 0: every session ran; 1: some teacher's plugin failed (its sessions hold error
    records, the others ran and the leaderboard marks it failed); 2: a mistake in the request,
    reported before anything was written.
    """
    from hirlbench.run.execute import RunConfig, run_benchmark

    reg = registry()
    for name in exclude:
        reg.teacher(name)
    names = reg.names("teachers") if all_teachers else list(dict.fromkeys(teacher))
    names = [n for n in names if n not in exclude]
    if not names:
        fail("name at least one --teacher (or --all); `hirlbench list teachers` shows them")
    for name in names:
        reg.teacher(name)
    learners = reg.names("learners") if all_learners else list(dict.fromkeys(learner or [reg.default_learner()]))
    for name in learners:
        reg.learner(name)
    task_list = split_tasks(tasks)
    if backend is None:
        fail("no registered task declares a backend; `hirlbench plugins` shows what loaded")
    config = RunConfig(
        teachers=names, tasks=task_list, sessions=sessions, seed=seed, dataset=dataset,
        decision=decision.value, params=_load_params(params_file, names), backend=backend.value, jobs=jobs,
        executor=executor.value, scheduler=scheduler, out=out, resume=resume, compiled=not no_compile,
        folds=folds, fit_rows=fit_rows.value, force=force, decision_time_limit_s=decision_time_limit, learners=learners,
    )
    reported: dict = {}
    with progress() as bar:
        task_id = bar.add_task("checking inputs, fitting teachers", total=None)

        def start(total: int) -> None:
            bar.update(task_id, description="teaching sessions", total=total, completed=0)

        gathered: list = []

        def gather(records) -> None:  # the records as the run merges them: no second read of the file
            from hirlbench.report.leaderboard import gather_records

            gathered.append(gather_records(records))

        def finish() -> None:  # under the folder's lock: the leaderboard is part of the run's output
            bar.stop()
            reported.update(_report(out, seed, quiet=as_json, gathered=gathered[0] if gathered else None))

        summary = run_benchmark(config, on_start=start, on_done=lambda n: bar.advance(task_id, n), on_finish=finish,
                                on_records=gather)
    if as_json:
        print(json.dumps({**summary, "leaderboard": reported}, indent=2, default=str))
    for note in summary["notes"]:
        err_console.print(f"note: {note}", highlight=False)
    err_console.print(
        f"{summary['sessions_run']} sessions run, {summary['sessions_skipped']} already done, "
        f"{summary['seconds']} s; records: {summary['records']}",
        highlight=False,
    )
    if summary["failures"]:
        for f in summary["failures"]:
            err_console.print(
                f"[bold red]failed:[/] teacher {f['teacher']!r} of plugin {f['plugin']!r} in {f['sessions']} "
                f"session(s): {f['reason']}",
                highlight=False, soft_wrap=True,
            )
        raise typer.Exit(1)


def _report(out: Path, seed: int, quiet: bool = False, gathered: Any = None) -> dict:
    """Build the leaderboard from the folder's records (or what :func:`gather_records` already
    gathered of them); print Table I and the tables unless ``quiet``."""
    from hirlbench.report.leaderboard import build_leaderboard, gather_records, print_tables, stream_records

    if gathered is None:
        gathered = gather_records(stream_records(out))  # one streamed pass; sessions kept as metrics + trace
    if not quiet:
        _print_table_one(gathered.predictive)
    result = build_leaderboard(gathered, out, seed=seed)
    if not quiet:
        print_tables(result["rows"], console)
        console.print(f"leaderboard and figures written to {out}/", highlight=False)
    return leaderboard_report(result)


def leaderboard_report(result: dict) -> dict:
    """What ``--json`` prints of a built leaderboard: its files and the rows of leaderboard.json."""
    files = {k: str(v) for k, v in result.items() if isinstance(v, Path)}
    return {"files": files, "rows": json.loads(Path(files["json"]).read_text())}


def _print_table_one(records: list[dict]) -> None:
    """The paper's Table I (grouped protocol) from the predictive records."""
    from rich.table import Table

    preds = [r for r in records if r.get("kind") == "predictive"]
    if not preds:
        return
    first = preds[0]
    table = Table(title=f"Table I: predicting human teaching decisions ({first['protocol']} protocol, "
                        f"cross-fitted over {first.get('folds')} folds of participants: out-of-fold scores)",
                  title_justify="left")
    for col in ("model", "class", "precision", "recall", "F1"):
        table.add_column(col, justify="left" if col in ("model", "class") else "right")
    from hirlbench.sim.teaching import LABELS

    from hirlbench.cli.evaluate import short_label

    headline = registry().headline("predictive")
    for rec in preds:
        for i, cls in enumerate(LABELS):  # the paper's order: nothing, demonstration, feedback
            m = rec["per_class"][cls]
            table.add_row(rec["teacher"] if i == 0 else "", cls, f"{m['precision']:.2f}", f"{m['recall']:.2f}", f"{m['f1']:.2f}")
        sd = rec.get("fold_macro_f1_sd")
        table.add_row("", short_label(headline) + (f" (sd over folds {sd:.2f})" if sd is not None else ""), "", "",
                      f"{rec[headline.name]:.{headline.digits}f}", end_section=True)
    console.print(table)

