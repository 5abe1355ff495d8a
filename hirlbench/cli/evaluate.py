"""`hirlbench evaluate`: fit learned teachers and score them per protocol (the paper's Table I)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Optional

import typer
from hirlbench.cli.choices import FeatureSet, Protocol
from hirlbench.report.tables import table_one
from hirlbench.ui import console, err_console, fail, progress, registry

PROTOCOL_HELP = "paper (random 80/20 over timesteps, as the paper), grouped (participants held out), decision (grouped, decision points only) or all"


def _user_errors() -> tuple[type[BaseException], ...]:
    from hirlbench.data.errors import DatasetError
    from hirlbench.errors import ParamsError
    from hirlbench.fit.evaluate import EvaluationError
    from hirlbench.plugin.registry import UnknownNameError
    from hirlbench.ui import UserError

    return (DatasetError, EvaluationError, ParamsError, UnknownNameError, UserError)


def _protocols(protocols: list[str]) -> list[str]:
    from hirlbench.fit.evaluate import PROTOCOLS, check_protocol

    if "all" in protocols:
        return list(PROTOCOLS)
    return [check_protocol(p) for p in dict.fromkeys(protocols or ["grouped"])]


def _learned_specs(names: list[str], all_learned: bool) -> list[Any]:
    from hirlbench.fit.evaluate import EvaluationError

    reg = registry()
    learned = [s for s in reg.items("teachers") if s.family == "learned"]
    if all_learned:
        return learned
    if not names:
        raise EvaluationError("name at least one --teacher (or pass --all for every learned teacher)")
    specs = []
    for name in dict.fromkeys(names):
        spec = reg.teacher(name)
        if spec.family != "learned":
            raise EvaluationError(
                f"teacher {name!r} is {spec.family}: only learned teachers have a decision model to fit "
                f"(learned: {', '.join(s.name for s in learned)})"
            )
        specs.append(spec)
    return specs


def _params_by_teacher(files: list[Path], specs: list[Any], features: str | None = None) -> dict[str, dict]:
    """Params per teacher (:func:`hirlbench.plugin.params.params_by_teacher`), checked before any fit;
    ``features``: the ``features`` param of every teacher (``--features``; None: as the params say)."""
    from hirlbench.fit.evaluate import resolve_params
    from hirlbench.plugin.params import params_by_teacher

    out = params_by_teacher(files, [s.name for s in specs])
    for spec in specs:
        if features is not None:
            out[spec.name] = {**out[spec.name], "features": features}
        resolve_params(spec, out[spec.name])  # an unknown parameter fails before any fit
    return out


def evaluate(
    teacher: list[str] = typer.Option([], "--teacher", "-t", help="A learned teacher (repeat for several)."),
    all_learned: bool = typer.Option(False, "--all", help="Every registered learned teacher."),
    protocol: list[Protocol] = typer.Option([Protocol("grouped")], "--protocol", help=PROTOCOL_HELP + " (repeatable); grouped is the leaderboard's headline."),
    dataset: Optional[str] = typer.Option(None, "--dataset", help="A registered dataset name or a file/folder path (default: the bundled dataset)."),
    seed: int = typer.Option(0, "--seed", min=0, help="Seed of the split and of the models."),
    folds: int = typer.Option(5, "--folds", min=2, help="Cross-fitting folds over participants (grouped, decision)."),
    params: list[Path] = typer.Option([], "--params", help="JSON params file: `hirlbench tune` output or a plain mapping (repeatable)."),
    features: Optional[FeatureSet] = typer.Option(None, "--features", help="Feature set of every --teacher (its `features` param): paper (the six, the default) or history (the six + the session's history; docs/teachers-learned.md)."),
    as_json: bool = typer.Option(False, "--json", help="Print the records as a JSON list."),
) -> None:
    """Fit learned teachers and score them: per-class precision/recall/F1 (the paper's Table I)."""
    try:
        from hirlbench.data.catalog import open_dataset
        from hirlbench.fit.evaluate import (
            constant_rate_record, content_demo_move_accuracy, content_valence_agreement, fit_and_score, generator_record,
        )

        protocols = _protocols([p.value for p in protocol])
        specs = _learned_specs(teacher, all_learned)
        overrides = _params_by_teacher(params, specs, None if features is None else features.value)
        data = open_dataset(dataset)
        records = []
        valence: dict[str, dict] = {}  # by content option: the same cross-fitted content for every model
        demo_moves: dict | None = None  # the demonstration options, the same for every model
        with progress(transient=True) as bar:
            task = bar.add_task("evaluating", total=len(specs) * len(protocols))
            for proto in protocols:
                for spec in specs:
                    bar.update(task, description=f"{spec.name} / {proto}")
                    fit = fit_and_score(spec, data, proto, seed, params=overrides[spec.name] or None, folds=folds)
                    record, models = fit.record, fit.models
                    mode = getattr(models[0], "content", "model")
                    if mode not in valence:
                        valence[mode] = content_valence_agreement(models[0], data, seed, folds)
                    record["content_valence_agreement"] = valence[mode]["agreement"]
                    record["content_valence"] = valence[mode]
                    if demo_moves is None:
                        demo_moves = content_demo_move_accuracy(data, seed, folds)
                    demo_mode = getattr(models[0], "demo_content", "lookup")
                    record["content_demo_move_accuracy"] = demo_moves[demo_mode]
                    record["content_demo_moves"] = {"demo_content": demo_mode, **demo_moves}
                    records.append(record)
                    bar.advance(task)
                ceiling = generator_record(data, proto, seed, folds)
                if ceiling is not None:
                    records.append(ceiling)
                records.append(constant_rate_record(data, proto, seed, folds))
    except _user_errors() as exc:
        fail(str(exc))
    used = min((r["folds"] for r in records if r.get("folds")), default=folds)
    if used < folds:  # participant_folds gives a small study one fold per participant
        err_console.print(f"note: --folds {folds} reduced to {used}: the dataset has {used} participants",
                          highlight=False, soft_wrap=True)
    if as_json:
        print(json.dumps(records, indent=2))
        return
    for proto in protocols:
        console.print(table_one([r for r in records if r["protocol"] == proto], proto))
    if any(r["teacher"] == "generator" and r.get("reference") for r in records):
        console.print(
            "generator (ceiling): a predictor that knows the generating process's true decision "
            "probabilities (synthetic data only) - how far the features let any model get."
        )
    console.print(
        "constant_rate (baseline): the training folds' label shares as probabilities; nll is the "
        "log-loss per decision (nats), brier the multi-class Brier score, both lower-is-better: a model "
        "whose nll is not below constant_rate's has learned nothing about when people intervene."
    )
    for rec in records:
        if rec["sampler_fallback"]:
            console.print(f"note: {rec['teacher']} ({rec['protocol']}): " + "; ".join(rec["sampler_fallback"]))
