"""``none``: the teacher that never intervenes (the lower bound)."""

from __future__ import annotations

from typing import Any


from hirlbench import SessionContext, StepContext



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
