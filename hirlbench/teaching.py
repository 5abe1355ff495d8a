"""The teacher runtime interface: what a teacher answers and what it is told.

A teacher has ``reset(session_context)`` and ``decide(step_context)``; ``decide`` returns
``None`` (do nothing), :class:`Feedback` or :class:`Demonstration`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, Sequence

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from hirlbench.learner import LearnerView

#: Label codes used by datasets and decision models.
NONE, DEMONSTRATION, FEEDBACK = 0, 1, 2
LABELS: tuple[str, str, str] = ("none", "demonstration", "feedback")
LABEL_CODES: dict[str, int] = {name: code for code, name in enumerate(LABELS)}


@dataclass(frozen=True)
class Feedback:
    """Evaluative feedback on the learner's action of this step: +1 good, -1 bad."""

    value: int

    def __post_init__(self) -> None:
        if self.value not in (1, -1):
            raise ValueError(f"Feedback value must be +1 or -1, got {self.value!r}")


@dataclass(frozen=True)
class Demonstration:
    """Take over for a sequence of moves (action indices 0-5), executed instead of the learner's."""

    actions: tuple[int, ...]

    def __init__(self, actions: Sequence[int]) -> None:
        acts = tuple(int(a) for a in actions)
        if not acts:
            raise ValueError("A Demonstration needs at least one action")
        if any(a < 0 or a > 5 for a in acts):
            raise ValueError(f"Demonstration actions must be in 0..5, got {list(acts)}")
        object.__setattr__(self, "actions", acts)


Decision = Feedback | Demonstration | None


@dataclass
class SessionContext:
    """What a teacher is told once, when a session starts."""

    task_name: str
    env: Any  #: the task environment (``expert_action()``, ``distance_to_goal()``, ...)
    learner: "LearnerView"  #: the one view of the learner teachers get (docs/engine.md)
    demo_budget: int
    feedback_budget: int
    seconds_per_step: float
    rng: np.random.Generator  #: the teacher's own random stream, seeded per session
    session_id: str = ""
    participant_id: str = ""
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass
class StepContext:
    """What a teacher sees at a decision point, before the learner's action is executed.

    ``learner_action`` is the action the learner has chosen for this step; feedback judges it,
    a demonstration replaces it. ``features`` is the paper's feature vector
    (see :data:`hirlbench.data.features.FEATURES`), computed by the one feature function.
    """

    features: np.ndarray
    feature_values: dict[str, float]
    state_key: str
    learner_action: int
    last_action: int  #: the action executed at the previous step of this episode, -1 at the start
    episode: int
    step: int  #: step within the episode, from 1
    session_step: int  #: step within the session, from 1
    demo_budget_left: int
    feedback_budget_left: int
    learner: "LearnerView"
    env: Any
    distance_to_goal: float
    cum_reward: float


class Teacher(Protocol):
    """A runtime teacher."""

    def reset(self, session_context: SessionContext) -> None: ...

    def decide(self, step_context: StepContext) -> Decision: ...
