"""The runtime contracts plugins are written against, as typing Protocols (checked by :mod:`hirlbench.plugin.testing`).

Nothing here is a base class to inherit from: a plugin's objects only need the members below
(structural typing). ``isinstance`` works for the ``runtime_checkable`` ones.
"""

from __future__ import annotations

from typing import Any, Mapping, Protocol, Sequence, runtime_checkable

import numpy as np

from hirlbench.sim.teaching import Decision, SessionContext, StepContext


@runtime_checkable
class Task(Protocol):
    """A task environment: gymnasium's API plus what teachers and the session engine read.

    ``action_space`` is ``gymnasium.spaces.Discrete(6)``; every move costs -1 (a task may add a
    penalty for a blocked move, never for a shortest-path one). The members below are all the
    session engine and the built-in teachers read of a single env; the optional
    :class:`ExpertModel` (``action_outcomes()``) makes the scripted teachers' judgement of every
    move exact, and a batch env's :class:`BatchExpertModel` lets them decide for all copies at once.
    ``hirlbench.testing.check_task`` checks all of it.
    """

    action_space: Any  #: ``gymnasium.spaces.Discrete(6)``: 0 +x, 1 -x, 2 +y, 3 -y, 4 +z, 5 -z
    #: simulated seconds one move takes (the study's pace); features and timings use it
    seconds_per_step: float
    #: the session time limit in simulated seconds (the session ends Time after it)
    session_time_limit: float
    #: moves after which an episode is truncated
    max_episode_steps: int

    @property
    def state_key(self) -> str:
        """The discretised state (for the grid tasks ``"i,j,k"``, with ``"|g"`` for the target index)."""

    def reset(self, *, seed: int | None = None, options: Mapping[str, Any] | None = None) -> tuple[Any, dict]:
        """Start an episode (gymnasium); the same seed gives the same start."""

    def step(self, action: int) -> tuple[Any, float, bool, bool, dict]:
        """One of the six moves 0..5 (gymnasium): observation, reward (-1 per move), terminated, truncated, info."""

    def distance_to_goal(self) -> float:
        """Euclidean distance (m) from the end effector to the current target."""

    def expert_action(self) -> int | None:
        """One shortest-path move (obstacle-aware); None at the goal."""

    def optimal_actions(self) -> list[int]:
        """Every move that lies on some shortest path from the current state (teachers judge moves with it)."""

    def optimal_path_length(self) -> int:
        """Moves on a shortest path from the start state to the goal."""

    def shortest_path_length(self) -> int:
        """Moves left on a shortest path from the current state."""

    def expert_path(self, max_len: int | None = None) -> list[int]:
        """The expert's next moves from the current state (at most ``max_len``)."""

    def geometry(self) -> dict[str, Any]:
        """The task's fixed geometry, JSON-able, recorded with every result."""

    def close(self) -> None:
        """Release the backend (a pybullet client)."""


@runtime_checkable
class ExpertModel(Protocol):
    """Optional on a :class:`Task`: the expert's one-step model, read without moving the env."""

    def action_outcomes(self) -> tuple[Sequence[float], Sequence[int]]:
        """Per action 0..5: the reward the move would give and the moves left after it (0 if it ends the episode).

        The scripted teachers' improvement, advantage, expert Q and importance are computed from
        it (docs/teachers-scripted.md). Without it they assume -1 per move and that every move
        not in ``optimal_actions()`` leaves ``shortest_path_length()`` moves.
        """


@runtime_checkable
class BatchExpertModel(Protocol):
    """Optional on a task's batch env (``TaskSpec.batch_factory``): :class:`ExpertModel` for every state.

    States are the batch env's state numbers (``state_keys[s]``, ``state_ids(idx)``).
    """

    #: hashable, equal for batch envs with equal tables (teachers compute them once per key)
    expert_model_key: Any

    def action_outcomes_by_state(self) -> Sequence[tuple[Sequence[float], Sequence[int]]]:
        """Per state number: the single env's ``action_outcomes()`` there."""

    def shortest_path_length_by_state(self) -> np.ndarray:
        """(n_states,) moves left on a shortest path from every state."""

    def expert_path_by_state(self) -> Sequence[Sequence[int]]:
        """Per state number: the single env's ``expert_path()`` from there to the goal."""


@runtime_checkable
class Learner(Protocol):
    """One session's learner, built by ``LearnerSpec.factory(rng=..., **params)`` (docs/learners.md).

    Optional members, used where present: ``receive_demonstration(s, a)``, ``q_values(s)``,
    ``feedback_delta(s)``.
    """

    rng: np.random.Generator  #: the session's learner stream (swapped for the evaluation stream meanwhile)
    params: Any  #: recorded in every result; teachers read ``params.gamma`` where it exists

    def act(self, state: str) -> int:
        """The action to take in ``state`` (drawn from ``rng``)."""

    def action_probabilities(self, state: str) -> np.ndarray:
        """The acting policy over the six moves."""

    def greedy_action(self, state: str) -> int:
        """The action of the post-session evaluation."""

    def observe(self, s: str, a: int, r: float, s2: str, done: bool) -> None:
        """Every executed move, demonstrated ones included."""

    def receive_feedback(self, s: str, a: int, value: int) -> None:
        """The teacher's +1 / -1 on the move just executed."""


@runtime_checkable
class Teacher(Protocol):
    """A runtime teacher (``TeacherSpec(family="scripted").factory(**params)`` returns one)."""

    def reset(self, session_context: SessionContext) -> None:
        """A session starts: its context (task env, learner, budgets, the teacher's own ``rng``)."""

    def decide(self, step_context: StepContext) -> Decision:
        """None, ``Feedback(+1|-1)`` on the learner's chosen move, or ``Demonstration(moves)``.

        Draw randomness only from ``session_context.rng``, so a session seed fixes every answer.
        A teacher may also expose ``sources`` (a ``Counter`` of where its answers came from),
        which runs record as ``content_sources``.

        Optional, not part of the Protocol's required methods: ``decision_distribution(rows,
        recorded: RecordedSession) -> np.ndarray`` of shape (len(rows), 3), the probabilities of
        none / demonstration / feedback the teacher gives at each row of a recorded session
        (schema v1, in order; each row the moment before its step, given the recorded history).
        ``decision_nll`` reads it at people's decision points; raise ``ValueError`` where it is not
        defined (docs/plugin-hooks.md). Optional too: ``valence_distribution(rows, recorded) ->
        np.ndarray`` of shape (len(rows),), P(+1 | the teacher gives feedback at that row);
        ``valence_nll`` reads it at the people's feedback rows.
        """


class DecisionModel(Protocol):
    """A learned teacher's model (``TeacherSpec(family="learned").factory(**params)``): scikit-learn style."""

    def fit(self, X: np.ndarray, y: np.ndarray) -> "DecisionModel":
        """Fit on the six features (``hirlbench.data.features.FEATURES``), labels 0 none, 1 demonstration, 2 feedback."""

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Labels 0/1/2 per row."""

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """Probabilities of the three labels per row (rows sum to 1)."""


class DownstreamMetric(Protocol):
    """``MetricSpec(kind="downstream").fn``: one number per session from its ``metrics`` mapping (NaN if undefined)."""

    def __call__(self, metrics: Mapping[str, Any]) -> float: ...


class RealismMetric(Protocol):
    """``MetricSpec(kind="realism").fn``: simulated sessions vs human sessions (dicts with ``metrics`` and ``trace``)."""

    def __call__(self, sim: Sequence[Mapping[str, Any]], human: Sequence[Mapping[str, Any]]) -> float: ...


class PredictiveMetric(Protocol):
    """``MetricSpec(kind="predictive").fn``: true labels vs predicted labels."""

    def __call__(self, y_true: Sequence[int], y_pred: Sequence[int]) -> float: ...
