"""`hirlbench bench`: measure the speed ratios, or (with --throughput / --scaling) one task's throughput."""

from __future__ import annotations

import json
from typing import List, Optional

import typer

from hirlbench.ui import console, fail, progress, registry


def bench(
    as_json: bool = typer.Option(False, "--json", help="Print a JSON object."),
    vectorised_only: bool = typer.Option(False, "--vectorised-only", help="With --throughput: time only the batched loop (not one session at a time)."),
    quick: bool = typer.Option(False, "--quick", help="Fewer repetitions (a rough look in ~1 minute)."),
    throughput: bool = typer.Option(False, "--throughput", help="Instead of the ratios: sessions/s of batched kinematic sessions vs one at a time, per --teacher, on --task."),
    scaling: bool = typer.Option(False, "--scaling", help="Instead of the ratios: how the batched loop's time grows with sessions and session time limit, per --teacher, on --task."),
    task: Optional[str] = typer.Option(None, "--task", help="With --throughput/--scaling: the task (default: the first registered one)."),
    teacher: List[str] = typer.Option([], "--teacher", "-t", help="With --throughput/--scaling: a teacher (repeatable; default: the first scripted teacher)."),
    sessions: int = typer.Option(1000, "--sessions", min=1, help="With --throughput: batched sessions."),
    batch_size: int = typer.Option(1000, "--batch-size", min=1, help="With --throughput: sessions per lock-step batch."),
) -> None:
    """Measure the speed ratios (loop overhead, decision, kinematic, parallel, sessions/hour) and what limits each."""
    from hirlbench.tools.bench import run_bench

    reg = registry()
    if task is not None:
        reg.task(task)  # an unknown name raises with a suggestion, whatever else was asked
    for name in teacher:
        reg.teacher(name)
    if (task is not None or teacher) and not (throughput or scaling):
        fail("--task and --teacher choose what --throughput or --scaling measure; add one of them, or leave them out")
    if throughput or scaling:
        _task_throughput(task, teacher, sessions, batch_size, throughput=throughput, scaling=scaling, as_json=as_json,
                         vectorised_only=vectorised_only)
        return

    with progress(transient=True) as bar:
        bar.add_task("measuring (a few minutes)", total=None)
        result = run_bench(quick=quick)
    if as_json:
        print(json.dumps(result, indent=2))
        return
    from rich.table import Table

    a, lim = result["absolute"], result["limits"]
    host = result["host"]
    table = Table(title=f"hirlbench bench on {host['cpu_model'] or 'an unknown CPU'}, {host['cores']} cores, "
                        f"load at start {host['load_at_start']}", title_justify="left")
    for col in ("measure", "ratio", "target", "absolute", "what limits it (measured)"):
        table.add_column(col)
    table.add_row("(a) loop moves/s vs raw panda-gym steps/s", f"{result['loop_overhead']:.2f}x", ">= 500 moves/s",
                  f"{a['loop_moves_per_s']:.0f} vs {a['raw_panda_steps_per_s']:.0f}", lim["loop_overhead"])
    for name, v in a["decision_latency"].items():
        low, high = v["speedup_range"]
        table.add_row(f"(b) decision latency {name}", f"{v['speedup']:.0f}x", ">= 500x (worst forest)",
                      f"{v['sklearn_us']:.0f} us -> {v['compiled_us']:.1f} us ({'/'.join(v['backends'])}); "
                      f"{v['rounds']} rounds {low:.0f}-{high:.0f}x")
    table.add_row("(b) decision_speedup", f"{result['decision_speedup']:.0f}x", ">= 500x", "", lim["decision_speedup"])
    def rounds(key: str, fmt: str) -> str:
        low, high = result.get(f"{key}_range", (result[key], result[key]))
        return f"; {result.get('rounds', 1)} rounds {low:{fmt}}-{high:{fmt}}"

    for key, k in (("kinematic_speedup", a["kinematic"]), ("kinematic_speedup_scripted", a["kinematic_scripted"])):
        table.add_row(f"(c) kinematic vs pybullet sessions/s ({k['teacher']}, {k['task']})",
                      f"{result[key]:.0f}x", ">= 60x" if key == "kinematic_speedup" else ">= 300x",
                      f"{k['vectorised']['sessions_per_s']:.0f} vs {k['pybullet']['sessions_per_s']:.1f} (first round)"
                      + rounds(key, ".0f"), lim[key])
    p = a["parallel"]
    table.add_row(f"(d) {p['workers']} workers vs 1 (pybullet)", f"{result['parallel_speedup']:.2f}x", ">= 1.8x",
                  f"{p['one_worker_s']:.1f} s -> {p['n_workers_s']:.1f} s for {p['sessions']} sessions (first round)"
                  + rounds("parallel_speedup", ".2f"), lim["parallel_speedup"])
    h = a["sessions_per_hour"]
    table.add_row(f"(e) sessions/hour ({h['teacher']}, {h['task']}, kinematic, {h['workers']} workers)",
                  f"{result['sessions_per_hour']:,.0f}", ">= 4,000,000",
                  f"{h['sessions']} sessions in {h['seconds']:.1f} s (first round)" + rounds("sessions_per_hour", ",.0f"),
                  lim["sessions_per_hour"])
    f = a["kernel_first_call"]
    table.add_row("forest kernel first call", "", "", f"compile {f['compile_s']:.1f} s, from cache {f['cached_s']:.2f} s", "")
    console.print(table)


def _task_throughput(task, teachers, sessions, batch_size, *, throughput: bool, scaling: bool, as_json: bool,
                     vectorised_only: bool) -> None:
    """``--throughput`` / ``--scaling``: one row per teacher (and measure), as JSON lines or a table."""
    from hirlbench.tools.bench import measure_scaling, measure_throughput
    from hirlbench.ui import registry

    reg = registry()
    task = reg.task(task).name if task else reg.default_tasks()[0]
    names = [reg.teacher(t).name for t in teachers] or [next(s.name for s in reg.items("teachers") if s.family == "scripted")]
    rows = []
    with progress(transient=True) as bar:
        job = bar.add_task("measuring", total=len(names) * (throughput + scaling))
        for name in names:
            if throughput:
                rows.append({"measure": "throughput", **measure_throughput(
                    task, name, sessions, batch_size=batch_size,
                    backends=("vectorised",) if vectorised_only else ("vectorised", "kinematic", "pybullet"))})
                bar.advance(job)
            if scaling:
                rows.append({"measure": "scaling", **measure_scaling(task, name)})
                bar.advance(job)
    if as_json:
        print(json.dumps(rows, indent=2))
        return
    from rich.table import Table

    for row in rows:
        table = Table(title=f"{row['measure']}: {row['teacher']} on {row['task']}", title_justify="left")
        body = {k: v for k, v in row.items() if k not in ("measure", "teacher", "task")}
        table.add_column("measure")
        table.add_column("value", overflow="fold")
        for key, value in body.items():
            table.add_row(key, json.dumps(value) if isinstance(value, (dict, list)) else str(value))
        console.print(table)
