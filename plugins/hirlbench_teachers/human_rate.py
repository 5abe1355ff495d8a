"""The ``human_rate`` baseline: intervenes at random with the dataset's label rates, answering
with the paper's content policy (:mod:`hirlbench.fit.deploy`)."""

from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np

from hirlbench.fit.deploy import VALENCE_EPSILON, answer
from hirlbench.sim.teaching import SessionContext, StepContext


class HumanRateTeacher:
    """Intervenes at random with the dataset's label frequencies, answering with the content policy.

    The baseline a learned decision model must beat: same content, no model of *when*.
    Needs the run's content policy (``session_context.extra["content_policy"]``).
    """

    def reset(self, session_context: SessionContext) -> None:
        policy = session_context.extra.get("content_policy")
        if policy is None:
            raise ValueError("teacher 'human_rate' needs a dataset: run it through `hirlbench run`")
        self.policy = policy
        self.rng = session_context.rng
        share = policy.label_share
        self.p = np.array([share["none"], share["demonstration"], share["feedback"]], dtype=float)
        self.p /= self.p.sum()
        self.sources = Counter()

    def decide(self, ctx: StepContext):
        label = int(self.rng.choice(3, p=self.p))
        return answer(label, ctx, self.policy, self.rng, self.sources)

    def decision_distribution(self, rows: Any, recorded: Any) -> np.ndarray:
        """The label shares of the run's content policy (the training folds' data) at every row."""
        policy = recorded.extra.get("content_policy")
        if policy is None:
            raise ValueError("teacher 'human_rate' needs a dataset's content policy to state its distribution")
        share = policy.label_share
        p = np.array([share["none"], share["demonstration"], share["feedback"]], dtype=float)
        return np.tile(p / p.sum(), (len(rows), 1))

    def valence_distribution(self, rows: Any, recorded: Any) -> np.ndarray:
        """The content policy's feedback sign (:meth:`~hirlbench.fit.deploy.ContentPolicy.feedback`: the
        recorded majority for the (state, move), else for the state, else +1 iff the move is on a
        shortest path) at each row, stated with probability 1 − ε/2 (ε = ``VALENCE_EPSILON``)."""
        policy = recorded.extra.get("content_policy")
        if policy is None:
            raise ValueError("teacher 'human_rate' needs a dataset's content policy to state its valence")
        optimal = recorded.optimal or {}
        values = []
        for key, action in zip(rows["state_key"].astype(str).tolist(), rows["action"].astype(int).tolist()):
            value = policy.feedback_by_state_action.get((key, action))
            if value is None:
                value = policy.feedback_by_state.get(key)
            if value is None:
                value = 1 if action in optimal.get(key, ()) else -1
            values.append(value)
        return np.where(np.asarray(values) > 0, 1.0 - VALENCE_EPSILON / 2, VALENCE_EPSILON / 2)

    @staticmethod
    def decide_batch(teachers: "list[HumanRateTeacher]", batch: Any) -> dict[int, Any]:
        """:meth:`decide` for many sessions: the label draws as one inverse-CDF step."""
        from hirlbench.sim.rng import inverse_cdf

        p = np.stack([t.p for t in teachers])
        labels = inverse_cdf(p, np.array([t.rng.random() for t in teachers]))
        out = {}
        for w in np.flatnonzero(labels != 0).tolist():
            t = teachers[w]
            out[w] = answer(int(labels[w]), batch.context(w), t.policy, t.rng, t.sources)
        return out
