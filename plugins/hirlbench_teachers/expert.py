"""The expert's view shared by the scripted teachers: shortest-path outcomes, advantages and
Q-values of the task's moves, importance, expert rollouts, and their batched array form
(:class:`ExpertTables`, per-run rows) for ``decide_batch`` (docs/teachers-scripted.md)."""

from __future__ import annotations

import weakref
from typing import Any

import numpy as np

from hirlbench import StepContext
from hirlbench.sim.rng import BlockUniforms

from hirlbench.sim.teaching import DEMONSTRATION, FEEDBACK, N_ACTIONS, BatchAnswers


#: The reference advantage evaluative labels are judged against: halfway between a shortest-path
#: move (A = 0) and one wasted move (A = -1). ``A - A_REF > 0`` means "good".
A_REF = -0.5


# ---------------------------------------------------------------------------------------------
# The expert's view of the current state (computed on the task's grid; the env is not moved)
# ---------------------------------------------------------------------------------------------

def successor_outcomes(env: Any) -> tuple[list[float], list[int]]:
    """Per action: (reward, moves left afterwards) by the expert's model, without moving the arm.

    A task that offers the contract's optional ``action_outcomes()`` (hirlbench_panda's grid
    tasks do: exact under the grid rule, blocked moves stay put, a move into the obstacle costs
    the obstacle penalty too) answers it. Any other env with the task API falls back to
    ``optimal_actions()``: a shortest-path move leaves ``L - 1`` moves, every other move is
    treated as non-improving (``L`` moves left), each at reward -1.
    """
    outcomes = getattr(getattr(env, "unwrapped", env), "action_outcomes", None)
    if outcomes is not None:
        rewards, lengths = outcomes()
        return [float(r) for r in rewards], [int(n) for n in lengths]
    here = int(env.shortest_path_length())
    optimal = set(env.optimal_actions())
    return [-1.0] * N_ACTIONS, [here - 1 if a in optimal else here for a in range(N_ACTIONS)]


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


_IMPORTANCE: dict[tuple, float] = {}


def expert_importance(env: Any, gamma: float) -> float:
    """Torrey & Taylor's importance from the expert's Q: ``max_a Q*(s,a) - min_a Q*(s,a)``.

    A function of the state's action outcomes and gamma alone, remembered per (outcomes, gamma).
    """
    rewards, lengths = successor_outcomes(env)
    key = (tuple(rewards), tuple(lengths), float(gamma))
    value = _IMPORTANCE.get(key)
    if value is None:
        q = _expert_q(rewards, lengths, gamma)
        value = _IMPORTANCE[key] = float(q.max() - q.min())
    return value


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


def check_probability(name: str, value: float) -> float:
    """``value`` as a float if it is a probability, else a ValueError naming the parameter."""
    value = float(value)
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"{name} must be a probability in [0, 1], got {value}")
    return value


def check_demo_length(demo_length: int) -> int:
    """``demo_length`` if it is a whole number >= 1, else a ValueError."""
    if int(demo_length) != demo_length or demo_length < 1:
        raise ValueError(f"demo_length must be an int >= 1, got {demo_length!r}")
    return int(demo_length)


# ---------------------------------------------------------------------------------------------
# Batched decisions (docs/engine.md): the expert's view of every grid state, as arrays
# ---------------------------------------------------------------------------------------------


class ExpertTables:
    """The expert's view of every state of a batched task, indexed by the batch env's state numbers.

    Built from the batch env's public expert interface (``action_outcomes_by_state()``,
    ``shortest_path_length_by_state()``, ``expert_path_by_state()``: the batched forms of the
    single env's ``action_outcomes()``, ``shortest_path_length()`` and ``expert_path()``,
    docs/engine.md). Every entry is computed by the per-session functions above from the same
    numbers (:func:`_expert_q`), so a batched teacher reading these tables decides exactly as the
    same teacher calling :func:`move_improvements`, :func:`expert_advantages`,
    :func:`expert_importance` and :func:`expert_rollout` per session.
    """

    def __init__(self, batch_env: Any):
        self.outcomes = [([float(r) for r in rw], [int(n) for n in ln])
                         for rw, ln in batch_env.action_outcomes_by_state()]
        self.value = np.asarray(batch_env.shortest_path_length_by_state(), dtype=np.int64)
        rewards = np.array([o[0] for o in self.outcomes], dtype=float)
        lengths = np.array([o[1] for o in self.outcomes], dtype=float)
        here = self.value[:, None]
        #: Δ(s, a) = L(s) - L(s'), as :func:`move_improvements`
        self.improvement = here - lengths
        #: A(s, a) = r(s, a) + L(s) - L(s'), as :func:`expert_advantages`
        self.advantage = rewards + here - lengths
        self._importance: dict[float, np.ndarray] = {}
        paths = [list(p) for p in batch_env.expert_path_by_state()]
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


_TABLES: dict[Any, ExpertTables] = {}
_TABLES_BY_ENV: "weakref.WeakKeyDictionary[Any, ExpertTables]" = weakref.WeakKeyDictionary()


def expert_tables(batch: Any) -> ExpertTables | None:
    """The :class:`ExpertTables` of a step batch's env, or None when it offers no batched expert interface.

    A batch env with ``action_outcomes_by_state()`` (hirlbench_panda's ``BatchGridEnv``) has
    them; one env per session (n = 1 on a gymnasium env) has not, and its teachers decide per
    session. Tables are shared by every batch env with the same hashable ``expert_model_key``
    (the grid geometry), else remembered per batch env.
    """
    env = getattr(batch, "batch_env", None)
    if env is None or not callable(getattr(env, "action_outcomes_by_state", None)):
        return None
    key = getattr(env, "expert_model_key", None)
    cache: Any = _TABLES if key is not None else _TABLES_BY_ENV
    key = key if key is not None else env
    tables = cache.get(key)
    if tables is None:
        tables = cache[key] = ExpertTables(env)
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
    return batch_answers(kind, value, moves, lengths)


class BatchRows:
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


def decide_with_rows(teachers: list, batch: Any, owner: type, rows_class: type) -> Any:
    """A batched teacher's ``decide_batch``: its per-run rows (``rows_class``, kept by the batch
    under ``owner``) admit the sessions and decide from the expert tables; per session on a non-grid env."""
    tables = expert_tables(batch)
    if tables is None:
        return [t.decide(batch.context(w)) for w, t in enumerate(teachers)]
    st = batch.run_state(owner, rows_class)
    st.admit(teachers, batch.sessions)
    return st.decide(batch, tables, batch.sessions)


def batch_answers(*args: Any) -> BatchAnswers:
    """A :class:`hirlbench.sim.teaching.BatchAnswers` of the given arrays."""
    return BatchAnswers(*args)
