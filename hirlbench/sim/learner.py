"""The learner contract, the one view of a learner that teachers see, and the engine's learner adapter.

A learner is a plugin (``register_learners``, :class:`~hirlbench.plugin.registry.LearnerSpec`); its
factory is called ``factory(rng=..., **params)`` once per session and returns an object with
(``docs/learners.md``):

- ``act(s) -> int``: the action to take in state key ``s`` (drawn from ``rng``);
- ``action_probabilities(s) -> (6,) array``: the acting policy;
- ``greedy_action(s) -> int``: the action of the post-session evaluation (ties from ``rng``;
  the engine swaps ``rng`` for the evaluation stream while it evaluates);
- ``observe(s, a, r, s2, done)``: every executed transition, demonstrated ones included;
- ``receive_feedback(s, a, value)``: the teacher's +1 / -1 on the action just executed;
- ``rng`` (a ``numpy.random.Generator``) and ``params`` (recorded; teachers read ``params.gamma``
  where it exists);
- optionally ``receive_demonstration(s, a)``: told, after ``observe``, that ``a`` in ``s`` was
  the teacher's move; and ``q_values(s)`` / ``feedback_delta(s)``, which teachers may read.

The engine advances many sessions at once over integer state numbers; :class:`ScalarLearners`
runs n scalar learners that way (one call each per step), so a learner that implements only the
scalar contract runs on every backend. A batched implementation (``LearnerSpec.batch_factory``)
is an optional speed-up with the same interface as :class:`ScalarLearners`.
"""

from __future__ import annotations

from dataclasses import asdict, is_dataclass
from typing import Any, Mapping, Protocol, Sequence

import numpy as np

from hirlbench.sim.teaching import GREEDY_TIE, N_ACTIONS, LearnerView  # noqa: F401  (the contract's, used here)



def params_dict(params: Any) -> dict[str, Any]:
    """A learner's ``params`` as a plain dict for records (``as_dict()``, a dataclass or a mapping)."""
    if hasattr(params, "as_dict"):
        return dict(params.as_dict())
    if is_dataclass(params) and not isinstance(params, type):
        return asdict(params)
    if isinstance(params, Mapping):
        return dict(params)
    return {} if params is None else {"value": params}


class BatchLearner(Protocol):
    """n sessions' learners over integer states (``idx``: session positions; ``s``: state numbers)."""

    def act(self, idx: np.ndarray, s: np.ndarray) -> np.ndarray: ...

    def observe(self, idx, s, a, r, s2, done) -> None: ...

    def receive_feedback(self, idx, s, a, values) -> None: ...

    def receive_demonstration(self, idx, s, a) -> None: ...

    def begin_evaluation(self, rngs: Sequence[np.random.Generator]) -> None: ...

    def greedy(self, idx: np.ndarray, s: np.ndarray) -> np.ndarray: ...

    def end_evaluation(self) -> None: ...

    def source(self, i: int) -> Any: ...

    def params_of(self, i: int) -> Any: ...


class ScalarLearners:
    """n scalar learners driven as one batch: one call per session per step, state numbers -> keys."""

    def __init__(self, learners: Sequence[Any], keys: Sequence[str]):
        self.learners = list(learners)
        self.keys = keys  # the env's list of state keys by number (it may grow)
        self._demo = [getattr(lr, "receive_demonstration", None) for lr in self.learners]
        self._saved: list[Any] = []

    def act(self, idx: np.ndarray, s: np.ndarray) -> np.ndarray:
        keys, lrs = self.keys, self.learners
        return np.array([lrs[i].act(keys[k]) for i, k in zip(idx.tolist(), s.tolist())], dtype=np.int64)

    def observe(self, idx, s, a, r, s2, done) -> None:
        keys, lrs = self.keys, self.learners
        for i, k, ai, ri, k2, d in zip(idx.tolist(), s.tolist(), a.tolist(), r.tolist(), s2.tolist(), done.tolist()):
            lrs[i].observe(keys[k], ai, ri, keys[k2], d)

    def receive_feedback(self, idx, s, a, values) -> None:
        for i, k, ai, v in zip(idx.tolist(), s.tolist(), a.tolist(), values.tolist()):
            self.learners[i].receive_feedback(self.keys[k], int(ai), int(v))

    def receive_demonstration(self, idx, s, a) -> None:
        for i, k, ai in zip(idx.tolist(), s.tolist(), a.tolist()):
            if self._demo[i] is not None:
                self._demo[i](self.keys[k], int(ai))

    def begin_evaluation(self, rngs: Sequence[np.random.Generator]) -> None:
        """Greedy evaluation breaks ties from each session's evaluation stream, not its learning one."""
        self._saved = [lr.rng for lr in self.learners]
        for lr, rng in zip(self.learners, rngs):
            lr.rng = rng

    def greedy(self, idx: np.ndarray, s: np.ndarray) -> np.ndarray:
        keys, lrs = self.keys, self.learners
        return np.array([lrs[i].greedy_action(keys[k]) for i, k in zip(idx.tolist(), s.tolist())], dtype=np.int64)

    def end_evaluation(self) -> None:
        for lr, rng in zip(self.learners, self._saved):
            lr.rng = rng

    def source(self, i: int) -> Any:
        return self.learners[i]

    def params_of(self, i: int) -> Any:
        return self.learners[i].params
