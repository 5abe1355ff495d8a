"""What both persona versions (:mod:`hirlbench_teachers.persona`, :mod:`hirlbench_teachers.persona_v1`) do alike.

``persona_v1`` must keep regenerating ``hirl-synth-v1`` byte for byte
(``tests/test_dataset_bundled.py``): a change here changes both versions' sessions.
"""

from __future__ import annotations

from typing import Any

from hirlbench import StepContext

#: the longest demonstration a persona gives (moves)
MAX_DEMO_LENGTH = 12


class PersonaBase:
    """A person watching the learner's progress and demonstrating with some noise.

    A subclass's ``reset`` sets ``rng``, ``env`` and ``episode`` (-1 before the first step), and
    ``persona`` has ``demo_mean``, ``demo_sd`` and ``demo_noise``.
    """

    rng: Any
    env: Any
    persona: Any

    def _new_episode(self, ctx: StepContext) -> None:
        self.episode = ctx.episode
        self.best = self.env.shortest_path_length()
        self.since_progress = 0

    def _watch_progress(self, ctx: StepContext) -> int:
        """The shortest path's length from here, after the step's bookkeeping: a new episode starts
        :meth:`_new_episode`; ``since_progress`` counts the moves since that length last got shorter."""
        if ctx.episode != self.episode:
            self._new_episode(ctx)
        remaining = self.env.shortest_path_length()
        if remaining < self.best:
            self.best, self.since_progress = remaining, 0
        else:
            self.since_progress += 1
        return remaining

    def _demonstration(self, budget_left: int) -> list[int]:
        """A length drawn from N(demo_mean, demo_sd), rounded, within 1..min(MAX_DEMO_LENGTH, budget left):
        that many expert moves, each replaced by a uniform random move with probability ``demo_noise``."""
        p = self.persona
        length = int(round(self.rng.normal(p.demo_mean, p.demo_sd)))
        length = max(1, min(length, MAX_DEMO_LENGTH, budget_left))
        plan = list(self.env.expert_path(length))
        for i in range(len(plan)):
            if self.rng.random() < p.demo_noise:
                plan[i] = int(self.rng.integers(6))
        return plan or [int(self.env.expert_action())]
