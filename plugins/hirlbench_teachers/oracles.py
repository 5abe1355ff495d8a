"""Oracles after Torrey & Taylor (2013): early advising, importance advising and mistake
correcting with a perfect expert (docs/teachers-scripted.md)."""

from __future__ import annotations

from typing import Any

import numpy as np

from hirlbench import Demonstration, Feedback, SessionContext, StepContext


from hirlbench_teachers.recorded import (
    DISTRIBUTION_EPSILON,
    advise_labels,
    certain,
    importance as recorded_importance,
    learner_gamma,
    mixed_valence,
    recorded_rows,
)
from hirlbench_teachers.expert import (
    check_demo_length,
    advise_answers,
    expert_importance,
    expert_rollout,
    expert_tables,
    learner_importance,
)

_GOOD, _BAD = Feedback(+1), Feedback(-1)


def advise_batch(batch: Any, positions: np.ndarray, demo_length: int) -> dict:
    """:func:`advise` at the positions ``positions`` of a step batch, the "good" answers as one array test."""
    opt = batch.optimal_mask()[positions]
    good = opt[np.arange(len(positions)), batch.learner_action[positions]]
    fb_left = batch.feedback_budget_left[positions] > 0
    out = {int(w): _GOOD for w in positions[good & fb_left].tolist()}
    for w in positions[~good].tolist():
        answer = advise(batch.context(w), demo_length)
        if answer is not None:
            out[w] = answer
    return out


def advise(ctx: StepContext, demo_length: int):
    """The oracles' advice at this decision point (the same for all three oracles).

    * the learner's action is on a shortest path (in ``optimal_actions()``): ``Feedback(+1)``
      while feedback budget lasts, else nothing;
    * otherwise: ``Demonstration`` of the next ``min(demo_length, demo budget left)`` expert
      moves while demonstration budget lasts, else ``Feedback(-1)`` while feedback budget lasts,
      else nothing.
    """
    env = ctx.env
    if ctx.learner_action in env.optimal_actions():
        return Feedback(+1) if ctx.feedback_budget_left > 0 else None
    if ctx.demo_budget_left > 0:
        plan = expert_rollout(env, min(demo_length, ctx.demo_budget_left))
        if plan:
            return Demonstration(plan)
    return Feedback(-1) if ctx.feedback_budget_left > 0 else None


#: the oracles' stated decision distribution puts 1 − ε on their decision and ε/3 on each label
ORACLE_EPSILON = DISTRIBUTION_EPSILON


def advise_distribution(rows: Any, recorded: Any, epsilon: float = ORACLE_EPSILON) -> np.ndarray:
    """:func:`advise`'s decision at each recorded row as probabilities: (1 − ε) on it, ε / 3 on each label.

    The learner's move of a row is its ``action`` on ``none`` and ``feedback`` rows; on a
    demonstration's row the learner's own choice was not recorded (the demonstration replaced it)
    and is taken as off the shortest path (what makes the oracle demonstrate). Budgets left are the
    session's budgets minus the row's ``cum_demo_steps`` / ``cum_feedback``
    (:mod:`hirlbench_teachers.recorded`).
    """
    return certain(advise_labels(recorded_rows(rows, recorded)), epsilon)


def advise_valence(rows: Any, recorded: Any, epsilon: float = ORACLE_EPSILON) -> np.ndarray:
    """The oracles' feedback sign at each recorded row: +1 iff the judged move is on a shortest path,
    stated with probability 1 − ε/2."""
    return mixed_valence(recorded_rows(rows, recorded).good.astype(float), epsilon)


class EarlyAdvisingOracle:
    """Torrey & Taylor's early advising with a perfect expert, until the budgets are spent.

    Advises (:func:`advise`) at every decision point: "good" for a shortest-path move, else
    ``demo_length`` expert moves, else "bad".
    """

    def __init__(self, demo_length: int = 3):
        self.demo_length = check_demo_length(demo_length)

    def reset(self, session_context: SessionContext) -> None:
        self.env = session_context.env

    def decide(self, ctx: StepContext):
        return advise(ctx, self.demo_length)

    def decision_distribution(self, rows: Any, recorded: Any) -> np.ndarray:
        """:func:`advise_distribution`: its decision with probability 1 − ε (ε = ``ORACLE_EPSILON``)."""
        return advise_distribution(rows, recorded)

    def valence_distribution(self, rows: Any, recorded: Any) -> np.ndarray:
        """:func:`advise_valence`: +1 iff the judged move is on a shortest path, with probability 1 − ε/2."""
        return advise_valence(rows, recorded)

    @staticmethod
    def decide_batch(teachers: "list[EarlyAdvisingOracle]", batch: Any) -> dict:
        """:meth:`decide` for many sessions (one shortest-path test for all of them)."""
        lengths = {t.demo_length for t in teachers}
        if len(lengths) > 1:
            return {w: t.decide(batch.context(w)) for w, t in enumerate(teachers)}
        tables = expert_tables(batch)
        if tables is not None:
            return advise_answers(batch, tables, np.arange(len(teachers)), lengths.pop())
        return advise_batch(batch, np.arange(len(teachers)), lengths.pop())


class _ImportanceOracle:
    """Shared parts of importance advising and mistake correcting."""

    def __init__(self, threshold: float = 0.25, demo_length: int = 1, q_source: str = "expert"):
        if q_source not in ("learner", "expert"):
            raise ValueError(f"q_source must be 'learner' or 'expert', got {q_source!r}")
        if not float(threshold) >= 0.0:
            raise ValueError(f"threshold must be >= 0, got {threshold!r}")
        self.threshold = float(threshold)
        self.demo_length = check_demo_length(demo_length)
        self.q_source = q_source

    def reset(self, session_context: SessionContext) -> None:
        self.gamma = float(session_context.learner.params.gamma)

    def importance(self, ctx: StepContext) -> float:
        """``I(s)``: from the expert's Q-values (default, as Torrey & Taylor) or the learner's (``q_source="learner"``)."""
        if self.q_source == "learner":
            return learner_importance(ctx)
        return expert_importance(ctx.env, self.gamma)

    def recorded_labels(self, rows: Any, recorded: Any) -> np.ndarray:
        """The label this oracle gives at each recorded row (see :meth:`decision_distribution`)."""
        if self.q_source == "learner":
            raise ValueError("q_source='learner' reads the learner's Q-values, which a recorded session does not carry")
        view = recorded_rows(rows, recorded)
        who = type(self).__name__
        advise = advise_labels(view)
        important = recorded_importance(view, learner_gamma(recorded, who), who) > self.threshold
        if self.only_mistakes:
            important &= ~view.good
        return np.where(important, advise, 0)

    def decision_distribution(self, rows: Any, recorded: Any) -> np.ndarray:
        """The oracle's decision at each recorded row with probability 1 − ε, ε/3 on each label
        (ε = ``ORACLE_EPSILON``): :func:`advise` where ``I*(s) > threshold`` (and, mistake
        correcting, the judged move is off the shortest paths), else nothing.

        ``I*(s)`` from the expert's Q (``q_source="expert"``) with the run's learner's gamma
        (``recorded.gamma``, as :meth:`reset` reads it). ``q_source="learner"`` is not stated (a
        ``ValueError``, shown as —): it reads the learner's Q-values at each step, which the
        recorded rows do not carry, and rebuilding them would mean replaying the people's session
        through a learner whose parameters the recording does not fix.
        """
        return certain(self.recorded_labels(rows, recorded))

    def valence_distribution(self, rows: Any, recorded: Any) -> np.ndarray:
        """:func:`advise_valence`: when it gives feedback, +1 iff the move is on a shortest path
        (whatever ``q_source``: importance decides *whether*, not the sign)."""
        return advise_valence(rows, recorded)

    def _batch_key(self) -> tuple:
        return (type(self), self.threshold, self.demo_length, self.q_source, self.gamma)

    @classmethod
    def decide_batch(cls, teachers: list, batch: Any) -> dict:
        """:meth:`decide` for many sessions: importance per session, the advice of :func:`advise_batch`."""
        if len({t._batch_key() for t in teachers}) > 1:
            return {w: t.decide(batch.context(w)) for w, t in enumerate(teachers)}
        first = teachers[0]
        candidates = np.arange(len(teachers))
        if cls.only_mistakes:
            opt = batch.optimal_mask()
            candidates = candidates[~opt[candidates, batch.learner_action[candidates]]]
        tables = expert_tables(batch)
        if tables is not None and first.q_source == "expert":
            keep = candidates[tables.importance(first.gamma)[batch.state[candidates]] > first.threshold]
            return advise_answers(batch, tables, keep, first.demo_length)
        keep = [w for w in candidates.tolist() if teachers[w].importance(batch.context(w)) > first.threshold]
        return advise_batch(batch, np.asarray(keep, dtype=np.int64), first.demo_length)


class ImportanceAdvisingOracle(_ImportanceOracle):
    """Torrey & Taylor's importance advising: advise (:func:`advise`) only where ``I(s) > threshold``."""

    only_mistakes = False

    def decide(self, ctx: StepContext):
        if self.importance(ctx) > self.threshold:
            return advise(ctx, self.demo_length)
        return None


class MistakeCorrectingOracle(_ImportanceOracle):
    """Torrey & Taylor's mistake correcting: advise only where ``I(s) > threshold`` and the
    learner's chosen action is not on a shortest path (so the advice is always a demonstration,
    or "bad" once the demonstration budget is spent)."""

    only_mistakes = True

    def decide(self, ctx: StepContext):
        if ctx.learner_action in ctx.env.optimal_actions():
            return None
        if self.importance(ctx) > self.threshold:
            return advise(ctx, self.demo_length)
        return None
