"""``huang``: a perfect feedback oracle modified along Huang, Aronson & Short's (HRI 2024) five
dimensions: frequency, delay, strictness, bias and accuracy (docs/teachers-scripted.md)."""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

from hirlbench import Feedback, SessionContext, StepContext

from hirlbench.sim.teaching import FEEDBACK, BatchAnswers

from hirlbench_teachers.recorded import delayed_feedback, mixed, mixed_valence, recorded_rows
from hirlbench_teachers.expert import (
    ExpertTables,
    BatchRows,
    batch_answers,
    check_probability,
    decide_with_rows,
    move_improvements,
)

class HuangTeacher:
    """Evaluative feedback from a perfect oracle, modified by five parameters.

    At every decision point ``t`` the teacher draws three uniforms ``u_f, u_a, u_b`` (always, so
    that changing one parameter keeps the others' random draws; common random numbers) and

    1. *frequency*: judges the learner's action only if ``u_f < frequency``;
    2. *strictness*: intended label "good" iff the action's shortest-path improvement
       ``Δ(s,a) = L(s) - L(s')`` (+1 / 0 / -1 moves) is ``>= strictness``; the default 1 is the
       perfect oracle (good iff on a shortest path), 0 also calls sideways and blocked moves good,
       ``<= -1`` calls everything good, ``> 1`` nothing;
    3. *accuracy*: the label is flipped if ``u_a >= accuracy``;
    4. *bias*: a "bad" label is turned into "good" if ``u_b < bias`` (applied last, so
       ``bias = 1`` gives only "good");
    5. *delay*: the label is given at decision point ``t + delay`` (session steps), i.e. the
       learner applies it to whatever action it takes then.

    No feedback once the feedback budget is spent.
    """

    def __init__(
        self,
        frequency: float = 0.5,
        delay: int = 1,
        strictness: float = 1.0,
        bias: float = 0.2,
        accuracy: float = 0.9,
    ):
        self.frequency = check_probability("frequency", frequency)
        if int(delay) != delay or delay < 0:
            raise ValueError(f"delay must be an int >= 0 (steps), got {delay!r}")
        self.delay = int(delay)
        self.strictness = float(strictness)
        self.bias = check_probability("bias", bias)
        self.accuracy = check_probability("accuracy", accuracy)

    def reset(self, session_context: SessionContext) -> None:
        self.rng = session_context.rng
        self.pending: deque[tuple[int, int]] = deque()  # (due session step, value)

    def intended_label(self, env: Any, action: int) -> int:
        """The strictness judgement of ``action`` in the env's current state: +1 or -1."""
        return 1 if move_improvements(env)[action] >= self.strictness else -1

    def decide(self, ctx: StepContext):
        u_f, u_a, u_b = self.rng.random(3)
        if u_f < self.frequency and ctx.feedback_budget_left > 0:
            value = self.intended_label(ctx.env, ctx.learner_action)
            if u_a >= self.accuracy:
                value = -value
            if value < 0 and u_b < self.bias:
                value = 1
            self.pending.append((ctx.session_step + self.delay, value))
        if self.pending and self.pending[0][0] <= ctx.session_step:
            _, value = self.pending.popleft()
            if ctx.feedback_budget_left > 0:
                return Feedback(value)
        return None

    def _recorded(self, rows: Any, recorded: Any) -> tuple[np.ndarray, np.ndarray]:
        view = recorded_rows(rows, recorded)
        push = self.frequency * view.fb_left
        intended = view.improvement >= self.strictness
        acc, bias = self.accuracy, self.bias
        positive = np.where(intended, acc + (1.0 - acc) * bias, (1.0 - acc) + acc * bias)
        return delayed_feedback(view, push, positive, self.delay)

    def decision_distribution(self, rows: Any, recorded: Any) -> np.ndarray:
        """This teacher's true probabilities at each recorded row, mixed with ε
        (:data:`hirlbench_teachers.recorded.DISTRIBUTION_EPSILON`): feedback where a label queued
        ``delay`` decision points earlier falls due (one was queued there with probability
        ``frequency`` while feedback budget lasted), followed exactly over the queue's possible
        contents (:func:`~hirlbench_teachers.recorded.delayed_feedback`); never a demonstration.
        On a demonstration's first row the judged move was not recorded and is taken as a wasted
        move (improvement 0)."""
        p_fb, _ = self._recorded(rows, recorded)
        return mixed(np.column_stack([1.0 - p_fb, np.zeros_like(p_fb), p_fb]))

    def valence_distribution(self, rows: Any, recorded: Any) -> np.ndarray:
        """P(+1 | feedback) at each row: of the label falling due there, whose move was judged
        ``delay`` decision points earlier — intended "good" (improvement >= ``strictness``) gives
        ``accuracy + (1 - accuracy) bias``, intended "bad" ``(1 - accuracy) + accuracy bias`` —
        mixed with ε/2 on each sign."""
        _, valence = self._recorded(rows, recorded)
        return mixed_valence(valence)

    @staticmethod
    def decide_batch(teachers: "list[HuangTeacher]", batch: Any) -> Any:
        """:meth:`decide` for many sessions in array operations (per session on a non-grid env)."""
        return decide_with_rows(teachers, batch, HuangTeacher, _HuangRows)


class _HuangRows(BatchRows):
    """The run's :class:`HuangTeacher` s as arrays: parameters, the pending labels as ring buffers."""

    def __init__(self, n: int):
        super().__init__(n)
        for name in ("frequency", "strictness", "bias", "accuracy"):
            setattr(self, name, np.zeros(n))
        self.delay = np.zeros(n, np.int64)
        self.cap = 4
        self.due = np.zeros((n, self.cap), np.int64)
        self.val = np.zeros((n, self.cap), np.int64)
        self.head = np.zeros(n, np.int64)
        self.size = np.zeros(n, np.int64)

    def init(self, i: int, t: HuangTeacher) -> None:
        self.frequency[i], self.strictness[i], self.bias[i], self.accuracy[i] = t.frequency, t.strictness, t.bias, t.accuracy
        self.delay[i] = t.delay

    def _grow(self) -> None:
        order = (self.head[:, None] + np.arange(self.cap)) % self.cap
        rows = np.arange(self.n)[:, None]
        pad = np.zeros((self.n, self.cap), np.int64)
        self.due = np.concatenate([self.due[rows, order], pad], axis=1)
        self.val = np.concatenate([self.val[rows, order], pad], axis=1)
        self.head[:] = 0
        self.cap *= 2

    def decide(self, batch: Any, tables: ExpertTables, rows: np.ndarray) -> BatchAnswers:
        u = self.uniforms.draw(rows, 3)  # u_f, u_a, u_b: drawn at every decision point
        step = batch.session_step
        fb_left = batch.feedback_budget_left > 0
        w = np.flatnonzero((u[:, 0] < self.frequency[rows]) & fb_left)
        if w.size:
            i = rows[w]
            value = np.where(tables.improvement[batch.state[w], batch.learner_action[w]] >= self.strictness[i], 1, -1)
            value = np.where(u[w, 1] >= self.accuracy[i], -value, value)
            value = np.where((value < 0) & (u[w, 2] < self.bias[i]), 1, value)
            if (self.size[i] >= self.cap).any():
                self._grow()
            slot = (self.head[i] + self.size[i]) % self.cap
            self.due[i, slot] = step[w] + self.delay[i]
            self.val[i, slot] = value
            self.size[i] += 1
        kind = np.zeros(len(rows), np.int8)
        value = np.zeros(len(rows), np.int64)
        head = self.head[rows]
        w = np.flatnonzero((self.size[rows] > 0) & (self.due[rows, head] <= step))
        if w.size:
            i = rows[w]
            value[w] = self.val[i, head[w]]
            self.head[i] = (head[w] + 1) % self.cap
            self.size[i] -= 1
            kind[w[fb_left[w]]] = FEEDBACK
        return batch_answers(kind, value)
