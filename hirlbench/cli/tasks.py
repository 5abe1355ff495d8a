"""`hirlbench tasks check`: run the self-checks task plugins declare (``TaskSpec.check``)."""

from __future__ import annotations

import json
from typing import List

import typer

from hirlbench.ui import console, err_console, progress, registry


def check(
    task: List[str] = typer.Argument(None, help="Tasks to check (default: every registered task)."),
    moves: int = typer.Option(2000, "--moves", min=1, max=10_000_000, help="Random moves per check."),
    seed: int = typer.Option(0, "--seed", min=0, help="Seed of the random moves."),
    as_json: bool = typer.Option(False, "--json", help="Print the rows as a JSON list."),
) -> None:
    """Check each task's backends against each other (e.g. the batched grid against the single envs).

    Exit code 0: every check passed; 1: some check failed (its row says what differed);
    2: an unknown task name.
    """
    from hirlbench.plugin.registry import run_self_check

    reg = registry()
    specs = [reg.task(name) for name in task] if task else reg.items("tasks")
    rows: list[dict] = []
    with progress(transient=True) as bar:
        job = bar.add_task("checking tasks", total=len(specs))
        for spec in specs:
            bar.update(job, description=f"checking {spec.name}")
            if spec.check is None:
                rows.append({"task": spec.name, "plugin": spec.plugin, "check": "declares no self-check", "ok": None})
            else:
                for row in run_self_check(spec, moves=moves, seed=seed):
                    rows.append({"task": spec.name, "plugin": spec.plugin, **row})
            bar.advance(job)
    failed = [r for r in rows if r["ok"] is False]
    if as_json:
        print(json.dumps(rows, indent=2))
    else:
        from rich.table import Table

        table = Table(title=f"hirlbench tasks check ({moves} moves per check, seed {seed})", title_justify="left")
        for col in ("task", "check", "ok", "measured"):
            table.add_column(col, overflow="fold")
        for r in rows:
            measured = ", ".join(f"{k} {v}" for k, v in r.items() if k not in ("task", "plugin", "check", "ok"))
            ok = {True: "[green]ok[/]", False: "[bold red]FAILED[/]", None: "-"}[r["ok"]]
            table.add_row(r["task"], r["check"], ok, measured)
        console.print(table)
    if failed:
        err_console.print(f"{len(failed)} check(s) failed: " + "; ".join(f"{r['task']}: {r['check']}" for r in failed),
                          highlight=False, soft_wrap=True)
        raise typer.Exit(1)
