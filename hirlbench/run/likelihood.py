"""Held-out per-decision likelihood of people's decisions under a teacher (``decision_nll``).

For every teacher of a run whose runtime object states its decision distribution (the optional
``decision_distribution(rows, recorded)``; docs/plugin-hooks.md) and every task: each person's
recorded session of the task is handed to the teacher of that person's fold — a learned
teacher's model fitted on the *other* folds, the content policy of the other folds — and the
stated probabilities of none / demonstration / feedback are read at every decision point (a row
that is not the continuation of a demonstration). ``decision_nll`` is
:func:`hirlbench.fit.scores.decision_nll` over all decision points of all people, pooled over
folds. Beside it every record carries ``constant_rate_nll``: the same for the training folds'
label shares at decision points (the baseline a model of *when* must beat).

One ``likelihood`` record per (teacher, params, task); docs/records.md.
"""

from __future__ import annotations

from hirlbench.errors import PluginError

from typing import Any, Sequence

import numpy as np
import pandas as pd

LABEL_CODE = {"none": 0, "demonstration": 1, "feedback": 2}


def decision_points(rows: pd.DataFrame) -> np.ndarray:
    """True at each row where the teacher decides (not a demonstration's second or later move)."""
    demo = rows["label"].astype(str).to_numpy() == "demonstration"
    ids = rows["demo_id"].astype(object).where(rows["demo_id"].notna(), "").to_numpy()
    same_sess = np.r_[False, rows["session_id"].astype(str).to_numpy()[1:] == rows["session_id"].astype(str).to_numpy()[:-1]]
    cont = demo & np.r_[False, demo[:-1]] & np.r_[False, ids[1:] == ids[:-1]] & same_sess
    return ~cont


def _sessions(frame: pd.DataFrame, task: str) -> list[tuple[str, pd.DataFrame]]:
    rows = frame[frame["task"] == task]
    return [(str(r["participant_id"].iloc[0]), r.sort_values(["episode", "step"], kind="stable"))
            for _, r in rows.groupby("session_id", sort=True)]


def likelihood_records(plans: Sequence[Any], dataset: Any, folds: list[list[str]], policies: list[dict],
                       tasks: Sequence[str], task_versions: dict[str, int], seed: int, done: set[str],
                       notes: list[str] | None = None) -> list[dict]:
    """The ``likelihood`` records of a run's teachers (those not in ``done``); see the module doc."""
    from hirlbench.data.judge import optimal_moves
    from hirlbench.fit.deploy import DeployedTeacher
    from hirlbench.fit.scores import decision_nll
    from hirlbench.plugin.manager import get_registry
    from hirlbench.run.keys import params_digest
    from hirlbench.run.records import provenance
    from hirlbench.sim.teaching import RecordedSession

    reg = get_registry()
    fold_of = {p: k for k, held in enumerate(folds) for p in held}
    frame = dataset.frame
    optimal = optimal_moves(reg, tasks)
    by_teacher: dict[tuple, dict[int, Any]] = {}
    for plan in plans:
        if plan.failure is not None:
            continue
        ident = (plan.name, plan.version, plan.family, params_digest(plan.params))
        by_teacher.setdefault(ident, {})
        if plan.family == "learned":
            by_teacher[ident].setdefault(plan.fold, plan)
        else:
            for k in range(len(folds)):
                by_teacher[ident].setdefault(k, plan)
    out = []
    for task in tasks:
        sessions = _sessions(frame, task)
        budgets = {}
        labels, points = [], []
        for pid, rows in sessions:
            mask = decision_points(rows)
            points.append(mask)
            labels.append(rows["label"].astype(str).map(LABEL_CODE).to_numpy()[mask])
            budgets[pid] = (int(rows["demo_budget"].iloc[0]), int(rows["feedback_budget"].iloc[0]))
        base = _constant_rate(sessions, labels, fold_of, len(folds))
        for (name, version, family, digest), per_fold in by_teacher.items():
            key = f"likelihood|{name}@{version}#{digest}|{task}@{task_versions[task]}|seed{seed}|data{dataset.sha256[:12]}"
            if key in done:
                continue
            probas = []
            try:
                for (pid, rows), mask in zip(sessions, points):
                    k = fold_of.get(pid)
                    plan = per_fold.get(k)
                    if plan is None:
                        raise LookupError(f"no model of fold {k}")
                    policy = policies[k][task]
                    if family == "learned":
                        teacher = DeployedTeacher(plan.predictor, policy, plan.decision)
                    else:
                        teacher = reg.teacher(name).build(**plan.params)
                    state = getattr(teacher, "decision_distribution", None)
                    if state is None:  # the teacher states no distribution: its row shows —
                        break
                    recorded = RecordedSession(task, optimal.get(task), *budgets[pid], extra={"content_policy": policy})
                    proba = np.asarray(state(rows, recorded), dtype=float)
                    if proba.shape != (len(rows), 3):
                        raise ValueError(f"decision_distribution returned shape {proba.shape} for {len(rows)} rows")
                    probas.append(proba[mask])
            except (ValueError, LookupError, NotImplementedError) as exc:
                if notes is not None:
                    notes.append(f"decision_nll of {name!r} on {task!r} not defined: {exc or type(exc).__name__}")
                continue
            except PluginError as exc:  # a plugin's model that fails here fails its sessions too, in the run
                if notes is not None:
                    notes.append(f"decision_nll of {name!r} on {task!r} not defined: {exc.reason}")
                continue
            if len(probas) < len(sessions):  # stopped at a teacher without decision_distribution
                continue
            y = np.concatenate(labels)
            out.append({
                **provenance(), "kind": "likelihood", "key": key,
                "run": {"seed": seed, "dataset": dataset.provenance()},
                "teacher": {"name": name, "version": version, "family": family, "params_digest": digest},
                "task": {"name": task, "version": task_versions[task]},
                "dataset": dataset.provenance(),
                "decision_nll": round(decision_nll(np.concatenate(probas), y), 6),
                "constant_rate_nll": round(base, 6),
                "n_decisions": int(len(y)),
                "n_people": len(sessions),
            })
    return out


def _constant_rate(sessions, labels, fold_of: dict, n_folds: int) -> float:
    """``decision_nll`` of the training folds' label shares at decision points, pooled over folds."""
    from hirlbench.fit.scores import decision_nll

    folds = np.array([fold_of.get(pid, -1) for pid, _ in sessions])
    P, Y = [], []
    for k in range(n_folds):
        train = [y for y, f in zip(labels, folds) if f != k]
        test = [y for y, f in zip(labels, folds) if f == k]
        if not train or not test:
            continue
        share = np.bincount(np.concatenate(train), minlength=3).astype(float)
        share /= share.sum()
        yt = np.concatenate(test)
        P.append(np.tile(share, (len(yt), 1)))
        Y.append(yt)
    return decision_nll(np.concatenate(P), np.concatenate(Y)) if P else float("nan")
