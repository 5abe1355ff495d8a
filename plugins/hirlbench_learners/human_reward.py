"""Q-learning without feedback, and the human-reward combinations of Knox & Stone (AAMAS 2012).

"Reinforcement learning from simultaneous human and MDP reward" compares ways of combining a
model of the human's reward ``H`` with an MDP learner. Here ``H`` is tabular: feedback ``h``
(+1 / -1) on ``(s, a)`` moves ``H[s, a]`` toward ``h`` with step size ``alpha_h``::

    H[s, a] <- H[s, a] + alpha_h * (h - H[s, a])        (unseen pairs: H = 0)

and the combination weight decays with every observed transition ``t`` (demonstrated ones too)::

    beta_t = beta * beta_decay ** t

- ``reward_shaping``: the Q-update uses ``r + beta_t * H[s, a]`` instead of ``r``;
- ``action_biasing``: acts on ``Q[s] + beta_t * H[s]`` (Boltzmann at temperature ``tau``;
  greedy = its argmax); the update uses ``r`` alone, the bias acts at selection only;
- ``control_sharing``: with probability ``min(beta_t, 1)`` takes ``argmax_a H[s, a]`` (ties
  shared equally) where ``H[s]`` has a non-zero entry, else the Boltzmann action of ``Q``.

``q_learning`` is the same Q-learner with no use of feedback at all (demonstrated moves are
still observed as transitions). All share ``alpha``, ``gamma``, ``tau`` and ``q_init`` with
``advise`` (:class:`~hirlbench_learners.advise.LearnerParams` defaults).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hirlbench.sim.learner import GREEDY_TIE, N_ACTIONS
from hirlbench_learners.advise import BatchRow, BatchTabular, TabularQLearner, TabularQParams, boltzmann


@dataclass(frozen=True)
class HumanRewardParams(TabularQParams):
    """Hyper-parameters of the Q-learners below (recorded in every result).

    alpha, gamma, tau, q_init: as ``advise`` (``q_init=None``: -1/(1-gamma)).
    alpha_h: step size of the tabular human-reward model H.
    beta: initial combination weight; beta_decay: its factor per observed transition.
    """

    alpha: float = 0.5
    gamma: float = 0.9
    tau: float = 0.2
    q_init: float | None = None
    alpha_h: float = 0.5
    beta: float = 1.0
    beta_decay: float = 0.998

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0 < self.alpha_h <= 1:
            raise ValueError(f"alpha_h must be in (0, 1], got {self.alpha_h}")
        if self.beta < 0:
            raise ValueError(f"beta must be >= 0, got {self.beta}")
        if not 0 < self.beta_decay <= 1:
            raise ValueError(f"beta_decay must be in (0, 1], got {self.beta_decay}")


class QLearner(TabularQLearner):
    """Tabular Q-learning with Boltzmann exploration; feedback is ignored (``q_learning``)."""

    def __init__(self, params: HumanRewardParams, rng: np.random.Generator):
        super().__init__(params, rng)
        self._h: dict[str, np.ndarray] = {}
        self.transitions = 0

    def human_reward(self, state: str) -> np.ndarray:
        """H[s]: the model of the human's feedback per action (0 where none was given)."""
        h = self._h.get(state)
        return h if h is not None else np.zeros(N_ACTIONS)

    @property
    def beta_now(self) -> float:
        """beta * beta_decay ** (transitions observed so far)."""
        return self.params.beta * self.params.beta_decay ** self.transitions

    def action_probabilities(self, state: str) -> np.ndarray:
        return boltzmann(self.q_values(state), self.params.tau)

    def shaped_reward(self, s: str, a: int, r: float) -> float:
        return r

    def observe(self, s: str, a: int, r: float, s2: str, done: bool) -> None:
        self._q_update(s, a, self.shaped_reward(s, a, r), s2, done)
        self.transitions += 1

    def receive_feedback(self, s: str, a: int, value: int) -> None:
        """Ignored: plain Q-learning learns from the MDP reward alone."""


class _HumanModel(QLearner):
    """A Q-learner that keeps the tabular model H of the human's feedback."""

    def receive_feedback(self, s: str, a: int, value: int) -> None:
        h = self._feedback_row(self._h, s, value)
        h[a] += self.params.alpha_h * (value - h[a])


class RewardShapingLearner(_HumanModel):
    """Knox & Stone's reward shaping: the Q-update's reward is ``r + beta_t * H[s, a]``."""

    def shaped_reward(self, s: str, a: int, r: float) -> float:
        return r + self.beta_now * float(self.human_reward(s)[a])


class ActionBiasingLearner(_HumanModel):
    """Knox & Stone's action biasing: act on ``Q[s] + beta_t * H[s]`` (selection only)."""

    def action_probabilities(self, state: str) -> np.ndarray:
        return boltzmann(self.q_values(state) + self.beta_now * self.human_reward(state), self.params.tau)


class ControlSharingLearner(_HumanModel):
    """Knox & Stone's control sharing: follow ``argmax H[s]`` with probability ``min(beta_t, 1)``."""

    def action_probabilities(self, state: str) -> np.ndarray:
        p = boltzmann(self.q_values(state), self.params.tau)
        h = self.human_reward(state)
        if not h.any():
            return p
        share = min(self.beta_now, 1.0)
        best = h >= h.max() - GREEDY_TIE
        return (1.0 - share) * p + share * best / best.sum()


def _factory(cls):
    def make(rng: np.random.Generator, **params):
        return cls(HumanRewardParams(**params), rng)

    make.__name__ = f"make_{cls.__name__}"
    make.__doc__ = f"``factory(rng=..., **params)`` of :class:`{cls.__name__}`."
    return make


make_q_learning = _factory(QLearner)
make_reward_shaping = _factory(RewardShapingLearner)
make_action_biasing = _factory(ActionBiasingLearner)
make_control_sharing = _factory(ControlSharingLearner)


# --- batched ------------------------------------------------------------------------------------

#: the combination technique of each learner above (``None``: plain Q-learning)
TECHNIQUES = (None, "reward_shaping", "action_biasing", "control_sharing")


class _Row(BatchRow):
    """Session i of a :class:`BatchHumanReward`."""

    __slots__ = ()

    def human_reward(self, state: str) -> np.ndarray:
        return self._b.h[self._i, self._index[state]]

    @property
    def beta_now(self) -> float:
        return self._b.beta_now(np.array([self._i]))[0]

    def action_probabilities(self, state: str) -> np.ndarray:
        return self._b.policy(np.array([self._i]), np.array([self._index[state]]))[0]


class BatchHumanReward(BatchTabular):
    """n sessions of :class:`QLearner` or one of its human-reward combinations, as ``(n, n_states, 6)`` arrays.

    ``technique``: None (``q_learning``), ``"reward_shaping"``, ``"action_biasing"`` or
    ``"control_sharing"``. Every formula is the scalar learner's, applied to rows in the same
    order of operations; ``beta_t`` comes from a table of ``beta * beta_decay ** t`` computed
    with Python's float power, as the scalar ``beta_now``. Actions are drawn by inverse CDF with
    one uniform per decision from each session's stream (``Generator.choice(6, p=p)``), greedy
    ties as ``Generator.choice(candidates)``.
    """

    row_class = _Row

    def __init__(self, n: int, state_index, rngs, technique: str | None = None, **params):
        if technique not in TECHNIQUES:
            raise ValueError(f"technique must be one of {TECHNIQUES}, got {technique!r}")
        super().__init__(n, state_index, rngs, HumanRewardParams(**params))
        self.technique = technique
        self.h = np.zeros((n, self.n_states, N_ACTIONS))
        self._h2 = self.h.reshape(n * self.n_states, N_ACTIONS)
        self.transitions = np.zeros(n, np.int64)
        self._beta: np.ndarray = np.zeros(0)

    def beta_now(self, idx: np.ndarray) -> np.ndarray:
        """``beta * beta_decay ** t`` of sessions ``idx`` (t: their observed transitions)."""
        t = self.transitions[idx]
        top = int(t.max(initial=0))
        if top >= len(self._beta):
            p = self.params
            self._beta = np.array([p.beta * p.beta_decay ** k for k in range(max(2 * top, 1024))])
        return self._beta[t]

    def policy(self, idx: np.ndarray, s: np.ndarray) -> np.ndarray:
        """(m, 6) acting policies of sessions ``idx`` in states ``s``."""
        rows = idx * self.n_states + s
        q = self._q2[rows]
        if self.technique == "action_biasing":
            q = q + self.beta_now(idx)[:, None] * self._h2[rows]
        z = (q - q.max(axis=1, keepdims=True)) / self.params.tau
        p = np.exp(z)
        p /= p.sum(axis=1, keepdims=True)
        if self.technique == "control_sharing":
            h = self._h2[rows]
            k = np.flatnonzero((h != 0).any(axis=1))
            if k.size:
                h = h[k]
                share = np.minimum(self.beta_now(idx[k]), 1.0)[:, None]
                best = h >= h.max(axis=1, keepdims=True) - GREEDY_TIE
                p[k] = (1.0 - share) * p[k] + share * best / best.sum(axis=1, keepdims=True)
        return p

    def observe(self, idx, s, a, r, s2, done) -> None:
        """One Q-learning update per session (reward shaping: from ``r + beta_t H[s, a]``)."""
        if self.technique == "reward_shaping":
            r = r + self.beta_now(idx) * self._h2[idx * self.n_states + s, a]
        self._q_update(idx, s, a, r, s2, done)
        self.transitions[idx] += 1

    def receive_feedback(self, idx, s, a, values) -> None:
        """``H[s, a] += alpha_h (h - H[s, a])``; plain Q-learning ignores feedback."""
        if self.technique is None:
            return
        rows = idx * self.n_states + s
        ha = self._h2[rows, a]
        self._h2[rows, a] = ha + self.params.alpha_h * (values - ha)


def _batch_factory(technique: str | None):
    def make(n: int, state_index, rngs, **params) -> BatchHumanReward:
        return BatchHumanReward(n, state_index, rngs, technique, **params)

    make.__name__ = f"batch_{technique or 'q_learning'}"
    make.__doc__ = f"``batch_factory(n=, state_index=, rngs=, **params)`` of {technique or 'q_learning'}."
    return make


batch_q_learning = _batch_factory(None)
batch_reward_shaping = _batch_factory("reward_shaping")
batch_action_biasing = _batch_factory("action_biasing")
batch_control_sharing = _batch_factory("control_sharing")
