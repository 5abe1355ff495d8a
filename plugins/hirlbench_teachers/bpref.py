"""B-Pref's (Lee et al. 2021) irrational teachers applied to evaluative feedback on the expert
advantage of the judged move: the Stoc, Mistake, Skip and Myopic critics (docs/teachers-scripted.md)."""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np

from hirlbench import Feedback, SessionContext, StepContext

from hirlbench.sim.teaching import FEEDBACK, BatchAnswers

from hirlbench_teachers.recorded import (
    importance as recorded_importance,
    learner_gamma,
    mixed,
    mixed_valence,
    myopic_margins,
    recorded_rows,
    sigmoid,
)
from hirlbench_teachers.expert import (
    A_REF,
    ExpertTables,
    BatchRows,
    batch_answers,
    check_probability,
    decide_with_rows,
    expert_advantages,
    expert_importance,
)

def _sigmoid(x: float) -> float:
    return 0.5 * (1.0 + math.tanh(0.5 * x))  # overflow-free for any beta


class BPrefTeacher:
    """B-Pref's simulated teacher (``rll-research/BPref`` ``RewardModel.get_label``) on one action.

    At every decision point the teacher draws three uniforms ``u_f, u_l, u_m`` and records the
    expert advantage ``A_t = A(s_t, a_t)`` of the learner's action (:func:`expert_advantages`;
    the history restarts each episode). Then, while feedback budget lasts:

    1. ``u_f >= frequency``: no label;
    2. *skip*: with ``eps_skip > 0``, no label when the stake of the state is small:
       ``I*(s) = max_a Q*(s,a) - min_a Q*(s,a) <= eps_skip / (1 - discount)``
       (discounted expert Q; ``1/(1-discount)`` is the scale of the task's returns);
    3. *myopic* margin over the last ``segment`` decisions, most recent weighted 1:
       ``m = sum_k gamma**k * (A_{t-k} - A_REF)`` with ``A_REF = -1/2``;
    4. label: *rational* (``beta is None``) "good" iff ``m >= 0``; *stoc* "good" iff
       ``u_l < sigmoid(beta * m)`` (Bradley-Terry against a reference action of advantage -1/2);
    5. *mistake*: the label is flipped if ``u_m < eps_mistake``.

    With the defaults it is the perfect critic: "good" iff the action is on a shortest path.
    """

    def __init__(
        self,
        beta: float | None = None,
        eps_mistake: float = 0.0,
        eps_skip: float = 0.0,
        gamma: float = 1.0,
        segment: int = 1,
        frequency: float = 1.0,
        discount: float | None = None,
    ):
        if beta is not None and not float(beta) > 0.0:
            raise ValueError(f"beta must be > 0 (or None for the rational teacher), got {beta!r}")
        self.beta = None if beta is None else float(beta)
        self.eps_mistake = check_probability("eps_mistake", eps_mistake)
        if not float(eps_skip) >= 0.0:
            raise ValueError(f"eps_skip must be >= 0, got {eps_skip!r}")
        self.eps_skip = float(eps_skip)
        if not 0.0 < float(gamma) <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {gamma!r}")
        self.gamma = float(gamma)
        if int(segment) != segment or segment < 1:
            raise ValueError(f"segment must be an int >= 1, got {segment!r}")
        self.segment = int(segment)
        self.frequency = check_probability("frequency", frequency)
        if discount is not None and not 0.0 <= float(discount) < 1.0:
            raise ValueError(f"discount must be in [0, 1) (or None: the learner's gamma), got {discount!r}")
        self.discount = None if discount is None else float(discount)
        self._weights = self.gamma ** np.arange(self.segment, dtype=float)

    def reset(self, session_context: SessionContext) -> None:
        self.rng = session_context.rng
        gamma = session_context.learner.params.gamma if self.discount is None else self.discount
        self.skip_discount = float(gamma)
        self.skip_threshold = self.eps_skip / (1.0 - self.skip_discount)
        self.history: deque[float] = deque(maxlen=self.segment)  # most recent last
        self.episode = None

    def margin(self) -> float:
        """The myopic margin ``m`` of the recorded history (most recent decision weighted 1)."""
        recent = np.fromiter(reversed(self.history), dtype=float, count=len(self.history))
        return float(np.dot(self._weights[: len(recent)], recent - A_REF))

    def decide(self, ctx: StepContext):
        if ctx.episode != self.episode:
            self.episode = ctx.episode
            self.history.clear()
        env = ctx.env
        self.history.append(float(expert_advantages(env)[ctx.learner_action]))
        u_f, u_l, u_m = self.rng.random(3)
        if ctx.feedback_budget_left <= 0 or u_f >= self.frequency:
            return None
        if self.skip_threshold > 0 and expert_importance(env, self.skip_discount) <= self.skip_threshold:
            return None
        m = self.margin()
        if self.beta is None:
            value = 1 if m >= 0 else -1
        else:
            value = 1 if u_l < _sigmoid(self.beta * m) else -1
        if u_m < self.eps_mistake:
            value = -value
        return Feedback(value)

    def _recorded(self, rows: Any, recorded: Any) -> tuple[Any, np.ndarray]:
        """(the rows' view, P(feedback) at each row by the rule)."""
        view = recorded_rows(rows, recorded)
        p_fb = self.frequency * (view.fb_left & view.decision)
        if self.eps_skip > 0:
            discount = learner_gamma(recorded, "bpref's skip") if self.discount is None else self.discount
            stake = recorded_importance(view, discount, "bpref's skip")
            p_fb = np.where(stake <= self.eps_skip / (1.0 - discount), 0.0, p_fb)
        return view, p_fb

    def decision_distribution(self, rows: Any, recorded: Any) -> np.ndarray:
        """The critic's true probabilities at each recorded row, mixed with ε
        (:data:`hirlbench_teachers.recorded.DISTRIBUTION_EPSILON`): feedback with probability
        ``frequency`` while the feedback budget lasts, none where *skip* leaves the state out
        (its expert Q-range with the learner's gamma, ``recorded.gamma``, or ``discount``); never a
        demonstration."""
        _, p_fb = self._recorded(rows, recorded)
        return mixed(np.column_stack([1.0 - p_fb, np.zeros_like(p_fb), p_fb]))

    def valence_distribution(self, rows: Any, recorded: Any) -> np.ndarray:
        """P(+1 | feedback) at each row: the rational label (``m >= 0``) or ``sigmoid(beta m)`` of the
        myopic margin over the episode's recorded decision points (a demonstration's first row
        counts as a wasted move, A = −1), flipped with ``eps_mistake``, mixed with ε/2 on each sign."""
        view = recorded_rows(rows, recorded)
        m = np.nan_to_num(myopic_margins(view, self.gamma, self.segment))
        p = (m >= 0).astype(float) if self.beta is None else sigmoid(self.beta * m)
        p = p * (1.0 - self.eps_mistake) + (1.0 - p) * self.eps_mistake
        return mixed_valence(p)

    @staticmethod
    def decide_batch(teachers: "list[BPrefTeacher]", batch: Any) -> Any:
        """:meth:`decide` for many sessions in array operations (per session on a non-grid env)."""
        return decide_with_rows(teachers, batch, BPrefTeacher, _BPrefRows)


#: margins closer than this to a decision boundary are recomputed exactly as :meth:`BPrefTeacher.margin` does
_MARGIN_GUARD = 1e-9


class _BPrefRows(BatchRows):
    """The run's :class:`BPrefTeacher` s as arrays; the advantage histories as ring buffers."""

    def __init__(self, n: int):
        super().__init__(n)
        for name in ("beta", "eps_mistake", "frequency", "skip_threshold", "skip_discount"):
            setattr(self, name, np.zeros(n))
        self.segment = np.ones(n, np.int64)
        self.teachers: list[Any] = [None] * n
        self.width = 1
        self.weights = np.zeros((n, 1))
        self.hist = np.zeros((n, 1))
        self.pos = np.zeros(n, np.int64)
        self.count = np.zeros(n, np.int64)
        self.episode = np.full(n, np.iinfo(np.int64).min, np.int64)  # the scalar teacher's ``None``

    def init(self, i: int, t: BPrefTeacher) -> None:
        self.teachers[i] = t
        self.beta[i] = np.nan if t.beta is None else t.beta
        self.eps_mistake[i], self.frequency[i] = t.eps_mistake, t.frequency
        self.skip_threshold[i], self.skip_discount[i] = t.skip_threshold, t.skip_discount
        self.segment[i] = t.segment
        if t.segment > self.width:
            extra = np.zeros((self.n, t.segment - self.width))
            self.weights = np.concatenate([self.weights, extra], axis=1)
            self.hist = np.concatenate([self.hist, extra], axis=1)
            self.width = t.segment
        self.weights[i] = 0.0
        self.weights[i, : t.segment] = t._weights

    def decide(self, batch: Any, tables: ExpertTables, rows: np.ndarray) -> BatchAnswers:
        m = len(rows)
        fresh = batch.episode != self.episode[rows]
        if fresh.any():
            self.count[rows[fresh]] = 0
            self.episode[rows] = batch.episode
        seg = self.segment[rows]
        self.hist[rows, self.pos[rows]] = tables.advantage[batch.state, batch.learner_action]
        self.pos[rows] = (self.pos[rows] + 1) % seg
        self.count[rows] = np.minimum(self.count[rows] + 1, seg)
        u = self.uniforms.draw(rows, 3)  # u_f, u_l, u_m
        judge = (batch.feedback_budget_left > 0) & (u[:, 0] < self.frequency[rows])
        skip = self.skip_threshold[rows] > 0
        if (judge & skip).any():
            for discount in np.unique(self.skip_discount[rows[judge & skip]]).tolist():
                w = np.flatnonzero(judge & skip & (self.skip_discount[rows] == discount))
                judge[w[tables.importance(discount)[batch.state[w]] <= self.skip_threshold[rows[w]]]] = False
        w = np.flatnonzero(judge)
        kind = np.zeros(m, np.int8)
        value = np.zeros(m, np.int64)
        if not w.size:
            return batch_answers(kind, value)
        i = rows[w]
        margin = self._margins(i)
        beta = self.beta[i]
        rational = np.isnan(beta)
        with np.errstate(invalid="ignore"):
            p_good = 0.5 * (1.0 + np.tanh(0.5 * (beta * margin)))
        good = np.where(rational, margin >= 0, u[w, 1] < p_good)
        close = np.where(rational, np.abs(margin) < _MARGIN_GUARD,
                         np.abs(u[w, 1] - p_good) < _MARGIN_GUARD * (1.0 + np.where(rational, 0.0, beta)))
        for k in np.flatnonzero(close).tolist():  # decided exactly as the scalar teacher does
            exact = self._exact_margin(int(i[k]))
            good[k] = exact >= 0 if rational[k] else u[w[k], 1] < _sigmoid(float(beta[k]) * exact)
        v = np.where(good, 1, -1)
        v = np.where(u[w, 2] < self.eps_mistake[i], -v, v)
        kind[w] = FEEDBACK
        value[w] = v
        return batch_answers(kind, value)

    def _recent(self, i: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(len(i), width) histories most recent first, and which entries are recorded."""
        k = np.arange(self.width)
        seg = self.segment[i][:, None]
        order = (self.pos[i][:, None] - 1 - k) % seg
        return self.hist[i[:, None], order], k < self.count[i][:, None]

    def _margins(self, i: np.ndarray) -> np.ndarray:
        recent, recorded = self._recent(i)
        return np.where(recorded, self.weights[i] * (recent - A_REF), 0.0).sum(axis=1)

    def _exact_margin(self, i: int) -> float:
        recent, recorded = self._recent(np.array([i]))
        values = recent[0, recorded[0]]
        return float(np.dot(self.teachers[i]._weights[: len(values)], values - A_REF))


_BPREF_DEFAULTS: dict[str, Any] = {
    "beta": None,
    "eps_mistake": 0.0,
    "eps_skip": 0.0,
    "gamma": 1.0,
    "segment": 1,
    "frequency": 1.0,
    "discount": None,
}
#: the built-in B-Pref critics: (name, description, the params that differ from the perfect critic's)
_BPREF_CRITICS: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ("bpref_stoc", "B-Pref Stoc critic: Boltzmann-rational good/bad on the judged move's expert advantage (beta=1).", {"beta": 1.0}),
    ("bpref_mistake", "B-Pref Mistake critic: the perfect good/bad label, flipped with probability 0.1.", {"eps_mistake": 0.1}),
    ("bpref_skip", "B-Pref Skip critic: the perfect label, none where the state's expert Q-range is below 0.1 of the return scale.", {"eps_skip": 0.1}),
    ("bpref_myopic", "B-Pref Myopic critic: good/bad on the gamma=0.9-weighted advantages of the last 50 moves, most recent first.", {"gamma": 0.9, "segment": 50}),
)
