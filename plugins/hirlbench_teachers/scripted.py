"""Scripted teachers: none, oracle strategies, a parametric feedback teacher and noisy critics.

* ``none``: never intervenes.
* ``oracle``, ``oracle_importance``, ``oracle_mistake``: Torrey & Taylor's (2013) early advising,
  importance advising and mistake correcting with a perfect expert; importance
  ``I(s) = max_a Q(s,a) - min_a Q(s,a)`` from the learner's Q-values.
* ``huang``: a perfect feedback oracle modified along Huang, Aronson & Short's (HRI 2024) five
  dimensions: frequency, delay, strictness, bias, accuracy.
* ``bpref_stoc``, ``bpref_mistake``, ``bpref_skip``, ``bpref_myopic``: B-Pref's (Lee et al. 2021)
  irrational teachers applied to evaluative feedback on the expert advantage of the judged action.
* ``persona``: human-like personas v2 (:mod:`hirlbench_teachers.persona`); ``persona_v1`` the
  first version (:mod:`hirlbench_teachers.persona_v1`), kept for ``hirl-synth-v1``.

Every formula, parameter and default is in ``docs/teachers-scripted.md``. All teachers draw
their randomness from the session's teacher stream (``session_context.rng``), so a session seed
fixes every answer.
"""

from __future__ import annotations

import math
import weakref
from collections import deque
from typing import Any

import numpy as np

from hirlbench import Demonstration, Feedback, SessionContext, StepContext, TeacherSpec
from hirlbench.sim.rng import BlockUniforms

from hirlbench.sim.teaching import DEMONSTRATION, FEEDBACK, N_ACTIONS, BatchAnswers

#: The reference advantage evaluative labels are judged against: halfway between a shortest-path
#: move (A = 0) and one wasted move (A = -1). ``A - A_REF > 0`` means "good".
A_REF = -0.5


# ---------------------------------------------------------------------------------------------
# The expert's view of the current state (computed on the task's grid; the env is not moved)
# ---------------------------------------------------------------------------------------------

_CELL_INDEX: "weakref.WeakKeyDictionary[Any, dict]" = weakref.WeakKeyDictionary()


def _grid_state(env: Any) -> tuple[Any, int, int] | None:
    """``(mdp, cell index, subgoal)`` when ``env`` exposes hirlbench's grid MDP, else None."""
    base = getattr(env, "unwrapped", env)
    mdp = getattr(base, "mdp", None)
    if mdp is None or not hasattr(mdp, "step") or not hasattr(mdp, "value_list"):
        return None
    try:
        cell, subgoal = base.cell, base.subgoal
        index = _CELL_INDEX.get(mdp)
        if index is None:
            index = _CELL_INDEX[mdp] = {tuple(c): i for i, c in enumerate(mdp.cells)}
        return mdp, index[tuple(cell)], int(subgoal)
    except (AttributeError, KeyError, TypeError):
        return None


def successor_outcomes(env: Any) -> tuple[list[float], list[int]]:
    """Per action: (reward, moves left afterwards) by the expert's model, without moving the arm.

    On hirlbench's grid tasks this is exact under the grid rule (blocked moves stay put; a move
    into the obstacle costs the obstacle penalty too). On any other env with the task API it falls
    back to ``optimal_actions()``: a shortest-path move leaves ``L - 1`` moves, every other move
    is treated as non-improving (``L`` moves left), each at reward -1.
    """
    gs = _grid_state(env)
    if gs is not None:
        return _grid_outcomes(*gs)
    here = int(env.shortest_path_length())
    optimal = set(env.optimal_actions())
    return [-1.0] * N_ACTIONS, [here - 1 if a in optimal else here for a in range(N_ACTIONS)]


def _grid_outcomes(mdp: Any, c: int, g: int) -> tuple[list[float], list[int]]:
    """:func:`successor_outcomes` on the grid: per action (reward, moves left afterwards) from (cell, sub-goal)."""
    rewards, lengths = [], []
    for a in range(N_ACTIONS):
        c2, g2, r, _kind, _reached, terminated = mdp.step(c, g, a)
        rewards.append(float(r))
        lengths.append(0 if terminated else int(mdp.value_list[g2][c2]))
    return rewards, lengths


def move_improvements(env: Any) -> np.ndarray:
    """``Δ(s,a) = L(s) - L(s')`` per action: +1 on a shortest path, 0 sideways or blocked, -1 away."""
    here = int(env.shortest_path_length())
    _, lengths = successor_outcomes(env)
    return here - np.asarray(lengths, dtype=float)


def expert_advantages(env: Any) -> np.ndarray:
    """``A(s,a) = r(s,a) + L(s) - L(s')`` per action (the expert's undiscounted advantage, in moves).

    With reward -1 per move this is ``L(s) - 1 - L(s')``: 0 for a shortest-path move, -1 for a
    wasted move (sideways, or blocked by the workspace bounds), -2 for a move away from the goal or
    into the obstacle (blocked and penalised).
    """
    here = int(env.shortest_path_length())
    rewards, lengths = successor_outcomes(env)
    return np.asarray(rewards) + here - np.asarray(lengths, dtype=float)


def expert_q_values(env: Any, gamma: float) -> np.ndarray:
    """The expert's discounted ``Q*(s,a) = r(s,a) + gamma * V*(s')``, ``V*(s) = -(1 - gamma**L(s)) / (1 - gamma)``."""
    return _expert_q(*successor_outcomes(env), gamma)


def _expert_q(rewards: list[float], lengths: list[int], gamma: float) -> np.ndarray:
    v_next = -(1.0 - gamma ** np.asarray(lengths, dtype=float)) / (1.0 - gamma)
    return np.asarray(rewards) + gamma * v_next


_IMPORTANCE: "weakref.WeakKeyDictionary[Any, dict]" = weakref.WeakKeyDictionary()


def expert_importance(env: Any, gamma: float) -> float:
    """Torrey & Taylor's importance from the expert's Q: ``max_a Q*(s,a) - min_a Q*(s,a)``.

    On hirlbench's grid it is a function of (cell, sub-goal, gamma) alone, remembered per grid.
    """
    gs = _grid_state(env)
    if gs is not None:
        mdp, c, g = gs
        cache = _IMPORTANCE.get(mdp)
        if cache is None:
            cache = _IMPORTANCE[mdp] = {}
        key = (c, g, float(gamma))
        value = cache.get(key)
        if value is None:
            q = expert_q_values(env, gamma)
            value = cache[key] = float(q.max() - q.min())
        return value
    q = expert_q_values(env, gamma)
    return float(q.max() - q.min())


def learner_importance(ctx: StepContext) -> float:
    """Torrey & Taylor's importance from the learner's Q: ``max_a Q(s,a) - min_a Q(s,a)``."""
    q = ctx.learner.q_values(ctx.state_key)
    return float(np.max(q) - np.min(q))


def expert_rollout(env: Any, n: int) -> list[int]:
    """Up to ``n`` expert moves from the env's current state (planned on the grid, env unchanged).

    Tasks without ``expert_path`` (the task contract only requires ``expert_action()``) get a one-move plan.
    """
    if n <= 0:
        return []
    plan = getattr(env, "expert_path", None)
    if plan is not None:
        return [int(a) for a in plan(n)][:n]
    a = env.expert_action()
    return [] if a is None else [int(a)]


def _check_probability(name: str, value: float) -> float:
    value = float(value)
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"{name} must be a probability in [0, 1], got {value}")
    return value


def _check_demo_length(demo_length: int) -> int:
    if int(demo_length) != demo_length or demo_length < 1:
        raise ValueError(f"demo_length must be an int >= 1, got {demo_length!r}")
    return int(demo_length)


# ---------------------------------------------------------------------------------------------
# Batched decisions (docs/engine.md): the expert's view of every grid state, as arrays
# ---------------------------------------------------------------------------------------------


class ExpertTables:
    """The expert's view of every state of a grid MDP, indexed by the batch env's state numbers.

    State ``s = cell + subgoal * n_cells`` (:meth:`hirlbench_panda.batch.BatchGridEnv.state_ids`).
    Every entry is computed by the per-session functions above from the same numbers
    (:func:`_grid_outcomes`, :func:`_expert_q`), so a batched teacher reading these tables
    decides exactly as the same teacher calling :func:`move_improvements`,
    :func:`expert_advantages`, :func:`expert_importance` and :func:`expert_rollout` per session.
    """

    def __init__(self, mdp: Any):
        n_c, n_g = mdp.n_cells, mdp.n_subgoals
        self.mdp, self.n_cells = mdp, n_c
        self.outcomes = [_grid_outcomes(mdp, s % n_c, s // n_c) for s in range(n_c * n_g)]
        self.value = np.array([mdp.value_list[s // n_c][s % n_c] for s in range(n_c * n_g)], dtype=np.int64)
        rewards = np.array([o[0] for o in self.outcomes], dtype=float)
        lengths = np.array([o[1] for o in self.outcomes], dtype=float)
        here = self.value[:, None]
        #: Δ(s, a) = L(s) - L(s'), as :func:`move_improvements`
        self.improvement = here - lengths
        #: A(s, a) = r(s, a) + L(s) - L(s'), as :func:`expert_advantages`
        self.advantage = rewards + here - lengths
        self._importance: dict[float, np.ndarray] = {}
        paths = [mdp.expert_path(s % n_c, s // n_c) for s in range(n_c * n_g)]
        self.path_length = np.array([len(p) for p in paths], dtype=np.int64)
        self.paths = np.zeros((len(paths), max(1, int(self.path_length.max(initial=1)))), dtype=np.int64)
        for s, p in enumerate(paths):
            self.paths[s, : len(p)] = p

    def importance(self, gamma: float) -> np.ndarray:
        """``I*(s)`` of every state for discount ``gamma``, as :func:`expert_importance`."""
        gamma = float(gamma)
        out = self._importance.get(gamma)
        if out is None:
            qs = [_expert_q(r, ln, gamma) for r, ln in self.outcomes]
            out = self._importance[gamma] = np.array([float(q.max() - q.min()) for q in qs])
        return out


_TABLES: "weakref.WeakKeyDictionary[Any, ExpertTables]" = weakref.WeakKeyDictionary()


def expert_tables(batch: Any) -> ExpertTables | None:
    """The :class:`ExpertTables` of a step batch's grid env, or None when its env is not a grid batch.

    A grid batch env has ``mdp`` (hirlbench's grid MDP) and numbers states ``cell + subgoal *
    n_cells``; one env per session (n = 1 on a gymnasium env) is not one, and its teachers
    decide per session.
    """
    env = getattr(batch, "batch_env", None)
    mdp = getattr(env, "mdp", None)
    if mdp is None or getattr(env, "n_cells", None) != getattr(mdp, "n_cells", -1):
        return None
    tables = _TABLES.get(mdp)
    if tables is None:
        tables = _TABLES[mdp] = ExpertTables(mdp)
    return tables


def advise_answers(batch: Any, tables: ExpertTables, positions: np.ndarray, demo_length: int) -> BatchAnswers:
    """:func:`advise` at the positions ``positions`` of a step batch (elsewhere nothing), as arrays."""
    m = len(batch)
    kind = np.zeros(m, np.int8)
    value = np.ones(m, np.int64)
    s = batch.state[positions]
    good = batch.optimal_mask()[positions, batch.learner_action[positions]]  # the env's optimal_actions()
    fb_left = batch.feedback_budget_left[positions] > 0
    demo_left = batch.demo_budget_left[positions]
    kind[positions[good & fb_left]] = FEEDBACK
    n_plan = np.minimum(np.minimum(demo_length, demo_left), tables.path_length[s])
    demo = ~good & (demo_left > 0) & (n_plan > 0)
    bad = ~good & ~demo & fb_left
    kind[positions[bad]] = FEEDBACK
    value[positions[bad]] = -1
    moves = lengths = None
    if demo.any():
        kind[positions[demo]] = DEMONSTRATION
        lengths = n_plan[demo]
        moves = tables.paths[s[demo], : max(1, int(lengths.max()))]
    return _answers(kind, value, moves, lengths)


class _Rows:
    """Per-session arrays of a batched teacher for one run, filled as sessions are first seen."""

    def __init__(self, n: int):
        self.n = n
        self.ready = np.zeros(n, bool)
        self.rngs: list[Any] = [None] * n
        self.uniforms = BlockUniforms(self.rngs)

    def admit(self, teachers: list, rows: np.ndarray) -> None:
        """Register the sessions ``rows`` not seen before (their teachers are ``teachers[w]``)."""
        new = np.flatnonzero(~self.ready[rows])
        for w in new.tolist():
            i = int(rows[w])
            self.rngs[i] = teachers[w].rng
            self.init(i, teachers[w])
        self.ready[rows[new]] = True

    def init(self, i: int, teacher: Any) -> None:  # pragma: no cover - overridden
        pass



# ---------------------------------------------------------------------------------------------
# none
# ---------------------------------------------------------------------------------------------


class NoTeacher:
    """Never intervenes: the learner is on its own."""

    def reset(self, session_context: SessionContext) -> None:
        pass

    def decide(self, step_context: StepContext) -> None:
        return None

    @staticmethod
    def decide_batch(teachers: list, batch: Any) -> dict:
        """Nothing, for every session at once."""
        return {}


# ---------------------------------------------------------------------------------------------
# Oracles after Torrey & Taylor (2013)
# ---------------------------------------------------------------------------------------------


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


class EarlyAdvisingOracle:
    """Torrey & Taylor's early advising with a perfect expert, until the budgets are spent.

    Advises (:func:`advise`) at every decision point: "good" for a shortest-path move, else
    ``demo_length`` expert moves, else "bad".
    """

    def __init__(self, demo_length: int = 3):
        self.demo_length = _check_demo_length(demo_length)

    def reset(self, session_context: SessionContext) -> None:
        self.env = session_context.env

    def decide(self, ctx: StepContext):
        return advise(ctx, self.demo_length)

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
        self.demo_length = _check_demo_length(demo_length)
        self.q_source = q_source

    def reset(self, session_context: SessionContext) -> None:
        self.gamma = float(session_context.learner.params.gamma)

    def importance(self, ctx: StepContext) -> float:
        """``I(s)``: from the expert's Q-values (default, as Torrey & Taylor) or the learner's (``q_source="learner"``)."""
        if self.q_source == "learner":
            return learner_importance(ctx)
        return expert_importance(ctx.env, self.gamma)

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


# ---------------------------------------------------------------------------------------------
# Huang, Aronson & Short (HRI 2024): a perfect feedback oracle modified along five dimensions
# ---------------------------------------------------------------------------------------------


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
        self.frequency = _check_probability("frequency", frequency)
        if int(delay) != delay or delay < 0:
            raise ValueError(f"delay must be an int >= 0 (steps), got {delay!r}")
        self.delay = int(delay)
        self.strictness = float(strictness)
        self.bias = _check_probability("bias", bias)
        self.accuracy = _check_probability("accuracy", accuracy)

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

    @staticmethod
    def decide_batch(teachers: "list[HuangTeacher]", batch: Any) -> Any:
        """:meth:`decide` for many sessions in array operations (per session on a non-grid env)."""
        return decide_with_rows(teachers, batch, HuangTeacher, _HuangRows)


class _HuangRows(_Rows):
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
        return _answers(kind, value)


# ---------------------------------------------------------------------------------------------
# B-Pref (Lee et al. 2021) teachers, applied to evaluative feedback
# ---------------------------------------------------------------------------------------------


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
        self.eps_mistake = _check_probability("eps_mistake", eps_mistake)
        if not float(eps_skip) >= 0.0:
            raise ValueError(f"eps_skip must be >= 0, got {eps_skip!r}")
        self.eps_skip = float(eps_skip)
        if not 0.0 < float(gamma) <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {gamma!r}")
        self.gamma = float(gamma)
        if int(segment) != segment or segment < 1:
            raise ValueError(f"segment must be an int >= 1, got {segment!r}")
        self.segment = int(segment)
        self.frequency = _check_probability("frequency", frequency)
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

    @staticmethod
    def decide_batch(teachers: "list[BPrefTeacher]", batch: Any) -> Any:
        """:meth:`decide` for many sessions in array operations (per session on a non-grid env)."""
        return decide_with_rows(teachers, batch, BPrefTeacher, _BPrefRows)


#: margins closer than this to a decision boundary are recomputed exactly as :meth:`BPrefTeacher.margin` does
_MARGIN_GUARD = 1e-9


class _BPrefRows(_Rows):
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
            return _answers(kind, value)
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
        return _answers(kind, value)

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
_IMPORTANCE_DEFAULTS: dict[str, Any] = {"threshold": 0.25, "demo_length": 1, "q_source": "expert"}


def _scripted(name: str, factory: Any, description: str, params: dict[str, Any] | None = None, version: int = 1) -> TeacherSpec:
    """A built-in scripted teacher's spec (``params``: its factory's defaults, copied)."""
    return TeacherSpec(name=name, factory=factory, family="scripted", description=description, version=version,
                       params=dict(params or {}))


SCRIPTED_TEACHERS: tuple[TeacherSpec, ...] = (
    _scripted("none", NoTeacher, "No teacher: the learner explores on its own (lower bound)."),
    _scripted("oracle", EarlyAdvisingOracle,
              "Perfect early-advising oracle (Torrey & Taylor 2013): expert demos and correct feedback until budgets run out.",
              {"demo_length": 3}),
    _scripted("oracle_importance", ImportanceAdvisingOracle,
              "Importance advising (Torrey & Taylor 2013): the oracle's advice only where the learner's Q-range I(s) exceeds a threshold.",
              _IMPORTANCE_DEFAULTS),
    _scripted("oracle_mistake", MistakeCorrectingOracle,
              "Mistake correcting (Torrey & Taylor 2013): expert demo (else 'bad') where I(s) exceeds a threshold and the learner's move is not optimal.",
              _IMPORTANCE_DEFAULTS),
    _scripted("huang", HuangTeacher,
              "Perfect feedback oracle modified by frequency, delay, strictness, bias and accuracy (after Huang et al. 2024).",
              {"frequency": 0.5, "delay": 1, "strictness": 1.0, "bias": 0.2, "accuracy": 0.9}),
    *(_scripted(name, BPrefTeacher, description, {**_BPREF_DEFAULTS, **changes}) for name, description, changes in _BPREF_CRITICS),
    _scripted("persona", "hirlbench_teachers.persona:PersonaTeacher",
              "Human-like persona v2 (generates hirl-synth-v2): a new person per session from the population, or one by participant_seed.",
              {"participant_seed": None}, version=2),
    _scripted("persona_v1", "hirlbench_teachers.persona_v1:PersonaTeacher",
              "Persona v1, kept to reproduce hirl-synth-v1: one person drawn by participant_seed.",
              {"participant_seed": 0}),
)


def decide_with_rows(teachers: list, batch: Any, owner: type, rows_class: type) -> Any:
    """A batched teacher's ``decide_batch``: its per-run rows (``rows_class``, kept by the batch
    under ``owner``) admit the sessions and decide from the expert tables; per session on a non-grid env."""
    tables = expert_tables(batch)
    if tables is None:
        return [t.decide(batch.context(w)) for w, t in enumerate(teachers)]
    st = batch.run_state(owner, rows_class)
    st.admit(teachers, batch.sessions)
    return st.decide(batch, tables, batch.sessions)


def _answers(*args: Any) -> BatchAnswers:
    """A :class:`hirlbench.sim.teaching.BatchAnswers` of the given arrays."""
    return BatchAnswers(*args)
