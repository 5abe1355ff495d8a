"""Tabular Q-learning with Boltzmann exploration and Advise policy shaping (Griffith et al. 2013).

Feedback on (s, a) adds +1/-1 to ``delta[s, a]``. With feedback consistency C::

    P_F(a|s) = C**delta / (C**delta + (1 - C)**delta)
    pi(a|s)  ∝ softmax(Q[s] / tau)[a] * P_F(a|s)

Demonstrated steps reach the learner through :meth:`AdviseQLearner.observe` like any other
transition. :class:`BatchAdvise` holds n learners' tables as arrays (the engine's batched path);
every formula is the scalar learner's, applied to rows, and the draws are the scalar ones.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Mapping, Sequence

import numpy as np

from hirlbench.sim.kernels import boltzmann_exponents, q_update, shaped_best, shaped_draws
from hirlbench.sim.rng import BlockUniforms, GreedyCache, TieBreaker, inverse_cdf
from hirlbench.sim.learner import GREEDY_TIE, N_ACTIONS


class TabularQParams:
    """What the tabular learners' parameter dataclasses share: the checks of ``alpha``, ``gamma``
    and ``tau``, ``initial_q`` from ``q_init`` and ``as_dict``. Each subclass declares its own
    fields (their order is the order of the recorded dict)."""

    def __post_init__(self) -> None:
        if not 0 < self.alpha <= 1:
            raise ValueError(f"alpha must be in (0, 1], got {self.alpha}")
        if not 0 <= self.gamma < 1:
            raise ValueError(f"gamma must be in [0, 1), got {self.gamma}")
        if self.tau <= 0:
            raise ValueError(f"tau must be > 0, got {self.tau}")

    @property
    def initial_q(self) -> float:
        return -1.0 / (1.0 - self.gamma) if self.q_init is None else float(self.q_init)

    def as_dict(self) -> dict:
        return {**asdict(self), "q_init": self.initial_q}


@dataclass(frozen=True)
class LearnerParams(TabularQParams):
    """Learner hyper-parameters; recorded in every result.

    alpha: learning rate. gamma: discount. tau: Boltzmann temperature. consistency: Advise's C,
    the assumed probability that a feedback signal is right (0.5 < C < 1).
    q_init: initial Q-value; the default ``None`` means -1/(1-gamma), the value of never reaching
    the goal under -1 per step, so unexplored moves look neither better nor worse than explored
    ones and a demonstrated path to the goal stands out as soon as it is seen.
    """

    alpha: float = 0.5
    gamma: float = 0.9
    tau: float = 0.2
    consistency: float = 0.8
    q_init: float | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0.5 < self.consistency < 1:
            raise ValueError(f"consistency C must be in (0.5, 1), got {self.consistency}")


def advise_probabilities(delta: np.ndarray, consistency: float) -> np.ndarray:
    """Advise's P_F(a|s) = C**delta / (C**delta + (1-C)**delta), elementwise, overflow-safe."""
    c = consistency
    # divide through by C**delta: 1 / (1 + ((1-C)/C)**delta)
    return 1.0 / (1.0 + np.power((1.0 - c) / c, np.asarray(delta, dtype=float)))


def boltzmann(q: np.ndarray, tau: float) -> np.ndarray:
    """softmax(Q[s] / tau)."""
    z = (q - q.max()) / tau
    boltz = np.exp(z)
    boltz /= boltz.sum()
    return boltz


def shaped_policy(q: np.ndarray, delta: np.ndarray, tau: float, consistency: float) -> np.ndarray:
    """pi(a|s) ∝ softmax(Q[s]/tau)[a] * P_F(a|s), normalised over actions."""
    p = boltzmann(q, tau) * advise_probabilities(delta, consistency)
    return p / p.sum()


class TabularQLearner:
    """What the scalar tabular learners share: Q[s] per ``state_key`` (unseen states start at
    ``params.initial_q``), acting by sampling ``action_probabilities`` (defined by subclasses),
    the greedy action, the Q-learning update, and the per-state rows that feedback updates."""

    def __init__(self, params, rng: np.random.Generator | None = None):
        self.params = params
        self.rng = rng if rng is not None else np.random.default_rng()
        self._q: dict[str, np.ndarray] = {}

    def q_values(self, state: str) -> np.ndarray:
        """Q[s] (a view; unseen states start at ``params.initial_q``)."""
        q = self._q.get(state)
        if q is None:
            q = self._q[state] = np.full(N_ACTIONS, self.params.initial_q)
        return q

    @staticmethod
    def _feedback_row(table: dict[str, np.ndarray], s: str, value: int) -> np.ndarray:
        """``table[s]`` (a new row of zeros for a state not seen yet), for a feedback ``value`` that must be +1 or -1."""
        if value not in (1, -1):
            raise ValueError(f"feedback value must be +1 or -1, got {value!r}")
        row = table.get(s)
        if row is None:
            row = table[s] = np.zeros(N_ACTIONS)
        return row

    def act(self, state: str) -> int:
        """Sample an action from the acting policy."""
        p = self.action_probabilities(state)
        return int(self.rng.choice(N_ACTIONS, p=p))

    def greedy_action(self, state: str) -> int:
        """argmax of the acting policy, ties broken at random."""
        p = self.action_probabilities(state)
        best = np.flatnonzero(p >= p.max() - GREEDY_TIE)
        return int(best[0] if len(best) == 1 else self.rng.choice(best))

    def _q_update(self, s: str, a: int, r: float, s2: str, done: bool) -> None:
        """One Q-learning update from the transition (s, a, r, s2)."""
        q = self.q_values(s)
        target = r if done else r + self.params.gamma * float(self.q_values(s2).max())
        q[a] += self.params.alpha * (target - q[a])


class AdviseQLearner(TabularQLearner):
    """The learning robot: tabular Q-learning + Advise, states keyed by the task's ``state_key``."""

    def __init__(self, params: LearnerParams | None = None, rng: np.random.Generator | None = None):
        super().__init__(params or LearnerParams(), rng)
        self._delta: dict[str, np.ndarray] = {}

    def feedback_delta(self, state: str) -> np.ndarray:
        """delta[s]: net feedback (good minus bad) per action."""
        d = self._delta.get(state)
        return d if d is not None else np.zeros(N_ACTIONS)

    def action_probabilities(self, state: str) -> np.ndarray:
        """The shaped acting policy pi(.|s)."""
        return shaped_policy(
            self.q_values(state), self.feedback_delta(state), self.params.tau, self.params.consistency
        )

    def observe(self, s: str, a: int, r: float, s2: str, done: bool) -> None:
        """One Q-learning update from the transition (s, a, r, s2)."""
        self._q_update(s, a, r, s2, done)

    def receive_feedback(self, s: str, a: int, value: int) -> None:
        """Add +1 (good) or -1 (bad) to delta[s, a]."""
        self._feedback_row(self._delta, s, value)[a] += value


def make_advise(rng: np.random.Generator, **params) -> AdviseQLearner:
    """The ``advise`` learner's factory: ``factory(rng=..., **params)``."""
    return AdviseQLearner(LearnerParams(**params), rng=rng)


# --- batched ------------------------------------------------------------------------------------


class BatchRow:
    """Session i of a batched tabular learner, read through the scalar learner's API (views of the tables)."""

    __slots__ = ("_b", "_i", "_index", "params")

    def __init__(self, batch: "BatchTabular", i: int):
        self._b, self._i, self._index, self.params = batch, int(i), batch.state_index, batch.params

    def q_values(self, state: str) -> np.ndarray:
        return self._b.q[self._i, self._index[state]]


class BatchTabular:
    """What the batched tabular learners share: n sessions' Q tables as one ``(n, n_states, 6)``
    array, the Q-learning update, actions drawn by inverse CDF with one uniform per decision
    from each session's stream (what ``Generator.choice(6, p=p)`` does), and the greedy
    evaluation (ties as ``Generator.choice(candidates)``). Subclasses define ``policy``.
    """

    row_class: type = BatchRow

    def __init__(self, n: int, state_index: Mapping[str, int], rngs: Sequence[np.random.Generator], params) -> None:
        self.params = params
        self.state_index = state_index
        self.n, self.n_states = n, len(state_index)
        self.q = np.full((n, self.n_states, N_ACTIONS), self.params.initial_q)
        self._q2 = self.q.reshape(n * self.n_states, N_ACTIONS)
        self._uniforms = BlockUniforms(rngs)
        self._ties: GreedyCache | None = None

    def act(self, idx: np.ndarray, s: np.ndarray) -> np.ndarray:
        return inverse_cdf(self.policy(idx, s), self._uniforms.draw(idx))

    def _q_update(self, idx, s, a, r, s2, done) -> None:
        """One Q-learning update per session from (s, a, r, s2), in one kernel call (:func:`~hirlbench.sim.kernels.q_update`)."""
        rows = np.asarray(idx * self.n_states + s, np.int64)
        q_update(self._q2, rows, np.asarray(a, np.int64), np.asarray(r, np.float64),
                 np.asarray(idx * self.n_states + s2, np.int64), np.asarray(done, np.bool_),
                 float(self.params.alpha), float(self.params.gamma))

    def receive_demonstration(self, idx, s, a) -> None:
        """Demonstrated moves are ordinary transitions (``observe``); nothing more."""

    def begin_evaluation(self, rngs: Sequence[np.random.Generator]) -> None:
        self._ties = GreedyCache(self.n, self.n_states, TieBreaker(rngs), self._best)

    def _best(self, idx: np.ndarray, s: np.ndarray) -> np.ndarray:
        p = self.policy(idx, s)
        return p >= p.max(axis=1, keepdims=True) - GREEDY_TIE

    def greedy(self, idx: np.ndarray, s: np.ndarray) -> np.ndarray:
        """argmax of the acting policy; ties broken from each session's evaluation stream."""
        return self._ties.greedy(idx, s)

    def end_evaluation(self) -> None:
        self._ties = None

    def source(self, i: int):
        return self.row_class(self, i)

    def params_of(self, i: int):
        return self.params


class _Row(BatchRow):
    """Session i of a :class:`BatchAdvise`."""

    __slots__ = ()

    def feedback_delta(self, state: str) -> np.ndarray:
        return self._b.delta[self._i, self._index[state]].astype(float)

    def action_probabilities(self, state: str) -> np.ndarray:
        return shaped_policy(self.q_values(state), self.feedback_delta(state), self.params.tau, self.params.consistency)


_NO_CDF = np.empty((0, N_ACTIONS))


class BatchAdvise(BatchTabular):
    """The Q and feedback-delta tables of n :class:`AdviseQLearner` s, ``(n, n_states, 6)`` arrays."""

    #: P_F looked up for |delta| up to this; larger deltas are computed directly
    ADVISE_TABLE = 1024

    row_class = _Row

    def __init__(self, n: int, state_index: Mapping[str, int], rngs: Sequence[np.random.Generator], **params):
        super().__init__(n, state_index, rngs, LearnerParams(**params))
        self.delta = np.zeros((n, self.n_states, N_ACTIONS), dtype=np.int32)
        self._d2 = self.delta.reshape(n * self.n_states, N_ACTIONS)
        self._offset = self.ADVISE_TABLE
        with np.errstate(over="ignore"):  # P_F is 0 or 1 to double precision out there
            self._advise = advise_probabilities(np.arange(-self._offset, self._offset + 1, dtype=float), self.params.consistency)

    def _boltzmann(self, rows: np.ndarray) -> np.ndarray:
        """``exp((q - max q) / tau)`` of table rows ``rows``, not normalised (NumPy's exp)."""
        return np.exp(boltzmann_exponents(self._q2, rows, float(self.params.tau)))

    def act(self, idx: np.ndarray, s: np.ndarray) -> np.ndarray:
        """``inverse_cdf(self.policy(idx, s), uniforms)``, the policy and the draw in one kernel call."""
        rows = np.asarray(idx * self.n_states + s, np.int64)
        u = self._uniforms.draw(idx)
        actions = np.empty(len(rows), np.int64)
        if shaped_draws(self._boltzmann(rows), self._d2, rows, self._advise, self._offset, u, actions, _NO_CDF) >= 0:
            return inverse_cdf(self.policy(idx, s), u)  # a delta beyond the table: the formula in NumPy
        return actions

    def _best(self, idx: np.ndarray, s: np.ndarray) -> np.ndarray:
        """The greedy evaluation's best-action rows (``p >= p.max() - GREEDY_TIE``), in one kernel call."""
        rows = np.asarray(idx * self.n_states + s, np.int64)
        best = np.empty((len(rows), N_ACTIONS), np.bool_)
        if shaped_best(self._boltzmann(rows), self._d2, rows, self._advise, self._offset, GREEDY_TIE, best) >= 0:
            return super()._best(idx, s)  # a delta beyond the table: the formula in NumPy
        return best

    def policy(self, idx: np.ndarray, s: np.ndarray) -> np.ndarray:
        """(m, 6) shaped policies ``pi(.|s)`` of sessions ``idx`` in states ``s`` (see ``shaped_policy``)."""
        rows = np.asarray(idx * self.n_states + s, np.int64)
        boltz = self._boltzmann(rows)
        boltz /= boltz.sum(axis=1, keepdims=True)
        d = self._d2[rows]
        if d.size and np.abs(d).max() > self._offset:
            pf = advise_probabilities(d, self.params.consistency)
        else:
            pf = self._advise[d + self._offset]
        p = boltz * pf
        p /= p.sum(axis=1, keepdims=True)
        return p

    def observe(self, idx, s, a, r, s2, done) -> None:
        """One Q-learning update per session from (s, a, r, s2)."""
        self._q_update(idx, s, a, r, s2, done)

    def receive_feedback(self, idx, s, a, values) -> None:
        """delta[i, s, a] += value (+1 / -1)."""
        self._d2[idx * self.n_states + s, a] += values
