"""`hirlbench tune`: tune a learned teacher's parameters with Optuna (TPE); resumable."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from hirlbench.cli.choices import OBJECTIVE, TuneProtocol
from hirlbench.cli.evaluate import _learned_specs, _user_errors
from hirlbench.ui import console, fail, progress


def tune(
    teacher: str = typer.Option(..., "--teacher", "-t", help="The learned teacher to tune."),
    trials: int = typer.Option(50, "--trials", help="Total finished trials of the study (a rerun adds only the missing ones)."),
    objective: Optional[str] = typer.Option(None, "--objective", parser=OBJECTIVE, metavar="OBJECTIVE", help=OBJECTIVE.help("What to optimise: a predictive metric or realism (default: the headline predictive metric).")),
    protocol: TuneProtocol = typer.Option(TuneProtocol("grouped"), "--protocol", help="Whose training rows are tuned on (the test rows of `hirlbench evaluate` never are)."),
    storage: Optional[str] = typer.Option(None, "--storage", help="Optuna storage: an RDB URL (sqlite:///...) or a journal file path (default OUT/optuna-journal.log)."),
    out: Path = typer.Option(Path("hirlbench-results") / "tune", "--out", help="Folder for best-params-<teacher>.json and the default journal."),
    seed: int = typer.Option(0, "--seed", min=0, help="Seed of the sampler, the splits and the models."),
    dataset: Optional[str] = typer.Option(None, "--dataset", help="A registered dataset name or a file/folder path (default: the bundled dataset)."),
    as_json: bool = typer.Option(False, "--json", help="Print the best-params record as JSON."),
) -> None:
    """Tune a learned teacher's parameters with Optuna (TPE); resumable; writes the best params."""
    try:
        from hirlbench.data.catalog import open_dataset
        from hirlbench.fit.tune import get_objective, tune as run_tune

        from hirlbench.fit.tune import default_objective

        objective_name = objective if objective is not None else default_objective()
        get_objective(objective_name)
        spec = _learned_specs([teacher], False)[0]
        data = open_dataset(dataset)
        with progress(transient=True) as bar:
            task = bar.add_task(f"tuning {spec.name}", total=trials)
            result = run_tune(
                spec, data, trials, objective=objective_name, protocol=protocol.value, storage=storage,
                out_dir=out, seed=seed, on_trial=lambda done, total: bar.update(task, completed=done),
            )
    except _user_errors() as exc:
        fail(str(exc))
    if as_json:
        print(json.dumps(result, indent=2))
        return
    console.print(
        f"{result['teacher']}: best {result['objective']} {result['best_value']:.4f} "
        f"(trial {result['best_trial']}, {result['n_trials']} finished, {result['n_trials_this_run']} this run, "
        f"{result['n_failed']} failed) on protocol {result['protocol']}",
        highlight=False,
    )
    table = Table(title="best params", title_justify="left")
    table.add_column("param")
    table.add_column("value")
    for key, value in result["params"].items():
        table.add_row(key, json.dumps(value))
    console.print(table)
    console.print(f"wrote {result['path']} (use it with `hirlbench evaluate --params`)", highlight=False)
