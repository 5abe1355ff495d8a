"""`hirlbench run`: the main job (fit, deploy, score; records, leaderboard and figures)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, List, Optional

import typer

from hirlbench.cli.choices import (
    BACKEND, Decision, Executor, FitRows, PluginIsolation, default_backend, split_choices, split_tasks, tasks_help,
)
from hirlbench.plugin.params import parse_assignments
from hirlbench.sim.guard import DEFAULT_DECISION_TIME_LIMIT_S
from hirlbench.ui import console, err_console, fail, progress, registry, stdout_to_stderr


def run(
    teacher: List[str] = typer.Option([], "--teacher", "-t", help="Teacher to run (repeatable)."),
    all_teachers: bool = typer.Option(False, "--all", help="Run every registered teacher."),
    exclude: List[str] = typer.Option([], "--exclude", help="With --all: leave this teacher out (repeatable)."),
    learner: List[str] = typer.Option([], "--learner", "-l", help="Learner every teacher teaches (repeatable; default: the first registered learner, `hirlbench list learners`)."),
    all_learners: bool = typer.Option(False, "--all-learners", help="Every registered learner."),
    tasks: Optional[str] = typer.Option(None, "--tasks", metavar="TASK[,TASK...]", help=tasks_help()),
    sessions: int = typer.Option(30, "--sessions", min=1, max=10**12, help="Sessions per teacher and task."),
    seed: int = typer.Option(0, "--seed", min=0, help="Root seed (same seed, same numbers, whatever --jobs)."),
    dataset: Optional[str] = typer.Option(None, "--dataset", help="Dataset name or file (default: the bundled hirl-synth-v2)."),
    decision: List[str] = typer.Option(["sample"], "--decision", metavar="<argmax|sample>[,...]", help="Learned teachers: sample (default: a label drawn from the calibrated probabilities) or argmax (the paper's); repeatable, or a comma list (argmax,sample) for both."),
    params_files: List[Path] = typer.Option([], "--params", help="JSON params file: a `hirlbench tune` result (for the teacher it names), {\"TEACHER\": {...}} per teacher, or a plain mapping (for every --teacher); repeatable, later files win (docs/plugin-hooks.md)."),
    param: List[str] = typer.Option([], "--param", metavar="TEACHER.NAME=VALUE", help="Set one teacher parameter, typed by its declared default (repeatable; wins over --params; `hirlbench list teachers --json` lists them)."),
    learner_param: List[str] = typer.Option([], "--learner-param", metavar="LEARNER.NAME=VALUE", help="Set one learner parameter (repeatable; `hirlbench list learners --json`)."),
    backend: Optional[str] = typer.Option(None, "--backend", parser=BACKEND, metavar="BACKEND", help=BACKEND.help("The tasks' simulator (default: the first task's reference backend).")),
    jobs: Optional[int] = typer.Option(None, "--jobs", "-j", min=1, help="Worker processes for the fold fits and the sessions (default: every core, at most 8; the records are the same for any number)."),
    executor: Executor = typer.Option(Executor.loky, "--executor", help="loky (this machine) or dask (a Dask cluster, with --scheduler)."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="Dask scheduler address (with --executor dask)."),
    out: Path = typer.Option(Path("hirlbench-results"), "--out", help="Output folder (hirlbench's own: a folder with other files is refused without --force)."),
    resume: bool = typer.Option(False, "--resume", help="Keep finished records and run only what is missing (same seed and dataset only)."),
    no_compile: bool = typer.Option(False, "--no-compile", help="Deploy the fitted scikit-learn model itself (slow; same numbers)."),
    folds: int = typer.Option(5, "--folds", min=2, help="Cross-fitting folds over participants: each fold's model meets only the fold's held-out people."),
    fit_rows: FitRows = typer.Option(FitRows.decision, "--fit-rows", help="Fit deployed models on decision points (default) or on all rows (the paper's)."),
    force: bool = typer.Option(False, "--force", help="Write into --out even if it holds files hirlbench did not write."),
    decision_time_limit: float = typer.Option(DEFAULT_DECISION_TIME_LIMIT_S, "--decision-time-limit", min=0.001,
                                              help="Seconds one call of a plugin may take (a teacher's decision; a learner's call, per session it serves) before its sessions fail."),
    reference: str = typer.Option("recorded", "--reference", metavar="recorded|fresh:N",
                                  help="The people realism compares with: the dataset's recorded people, each judged held-out (default), or, on a synthetic dataset only, N fresh people of its generator (a power study; docs/metrics-and-leaderboard.md)."),
    as_json: bool = typer.Option(False, "--json", help="Print the run's summary and leaderboard rows as one JSON object (tables are not printed)."),
    plugin_isolation: PluginIsolation = typer.Option(PluginIsolation.auto, "--plugin-isolation",
                                                     help="Run plugin teachers and learners in a child process that is killed past the time limit and cannot end the run: auto (plugins not built in), process (every plugin), none."),
) -> None:
    """The main job: fit, deploy, score; records, leaderboard and figures in --out.

    Exit code 0: every session ran; 1: a plugin's teacher or learner failed (its sessions hold
    error records, the others ran and the leaderboard marks it failed); 2: a mistake in the
    request, reported before anything was written.
    """
    from hirlbench.report.leaderboard import print_tables
    from hirlbench.report.tables import table_one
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
    backend = backend or default_backend()
    if backend is None:
        fail("no registered task declares a backend; `hirlbench plugins` shows what loaded")
    config = RunConfig(
        teachers=names, tasks=task_list, sessions=sessions, seed=seed, dataset=dataset,
        decision=split_choices(decision, Decision, "--decision"), params=_params(params_files, names, param, reg),
        backend=backend, jobs=jobs, executor=executor.value, scheduler=scheduler, out=out, resume=resume,
        compiled=not no_compile, folds=folds, fit_rows=fit_rows.value, force=force,
        decision_time_limit_s=decision_time_limit, learners=learners, plugin_isolation=plugin_isolation.value,
        reference=reference,
        learner_params=parse_assignments(learner_param, {n: reg.learner(n) for n in learners}, "--learner-param", "learner"),
    )
    with progress() as bar:
        with stdout_to_stderr(as_json):  # a plugin's prints never reach the JSON on stdout
            result = run_benchmark(config, _Bar(bar))
    report = leaderboard_report(result.leaderboard)
    if as_json:
        print(json.dumps({**result.as_dict(), "leaderboard": report}, indent=2, default=str))
    else:
        for proto in dict.fromkeys(r["protocol"] for r in result.predictive):
            console.print(table_one([r for r in result.predictive if r["protocol"] == proto], proto))
        print_tables(result.leaderboard["rows"], console)
        console.print(f"leaderboard and figures written to {out}/", highlight=False)
    for note in result.notes:
        err_console.print(f"note: {note}", highlight=False)
    err_console.print(
        f"{result.sessions_run} sessions run, {result.sessions_skipped} already done, "
        f"{result.seconds} s on {result.jobs} worker(s); records: {result.records}",
        highlight=False,
    )
    if result.failures:
        for f in result.failures:
            who = (f"learner {f['learner']!r} of plugin {f['plugin']!r} (taught by teacher {f['teacher']!r})"
                   if f.get("learner") else f"teacher {f['teacher']!r} of plugin {f['plugin']!r}")
            err_console.print(f"[bold red]failed:[/] {who} in {f['sessions']} session(s): {f['reason']}",
                              highlight=False, soft_wrap=True)
        raise typer.Exit(1)


def _params(files: list[Path], teachers: list[str], assignments: list[str], reg: Any) -> dict[str, dict]:
    """--params files then --param options as teacher -> params (only the teachers given parameters)."""
    from hirlbench.plugin.params import params_by_teacher

    merged = {name: dict(p) for name, p in params_by_teacher(files, teachers).items() if p}
    for name, p in parse_assignments(assignments, {n: reg.teacher(n) for n in teachers}, "--param").items():
        merged.setdefault(name, {}).update(p)
    return merged


class _Bar:
    """The run's progress on a rich progress bar: fitting first, then the sessions."""

    def __init__(self, bar: Any) -> None:
        self.bar = bar
        self.task = bar.add_task("checking inputs, fitting teachers", total=None)

    def start(self, total: int) -> None:
        self.bar.update(self.task, description="teaching sessions", total=total, completed=0)

    def advance(self, n: int) -> None:
        self.bar.advance(self.task, n)


def leaderboard_report(result: dict) -> dict:
    """What ``--json`` prints of a built leaderboard: its files and the rows of leaderboard.json."""
    files = {k: str(v) for k, v in result.items() if isinstance(v, Path)}
    return {"files": files, "rows": result["json_rows"]}
