"""The teaching contract in one module: what a teacher is told and what it may answer.

A teacher has ``reset(session_context)`` and ``decide(step_context)``; ``decide`` returns
``None`` (do nothing), :class:`Feedback` or :class:`Demonstration`, and an optional
``decide_batch`` returns the same answers for many sessions as :class:`BatchAnswers`.
:func:`validate_decision` and :func:`check_answers` are the one rule of what is a valid answer
(the engine and the guard both call them); :class:`LearnerView` is what a teacher sees of the
learner; :class:`SessionContext` and :class:`StepContext` what it is told.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, Sequence

import numpy as np

from hirlbench.errors import HirlbenchError

#: Label codes used by datasets and decision models.
NONE, DEMONSTRATION, FEEDBACK = 0, 1, 2
LABELS: tuple[str, str, str] = ("none", "demonstration", "feedback")
LABEL_CODES: dict[str, int] = {name: code for code, name in enumerate(LABELS)}
#: the moves of every task: 0..5 (the six axis directions of the end effector)
N_ACTIONS = 6
GREEDY_TIE = 1e-12  #: probabilities within this of the maximum are tied
#: how a deployed learned teacher turns its predicted probabilities into one decision (``--decision``)
DECISION_MODES: tuple[str, ...] = ("argmax", "sample")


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
        if any(a < 0 or a >= N_ACTIONS for a in acts):
            raise ValueError(f"Demonstration actions must be in 0..5, got {list(acts)}")
        object.__setattr__(self, "actions", acts)


@dataclass(frozen=True)
class PastFeedback:
    """Evaluative feedback on the move of an earlier step of this session: +1 good, -1 bad.

    ``session_step`` names the judged step (1-based, as in ``StepContext.session_step``); it must
    lie within the teacher's ``feedback_window`` steps before the step being decided, and that
    step's row must not carry a label yet. The engine applies it to that step's state and
    action (``receive_feedback``), counts it against the feedback budget now, and the step's row
    carries it (docs/engine.md, "Feedback on a past step"). The step being decided runs the
    learner's move, unjudged.
    """

    value: int
    session_step: int

    def __post_init__(self) -> None:
        if self.value not in (1, -1):
            raise ValueError(f"PastFeedback value must be +1 or -1, got {self.value!r}")
        if isinstance(self.session_step, bool) or not isinstance(self.session_step, int) or self.session_step < 1:
            raise ValueError(f"PastFeedback session_step must be a step number >= 1, got {self.session_step!r}")


Decision = Feedback | Demonstration | PastFeedback | None


@dataclass
class SessionContext:
    """What a teacher is told once, when a session starts."""

    task_name: str  #: the registered task's name
    env: Any  #: the task environment (``expert_action()``, ``distance_to_goal()``, ...)
    learner: "LearnerView"  #: the one view of the learner teachers get (docs/engine.md)
    demo_budget: int  #: demonstrated moves the session allows in all
    feedback_budget: int  #: feedback signals the session allows in all
    seconds_per_step: float  #: simulated seconds one move takes (the session clock)
    rng: np.random.Generator  #: the teacher's own random stream, seeded per session
    session_id: str = ""  #: the session's id (unique in the run)
    participant_id: str = ""  #: the recorded person a session stands for, where there is one
    extra: dict[str, Any] = field(default_factory=dict)  #: what the run gives teachers (``content_policy`` for learned ones)


@dataclass
class StepContext:
    """What a teacher sees at a decision point, before the learner's action is executed.

    ``learner_action`` is the action the learner has chosen for this step; feedback judges it,
    a demonstration replaces it. ``features`` is the paper's feature vector
    (see :data:`hirlbench.data.features.FEATURES`), computed by the one feature function.
    """

    features: np.ndarray  #: the six features (``FEATURES`` order), float64, shape (6,)
    feature_values: dict[str, float]  #: the same features by name
    state_key: str  #: the learner's state (``env.state_key``: ``"i,j,k"`` on the grid tasks, ``"|g"`` added for the target index)
    learner_action: int  #: the move 0..5 the learner has chosen (feedback judges it)
    last_action: int  #: the action executed at the previous step of this episode, -1 at the start
    episode: int  #: episode within the session, from 1
    step: int  #: step within the episode, from 1
    session_step: int  #: step within the session, from 1
    demo_budget_left: int  #: demonstrated moves still allowed (a longer demonstration is cut)
    feedback_budget_left: int  #: feedback signals still allowed (more are ignored and counted)
    learner: "LearnerView"  #: the read-only view of the learner (the session's :class:`LearnerView`)
    env: Any  #: the task environment, at the state the learner is in
    distance_to_goal: float  #: metres from the end effector to the current target
    cum_reward: float  #: reward summed over the episode so far


@dataclass
class RecordedSession:
    """What a teacher is told when asked to state its decision distribution on a recorded session
    (the optional ``decision_distribution(rows, recorded)`` and ``valence_distribution(rows,
    recorded)``; docs/plugin-hooks.md).

    ``rows`` are the session's schema-v1 rows in order (docs/dataset-schema.md); ``optimal`` maps
    each state key of the task to its shortest-path actions (``optimal_actions_by_state()``);
    ``expert`` each state key to the expert's one-step model there, ``(rewards, moves left after
    each move, moves left here)`` (:func:`hirlbench.data.judge.expert_outcomes`; None when the task
    cannot say); ``gamma`` the discount of the run's learner (None: it has none); ``extra`` holds
    what a run gives teachers (``content_policy``: the training folds' policy).
    """

    task_name: str
    optimal: Any  #: {state_key: frozenset of shortest-path actions}, or None when the task cannot say
    demo_budget: int
    feedback_budget: int
    extra: dict[str, Any] = field(default_factory=dict)
    expert: Any = None  #: {state_key: (rewards, moves left after each move, moves left here)}, or None
    gamma: float | None = None  #: the run's learner's discount (``params.gamma``), or None


class Teacher(Protocol):
    """A runtime teacher.

    Optional: ``decision_distribution(rows, recorded: RecordedSession) -> (n, 3) array``, the
    probabilities of none / demonstration / feedback the teacher gives at each of the recorded
    session's ``rows`` (each row: the moment before its step, with the recorded history before
    it). Only decision points are scored (rows that are not the continuation of a
    demonstration); it is what ``decision_nll`` reads. Optional too: ``valence_distribution(rows,
    recorded) -> (n,) array``, P(+1 | the teacher gives feedback at that row), read at the rows
    whose label is feedback (``valence_nll``).
    """

    def reset(self, session_context: SessionContext) -> None: ...

    def decide(self, step_context: StepContext) -> Decision: ...


class InvalidDecision(HirlbenchError, TypeError):
    """A teacher's ``decide`` returned something that is not a valid answer."""


def validate_decision(decision: Any) -> Feedback | Demonstration | PastFeedback | None:
    """``decision`` if it is ``None``, a valid :class:`Feedback` or a valid :class:`Demonstration`.

    Anything else raises :class:`InvalidDecision` with the reason (the wrong type, a feedback
    value other than +1/-1, an empty demonstration or an action outside 0..5).
    """
    if decision is None:
        return None
    if type(decision) is Feedback or isinstance(decision, Feedback):
        value = decision.value
        if isinstance(value, bool) or not isinstance(value, int) or value not in (1, -1):
            raise InvalidDecision(f"decide returned Feedback({value!r}); a feedback value must be +1 or -1")
        return decision
    if isinstance(decision, PastFeedback):
        value, step = decision.value, decision.session_step
        if isinstance(value, bool) or not isinstance(value, int) or value not in (1, -1):
            raise InvalidDecision(f"decide returned PastFeedback({value!r}, ...); a feedback value must be +1 or -1")
        if isinstance(step, bool) or not isinstance(step, int) or step < 1:
            raise InvalidDecision(f"decide returned PastFeedback(..., session_step={step!r}); it must be a step number >= 1")
        return decision
    if isinstance(decision, Demonstration):
        actions = decision.actions
        if not isinstance(actions, tuple) or not actions:
            raise InvalidDecision(f"decide returned Demonstration({actions!r}); it needs at least one action")
        for a in actions:
            if isinstance(a, bool) or not isinstance(a, int) or not 0 <= a < N_ACTIONS:
                raise InvalidDecision(
                    f"decide returned Demonstration({list(actions)!r}); actions must be integers in 0..{N_ACTIONS - 1}"
                )
        return decision
    raise InvalidDecision(
        f"decide returned {short_repr(decision)} (a {type(decision).__name__}); "
        "expected None, Feedback or Demonstration (or PastFeedback)"
    )


def short_repr(value: Any) -> str:
    """``repr(value)``, cut to 60 characters (for error messages about a plugin's answer)."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


@dataclass
class BatchAnswers:
    """A ``decide_batch`` answer as arrays, for the m deciding positions of a :class:`StepBatch`.

    ``kind[w]``: ``NONE`` (0), ``DEMONSTRATION`` (1) or ``FEEDBACK`` (2); ``value[w]``: +1 / -1
    where ``kind`` is feedback (anything elsewhere); ``demo_moves`` (k, L) and ``demo_lengths``
    (k,): the k demonstrations' moves in position order, row r's first ``demo_lengths[r]``
    entries (the rest is padding). The engine applies them as it applies the equivalent
    ``Feedback`` / ``Demonstration`` objects (the same checks, the same budgets), in array
    operations.
    """

    kind: np.ndarray
    value: np.ndarray | None = None
    demo_moves: np.ndarray | None = None
    demo_lengths: np.ndarray | None = None



def batched_decide(teachers: Sequence[Any]) -> Any:
    """The teachers' common ``decide_batch`` when they are all of one class that has it, else None."""
    kinds = {type(t) for t in teachers}
    return getattr(next(iter(kinds)), "decide_batch", None) if len(kinds) == 1 else None



def check_answers(ans: BatchAnswers, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The positions answering feedback and demonstrations, after :func:`validate_decision`'s checks in array form."""
    kind = np.asarray(ans.kind)
    if kind.shape != (m,) or not ((kind == 0) | (kind == DEMONSTRATION) | (kind == FEEDBACK)).all():
        raise InvalidDecision(f"decide_batch returned BatchAnswers with kinds {kind!r}; expected {m} codes 0, 1 or 2")
    fw, dw = np.flatnonzero(kind == FEEDBACK), np.flatnonzero(kind == DEMONSTRATION)
    if fw.size and not (np.abs(np.asarray(ans.value)[fw]) == 1).all():
        raise InvalidDecision("decide_batch returned feedback values other than +1/-1")
    if dw.size:
        moves, lengths = np.asarray(ans.demo_moves), np.asarray(ans.demo_lengths)
        if moves.ndim != 2 or len(moves) != dw.size or lengths.shape != (dw.size,) or (lengths < 1).any() \
                or (lengths > moves.shape[1]).any():
            raise InvalidDecision("decide_batch returned demonstrations without one row of at least one move each")
        inside = np.arange(moves.shape[1]) < lengths[:, None]
        if ((moves < 0) | (moves >= N_ACTIONS))[inside].any():
            raise InvalidDecision("decide_batch returned demonstration moves outside 0..5")
    return kind, fw, dw


class LearnerView:
    """What a teacher sees of one session's learner, the same on every backend (read only).

    ``action_probabilities(s)``, ``greedy_action(s)``, ``params``, and ``q_values(s)`` /
    ``feedback_delta(s)`` where the learner has them (an AttributeError naming the learner
    otherwise). ``greedy_action`` breaks ties from the view's own stream, so a teacher that asks
    does not move the learner's random stream.
    """

    __slots__ = ("_src", "_rng", "_name", "params")

    def __init__(self, source: Any, params: Any, rng: np.random.Generator, name: str = "learner"):
        self._src, self._rng, self._name, self.params = source, rng, name, params

    def _need(self, attr: str):
        fn = getattr(self._src, attr, None)
        if fn is None:
            raise AttributeError(f"learner {self._name!r} does not expose {attr}(state)")
        return fn

    def q_values(self, state: str) -> np.ndarray:
        """The learner's six Q-values in ``state`` (learners that have them)."""
        return self._need("q_values")(state)

    def feedback_delta(self, state: str) -> np.ndarray:
        """The learner's net feedback per action in ``state`` (policy-shaping learners)."""
        return self._need("feedback_delta")(state)

    def action_probabilities(self, state: str) -> np.ndarray:
        """The learner's acting distribution over the six moves in ``state``."""
        return self._src.action_probabilities(state)

    def greedy_action(self, state: str) -> int:
        """The most likely move of the acting distribution, ties broken from the view's own stream."""
        p = np.asarray(self.action_probabilities(state), dtype=float)
        best = np.flatnonzero(p >= p.max() - GREEDY_TIE)
        return int(best[0] if len(best) == 1 else self._rng.choice(best))
