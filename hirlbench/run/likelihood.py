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

The same for the sign of feedback: a teacher that also states ``valence_distribution(rows,
recorded)`` (P(+1 | it gives feedback at that row)) gets ``valence_nll``, the mean negative
log-likelihood of the people's +1 / −1 at their feedback rows
(:func:`hirlbench.fit.scores.valence_nll`), beside ``constant_valence_nll``, the training folds'
share of +1.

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
                       notes: list[str] | None = None, gamma: float | None = None) -> list[dict]:
    """The ``likelihood`` records of a run's teachers (those not in ``done``); see the module doc.

    ``gamma``: the run's learner's discount, which the importance oracles and B-Pref's skip read
    (``RecordedSession.gamma``)."""
    from hirlbench.data.judge import expert_outcomes, optimal_moves
    from hirlbench.fit.scores import decision_nll, valence_nll
    from hirlbench.plugin.manager import get_registry
    from hirlbench.run.keys import params_digest
    from hirlbench.run.records import provenance

    reg = get_registry()
    fold_of = {p: k for k, held in enumerate(folds) for p in held}
    frame = dataset.frame
    optimal = optimal_moves(reg, tasks)
    expert = expert_outcomes(reg, tasks)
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
        labels, points, signs, fb_rows = [], [], [], []
        for pid, rows in sessions:
            mask = decision_points(rows)
            points.append(mask)
            labels.append(rows["label"].astype(str).map(LABEL_CODE).to_numpy()[mask])
            fb = (rows["label"].astype(str) == "feedback").to_numpy()
            fb_rows.append(fb)
            signs.append(np.sign(rows["feedback_value"].to_numpy(dtype=float)[fb]).astype(int))
            budgets[pid] = (int(rows["demo_budget"].iloc[0]), int(rows["feedback_budget"].iloc[0]))
        base = _constant_rate(sessions, labels, fold_of, len(folds))
        base_valence = _constant_valence(sessions, signs, fold_of, len(folds))
        for (name, version, family, digest), per_fold in by_teacher.items():
            key = f"likelihood|{name}@{version}#{digest}|{task}@{task_versions[task]}|seed{seed}|data{dataset.sha256[:12]}"
            if key in done:
                continue
            stated = {}
            for what, method, shape in (("decision", "decision_distribution", 3), ("valence", "valence_distribution", None)):
                got = _stated(reg, name, family, per_fold, sessions, fold_of, policies, task, optimal, expert, gamma,
                              budgets, method, shape, notes)
                if got is not None:
                    stated[what] = got
            if not stated:  # states neither: its row shows —
                continue
            y = np.concatenate(labels)
            v = np.concatenate(signs)
            decision = stated.get("decision")
            valence = stated.get("valence")
            out.append({
                **provenance(), "kind": "likelihood", "key": key,
                "run": {"seed": seed, "dataset": dataset.provenance()},
                "teacher": {"name": name, "version": version, "family": family, "params_digest": digest},
                "task": {"name": task, "version": task_versions[task]},
                "dataset": dataset.provenance(),
                "decision_nll": None if decision is None else round(
                    decision_nll(np.concatenate([p[m] for p, m in zip(decision, points)]), y), 6),
                "constant_rate_nll": round(base, 6),
                "valence_nll": None if valence is None or not len(v) else round(
                    valence_nll(np.concatenate([p[m] for p, m in zip(valence, fb_rows)]), v), 6),
                "constant_valence_nll": None if base_valence != base_valence else round(base_valence, 6),
                "n_decisions": int(len(y)),
                "n_feedback": int(len(v)),
                "n_people": len(sessions),
            })
    return out


def _stated(reg, name, family, per_fold, sessions, fold_of, policies, task, optimal, expert, gamma, budgets,
            method: str, columns: int | None, notes) -> list[np.ndarray] | None:
    """Per person's session, the teacher's ``method`` (``decision_distribution`` or ``valence_distribution``)
    on it, by the teacher of that person's fold; None when the teacher has no such method or it is not defined."""
    from hirlbench.fit.deploy import DeployedTeacher
    from hirlbench.sim.teaching import RecordedSession

    what = {"decision_distribution": "decision_nll", "valence_distribution": "valence_nll"}[method]
    out = []
    try:
        for pid, rows in sessions:
            k = fold_of.get(pid)
            plan = per_fold.get(k)
            if plan is None:
                raise LookupError(f"no model of fold {k}")
            policy = policies[k][task]
            if family == "learned":
                teacher = DeployedTeacher(plan.predictor, policy, plan.decision)
            else:
                teacher = reg.teacher(name).build(**plan.params)
            state = getattr(teacher, method, None)
            if state is None:  # the teacher states no such distribution: its column shows —
                return None
            recorded = RecordedSession(task, optimal.get(task), *budgets[pid], extra={"content_policy": policy},
                                       expert=expert.get(task), gamma=gamma)
            proba = np.asarray(state(rows, recorded), dtype=float)
            want = (len(rows), columns) if columns else (len(rows),)
            if proba.shape != want:
                raise ValueError(f"{method} returned shape {proba.shape} for {len(rows)} rows")
            out.append(proba)
    except (ValueError, LookupError, NotImplementedError) as exc:
        if notes is not None:
            notes.append(f"{what} of {name!r} on {task!r} not defined: {exc or type(exc).__name__}")
        return None
    except PluginError as exc:  # a plugin's model that fails here fails its sessions too, in the run
        if notes is not None:
            notes.append(f"{what} of {name!r} on {task!r} not defined: {exc.reason}")
        return None
    return out


def _folds_held_out(sessions, values: list[np.ndarray], fold_of: dict, n_folds: int):
    """(training folds' values, fold k's values) of every fold k with both, the values of each
    person's session pooled."""
    folds = np.array([fold_of.get(pid, -1) for pid, _ in sessions])
    for k in range(n_folds):
        train = [v for v, f in zip(values, folds) if f != k]
        test = [v for v, f in zip(values, folds) if f == k]
        pooled, held = (np.concatenate(part) if part else np.zeros(0, int) for part in (train, test))
        if len(pooled) and len(held):
            yield pooled, held


def _constant_valence(sessions, signs, fold_of: dict, n_folds: int) -> float:
    """``valence_nll`` of the training folds' share of +1 among feedback signals, pooled over folds."""
    from hirlbench.fit.scores import valence_nll

    P, V = [], []
    for pooled, held in _folds_held_out(sessions, signs, fold_of, n_folds):
        P.append(np.full(len(held), float(np.mean(pooled > 0))))
        V.append(held)
    return valence_nll(np.concatenate(P), np.concatenate(V)) if P else float("nan")


def _constant_rate(sessions, labels, fold_of: dict, n_folds: int) -> float:
    """``decision_nll`` of the training folds' label shares at decision points, pooled over folds."""
    from hirlbench.fit.scores import decision_nll

    P, Y = [], []
    for pooled, yt in _folds_held_out(sessions, labels, fold_of, n_folds):
        share = np.bincount(pooled, minlength=3).astype(float)
        share /= share.sum()
        P.append(np.tile(share, (len(yt), 1)))
        Y.append(yt)
    return decision_nll(np.concatenate(P), np.concatenate(Y)) if P else float("nan")
