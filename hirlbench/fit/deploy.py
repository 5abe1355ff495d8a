"""Learned decision model + the paper's content policy -> a runtime teacher.

The decision model says *whether and how* to intervene; the content policy says *what*:

- feedback: the majority human label recorded for this (state, action), else for this state,
  else the progress rule (good iff the move is on a shortest path to the current target, i.e.
  it reduces the obstacle-aware grid distance to the goal; in free space exactly the moves that
  reduce the Euclidean distance);
- demonstration: a recorded human demonstration that started in this state, replayed, else a
  length drawn from a Gaussian fitted to the human demonstration lengths, with moves taken from
  the recorded demonstrations of the *most similar* state (same target index, nearest grid cell
  by city-block distance, ties to the lowest key), repeated or cut to that length; where state
  keys are not grid cells, moves drawn from the recorded demonstration moves' frequencies. Never
  expert paths: the paper's fallback is dataset-derived or random.

A policy is built per task (:func:`content_policies`): a state two tasks share answers from its
own task's sessions only. Every answer's source is counted in ``teacher.sources`` so a run can
report how often each fallback was used.
"""

from __future__ import annotations

from collections import Counter, defaultdict
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from hirlbench.sim.teaching import (
    DECISION_MODES, DEMONSTRATION, FEEDBACK, Demonstration, Feedback, SessionContext, StepContext,
)
MAX_DEMO_LENGTH = 12


@dataclass
class ContentPolicy:
    """What a learned teacher says when it intervenes, built from recorded sessions."""

    feedback_by_state_action: dict[tuple[str, int], int]
    feedback_by_state: dict[str, int]
    demos_by_state: dict[str, list[tuple[int, ...]]]
    demo_length_mean: float
    demo_length_sd: float
    label_share: dict[str, float] = field(default_factory=dict)  #: at decision points
    demo_action_share: tuple[float, ...] = (1 / 6,) * 6  #: frequencies of demonstrated moves

    @classmethod
    def from_frame(cls, frame: pd.DataFrame) -> "ContentPolicy":
        """Majority feedback labels, demonstrations by start state and the demo-length Gaussian."""
        fb = frame.loc[frame["label"] == "feedback", ["state_key", "action", "feedback_value"]]
        values = fb["feedback_value"].astype(int)
        by_sa = _majority(values.groupby([fb["state_key"], fb["action"].astype(int)]).sum())
        by_s = _majority(values.groupby(fb["state_key"]).sum())
        demos = frame.loc[frame["label"] == "demonstration", ["session_id", "demo_id", "state_key", "action"]]
        demos_by_state: dict[str, list[tuple[int, ...]]] = defaultdict(list)
        lengths = []
        for _, rows in demos.groupby(["session_id", "demo_id"], sort=True):
            actions = tuple(int(a) for a in rows["action"])
            demos_by_state[str(rows["state_key"].iloc[0])].append(actions)
            lengths.append(len(actions))
        from hirlbench.data.structure import decision_points

        # label frequencies at decision points: a demonstration counts once, at its start
        share = frame.loc[decision_points(frame), "label"].value_counts(normalize=True)
        moves = np.bincount(demos["action"].astype(int).to_numpy(), minlength=6)[:6].astype(float)
        return cls(
            feedback_by_state_action={(str(s), int(a)): v for (s, a), v in by_sa.items()},
            feedback_by_state={str(s): v for s, v in by_s.items()},
            demos_by_state=dict(demos_by_state),
            demo_length_mean=float(np.mean(lengths)) if lengths else 3.0,
            demo_length_sd=float(np.std(lengths)) if len(lengths) > 1 else 1.0,
            label_share={k: float(share.get(k, 0.0)) for k in ("none", "demonstration", "feedback")},
            demo_action_share=tuple((moves / moves.sum()).tolist()) if moves.sum() else (1 / 6,) * 6,
        )

    def feedback(self, env: Any, state: str, action: int) -> tuple[int, str]:
        """(value, source) for feedback on ``action`` in ``state``."""
        value = self.feedback_by_state_action.get((state, action))
        if value is not None:
            return value, "state_action"
        value = self.feedback_by_state.get(state)
        if value is not None:
            return value, "state"
        return (1 if action in env.optimal_actions() else -1), "progress"

    def demonstration(self, env: Any, state: str, rng: np.random.Generator, budget_left: int) -> tuple[list[int], str]:
        """(actions, source) for a demonstration starting in ``state``."""
        recorded = self.demos_by_state.get(state)
        if recorded:
            actions = list(recorded[int(rng.integers(len(recorded)))])
            return actions[: max(budget_left, 1)], "replay"
        n = int(round(rng.normal(self.demo_length_mean, self.demo_length_sd)))
        n = max(1, min(n, MAX_DEMO_LENGTH, budget_left))
        near = self._similar_state(state)
        if near is not None:
            recorded = self.demos_by_state[near]
            source = list(recorded[int(rng.integers(len(recorded)))])
            return [source[k % len(source)] for k in range(n)], "similar_state"
        return [int(a) for a in rng.choice(6, size=n, p=np.asarray(self.demo_action_share))], "random"

    def _similar_state(self, state: str) -> str | None:
        """The recorded demonstration start state nearest to ``state`` (same target), if keys are cells.

        Memoised per policy: the answer depends only on the key and the recorded starts.
        """
        memo = self.__dict__.setdefault("_similar_memo", {})
        if state not in memo:
            memo[state] = self._nearest_start(state)
        return memo[state]

    def _nearest_start(self, state: str) -> str | None:
        here = _parse_state(state)
        if here is None:
            return None
        best, best_d = None, None
        for key in sorted(self.demos_by_state):
            there = _parse_state(key)
            if there is None or there[1] != here[1]:
                continue
            d = sum(abs(a - b) for a, b in zip(here[0], there[0]))
            if best_d is None or d < best_d:
                best, best_d = key, d
        return best


def _parse_state(key: str) -> tuple[tuple[int, ...], str] | None:
    """``("i,j,k|g")`` -> ((i, j, k), "g"); None when the key is not a grid cell."""
    cell, _, target = str(key).partition("|")
    try:
        return tuple(int(v) for v in cell.split(",")), target
    except ValueError:
        return None


def content_policies(frame: pd.DataFrame) -> dict[str, ContentPolicy]:
    """One :class:`ContentPolicy` per task of ``frame``, each from that task's sessions only."""
    return {str(task): ContentPolicy.from_frame(rows) for task, rows in frame.groupby("task", sort=True)}


def _majority(net: pd.Series) -> dict:
    """Keys whose net label (sum of +1/-1) is non-zero -> its sign; ties have no majority."""
    net = net[net != 0]
    return {k: int(np.sign(v)) for k, v in net.items()}


@dataclass
class LearnedPlan:
    """A learned teacher's parts, shared by all its sessions: a predictor, a content policy, a decision mode.

    ``predictor``: ``predict_proba(X) -> (m, 3)`` and ``predict_labels(proba, X)`` /
    ``predict_label(proba, x)`` (a :class:`hirlbench.fit.compile.CompiledModel`).
    """

    predictor: Any
    policy: "ContentPolicy"
    decision: str = "argmax"


_HASH = np.array([0x9E3779B97F4A7C15, 0xC2B2AE3D27D4EB4F, 0x165667B19E3779F9,
                  0xD6E8FEB86659FD93, 0xFF51AFD7ED558CCD, 0xC4CEB9FE1A85EC53], dtype=np.uint64)


def predict_unique(predictor: Any, X: np.ndarray) -> np.ndarray:
    """``predictor.predict_proba(X)`` in one call on the distinct rows of ``X`` only.

    Sessions in lock-step often share a feature row (same step, budgets, cell); a row's
    probabilities do not depend on the other rows of the call, so predicting each distinct row
    once and spreading the answers back gives exactly ``predict_proba(X)``. Rows are grouped by a
    hash of their bytes and the grouping is verified (no collision can merge different rows).
    """
    if len(X) < 8 or X.shape[1] != len(_HASH):
        return predictor.predict_proba(X)
    with np.errstate(over="ignore"):
        h = (np.ascontiguousarray(X).view(np.uint64) * _HASH).sum(axis=1)
    _, first, inverse = np.unique(h, return_index=True, return_inverse=True)
    if len(first) > 0.9 * len(X) or not np.array_equal(X[first][inverse], X):
        return predictor.predict_proba(X)
    return np.asarray(predictor.predict_proba(X[first]))[inverse]


def decide_labels(predictor: Any, decision: str, X: np.ndarray, rngs: Any) -> np.ndarray:
    """The decided labels of feature rows ``X`` (one session each).

    ``argmax``: the fitted model's rule (for layered models the staged rule, stage 2 only where
    it matters); ``sample``: drawn from the predicted probabilities with one uniform per row from
    that row's session stream ``rngs[w]`` (the draw ``Generator.choice(3, p=p)`` makes).
    """
    if decision == "argmax":
        decide = getattr(predictor, "decide_labels", None)
        if decide is not None:
            return np.asarray(decide(X))
        proba = predict_unique(predictor, X)
        batch_labels = getattr(predictor, "predict_labels", None)
        if batch_labels is not None:
            return np.asarray(batch_labels(proba, X))
        return np.array([predictor.predict_label(proba[w : w + 1], X[w : w + 1]) for w in range(len(X))])
    from hirlbench.sim.rng import inverse_cdf

    proba = predict_unique(predictor, X)
    p = proba / proba.sum(axis=1, keepdims=True)
    return inverse_cdf(p, np.array([rng.random() for rng in rngs]))


class DeployedTeacher:
    """A fitted decision model deployed with the content policy.

    ``predictor`` is a :class:`hirlbench.fit.compile.CompiledModel` (or anything with
    ``predict_proba(X)`` and ``predict_label(proba)``). ``decision="argmax"`` takes the label the
    fitted model predicts (the paper's; for layered models the staged rule: intervene when
    P(intervene) >= 0.5, then demonstration when P(demonstration | intervene) >= 0.5);
    ``"sample"`` draws the label from the predicted probabilities.
    """

    def __init__(self, predictor: Any, policy: ContentPolicy, decision: str = "argmax"):
        if decision not in DECISION_MODES:
            raise ValueError(f"decision must be one of {DECISION_MODES}, got {decision!r}")
        self.predictor = predictor
        self.policy = policy
        self.decision = decision
        self.sources: Counter[str] = Counter()

    def reset(self, session_context: SessionContext) -> None:
        self.rng = session_context.rng
        self.sources = Counter()

    def decide(self, ctx: StepContext):
        label = int(decide_labels(self.predictor, self.decision, ctx.features.reshape(1, -1), [self.rng])[0])
        return answer(label, ctx, self.policy, self.rng, self.sources)

    def decision_distribution(self, rows: Any, recorded: Any) -> np.ndarray:
        """The fitted model's probabilities (``predict_proba``) at each recorded row's six features."""
        from hirlbench.data.features import compute_features

        proba = np.asarray(self.predictor.predict_proba(compute_features(rows)), dtype=float)
        return proba / proba.sum(axis=1, keepdims=True)

    @staticmethod
    def decide_batch(teachers: "list[DeployedTeacher]", batch: Any) -> dict[int, Any]:
        """:meth:`decide` for many sessions of one deployed model: one model call for all of them."""
        first = teachers[0]
        rngs = [t.rng for t in teachers] if first.decision == "sample" else None
        labels = decide_labels(first.predictor, first.decision, batch.features, rngs)
        out = {}
        for w in np.flatnonzero(labels).tolist():  # the content policy only where the decision asks for it
            t = teachers[w]
            decision = answer(int(labels[w]), batch.context(w), t.policy, t.rng, t.sources)
            if decision is not None:
                out[w] = decision
        return out


def answer(label: int, ctx: StepContext, policy: ContentPolicy, rng: np.random.Generator, sources: Counter) -> Any:
    """Turn a decided label into an answer with the content policy, within the budgets."""
    if label == DEMONSTRATION and ctx.demo_budget_left > 0:
        actions, source = policy.demonstration(ctx.env, ctx.state_key, rng, ctx.demo_budget_left)
        sources["demo_" + source] += 1
        return Demonstration(actions)
    if label == FEEDBACK and ctx.feedback_budget_left > 0:
        value, source = policy.feedback(ctx.env, ctx.state_key, ctx.learner_action)
        sources["feedback_" + source] += 1
        return Feedback(value)
    return None
