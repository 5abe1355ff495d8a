"""`hirlbench dataset info|validate|generate`."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from hirlbench.cli.choices import BACKEND, default_backend, split_tasks, tasks_help
from hirlbench.ui import console, fail, progress


def _open(name_or_path: Optional[str]):
    from hirlbench.data.catalog import open_dataset
    from hirlbench.data.errors import DatasetError
    from hirlbench.plugin.registry import UnknownNameError

    try:
        return open_dataset(name_or_path)
    except (DatasetError, UnknownNameError) as exc:
        fail(str(exc))


def info(
    dataset: Optional[str] = typer.Argument(None, help="A registered dataset name or a file/folder path (default: the bundled dataset)."),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON object."),
) -> None:
    """Rows, participants, sessions per task, label shares, budget use, session outcomes and
    teaching statistics (feedback valence and agreement, delays, bursts, timing by fifth)."""
    from hirlbench.data.judge import optimal_moves
    from hirlbench.data.summary import summarize
    from hirlbench.ui import registry

    ds = _open(dataset)
    optimal = optimal_moves(registry(), ds.frame["task"].unique())
    stats = {"dataset": ds.name, "path": ds.path, "sha256": ds.sha256, **summarize(ds.frame, optimal=optimal)}
    from hirlbench.teach.record import count_stopped

    stats = count_stopped(stats, ds.frame, ds.path)  # a teach folder: stopped sessions apart from Time
    if as_json:
        print(json.dumps(stats, indent=2, default=str))
        return
    console.print(f"[bold]{ds.name}[/]  {ds.path}\nsha256 {ds.sha256}")
    console.print(
        f"rows {stats['rows']:,}   participants {stats['participants']}   sessions {stats['sessions']}"
    )
    if "sessions_stopped" in stats:
        console.print(f"outcomes: Done {stats['outcomes']['Done']}, Time {stats['outcomes']['Time']}, "
                      f"stopped before their end {stats['sessions_stopped']} (server stopped or page closed)",
                      highlight=False)
    shares = stats["label_share"]
    console.print("labels: " + ", ".join(f"{k} {v:.1%}" for k, v in shares.items()))
    pos, agree = stats["feedback_positive_share"], stats["feedback_agrees_with_judged_move"]
    by_person = stats["feedback_positive_share_by_participant"]
    delay = stats["reaction_delay_s"]
    console.print(
        "feedback: "
        + (f"positive {pos:.1%}" if pos is not None else "none")
        + (f" (per participant q1 {by_person['q1']:.2f}, median {by_person['median']:.2f}, q3 {by_person['q3']:.2f})" if by_person else "")
        + (f"; agrees with the judged move {agree:.1%}" if agree is not None else "")
        + (f"; reaction delay median {delay['median']:.2f} s" if delay else ""),
        highlight=False,
    )
    for task, rates in stats["intervention_rate_by_fifth"].items():
        console.print(f"interventions per decision point by fifth of the session, {task}: "
                      + " ".join(f"{r:.3f}" for r in rates), highlight=False)
    per_task = stats.get("per_task", {})
    if per_task:
        table = Table(title="sessions per task", title_justify="left")
        cols = [c for c in next(iter(per_task.values())).keys()]
        table.add_column("task")
        for c in cols:
            table.add_column(c, justify="right")
        for task, row in per_task.items():
            table.add_row(task, *[_fmt(row[c]) for c in cols])
        console.print(table)


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.3g}"
    if isinstance(v, dict):
        return ", ".join(f"{k} {_fmt(x)}" for k, x in v.items())
    return str(v)


def validate(
    path: str = typer.Argument(..., help="A dataset file (Parquet or CSV) or folder."),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as a JSON object."),
) -> None:
    """Check a dataset file against schema v1: exit 0 and a one-line summary, or the error.

    The file is read in blocks of whole sessions (bounded memory, with a progress bar).
    """
    from hirlbench.data.catalog import resolve_dataset
    from hirlbench.data.stream import validate_file
    from hirlbench.ui import registry

    _name, file = resolve_dataset(path)
    known = registry().names("tasks")
    with progress(transient=True) as bar:
        job = bar.add_task(f"validating {file.name}", total=None)
        summary = validate_file(file, known, on_progress=lambda done, total: bar.update(job, completed=done, total=total))
    if as_json:
        print(json.dumps({"file": str(file), "valid": True, "schema": 1, **summary}, indent=2, default=str))
        return
    console.print(
        f"ok: {file} is valid schema v1: {summary['rows']:,} rows, "
        f"{summary['participants']} participants, {summary['sessions']} sessions, "
        f"tasks {', '.join(summary['tasks'])}",
        highlight=False,
        soft_wrap=True,
    )


def generate(
    out: Path = typer.Option(..., "--out", help="Output folder (created; existing files are replaced atomically)."),
    participants: int = typer.Option(30, "--participants", min=1, max=1_000_000, help="Number of persona participants."),
    seed: int = typer.Option(0, "--seed", min=0, help="Root seed; the same seed gives a byte-identical data file."),
    tasks: Optional[str] = typer.Option(None, "--tasks", metavar="TASK[,TASK...]", help=tasks_help()),
    backend: Optional[str] = typer.Option(None, "--backend", parser=BACKEND, metavar="BACKEND", help=BACKEND.help("The tasks' simulator (default: the first task's reference backend).")),
    jobs: int = typer.Option(1, "--jobs", min=1, help="Worker processes (results do not depend on it)."),
    teacher: str = typer.Option("persona", "--teacher", help="The scripted teacher playing the participants (persona_v1 reproduces hirl-synth-v1)."),
    rows_per_move: int = typer.Option(1, "--rows-per-move", min=1, max=50, help="Rows (frames) logged per move, as a study GUI sampling K frames per move would; every frame carries the move's label."),
    as_json: bool = typer.Option(False, "--json", help="Print the datacard as a JSON object."),
) -> None:
    """Generate a synthetic dataset folder: data file, datacard and checksum."""
    from hirlbench.data.generate import generate as run_generator
    from hirlbench.ui import registry

    from hirlbench.run.outdir import check_output_folder

    check_output_folder(out, force=True)  # a file, an unwritable place: one sentence before any work
    reg = registry()
    task_list = tuple(split_tasks(tasks))
    backend = backend or default_backend()
    if backend is None:
        fail("no registered task declares a backend; `hirlbench plugins` shows what loaded")
    for t in task_list:
        spec = reg.task(t)  # unknown names raise with a suggestion
        spec.check_backend(backend)
    reg.teacher(teacher)
    n = participants * len(task_list)
    with progress() as bar:
        job = bar.add_task("generating sessions", total=n)
        card = run_generator(
            out, participants=participants, seed=seed, tasks=task_list, backend=backend,
            teacher=teacher, jobs=jobs, on_session=lambda: bar.advance(job), rows_per_move=rows_per_move,
        )
    if as_json:
        print(json.dumps(card, indent=2, default=str))
        return
    share = card["calibration"]["label_share"]
    console.print(
        f"wrote {out}/{card['file']} ({card['summary']['rows']:,} rows, sha256 {card['sha256'][:12]}...): "
        f"none {share['none']:.1%}, demonstration {share['demonstration']:.1%}, feedback {share['feedback']:.1%}",
        highlight=False,
        soft_wrap=True,
    )

