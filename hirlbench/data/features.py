"""The one feature function, shared by dataset generation, training and deployment.

Every feature describes the moment of decision, before the step's action is executed
(docs/dataset-schema.md). Two feature sets (``feature_set``):

``paper`` (the default, the paper's six, Table I):

=====================  =======================================================
``demo_followed``      cumulative demonstration steps so far / demonstration budget
``feedback_followed``  cumulative feedback signals so far / feedback budget
``t_episode``          simulated seconds elapsed in the episode
``t_session``          simulated seconds elapsed in the session ("game time")
``distance_to_goal``   Euclidean distance (m) from the end effector to the current target
``cum_reward``         reward accumulated in the episode so far
=====================  =======================================================

``history``: the six, then the session's history before this row (:data:`HISTORY_FEATURES`,
kept by :class:`SessionHistory`, the one running state of both paths):

=======================  =====================================================================
``since_feedback``       seconds since the session's last feedback row (since the start: none yet)
``since_demonstration``  seconds since the session's last demonstrated move (since the start: none)
``recent_good``          good moves among the learner's last five executed moves of the session
``stuck``                the learner's moves in this episode since its last good move or the
                         last demonstration (a run of moves off every shortest path)
``in_demonstration``     1 if the previous step of this episode was a demonstrated move
``move_good``            1 if the learner's move of this step is on a shortest path (the task's
                         ``optimal_actions_by_state()``); on a dataset's demonstration row, where
                         the learner's move was replaced and is not recorded, its previous move's
                         (docs/teachers-learned.md, *Feature sets*)
=======================  =====================================================================

"Good" is the task's ``optimal_actions_by_state()`` (:func:`hirlbench.data.judge.optimal_moves`);
a learner move executed means a row labelled ``none`` or ``feedback``. Offline the history is
read from a session's rows in order (:func:`history_columns`); online the deployed teacher keeps
one :class:`SessionHistory` per session, fed at each of its decisions (it is never asked during
a demonstration, and every step it is not asked is a demonstrated move: the definitions need
nothing else of those steps).
"""

from __future__ import annotations

from collections import deque
from typing import Any, Mapping

import numpy as np

FEATURES: tuple[str, ...] = (
    "demo_followed",
    "feedback_followed",
    "t_episode",
    "t_session",
    "distance_to_goal",
    "cum_reward",
)

#: the history features, after the six in the ``history`` set
HISTORY_FEATURES: tuple[str, ...] = (
    "since_feedback",
    "since_demonstration",
    "recent_good",
    "stuck",
    "in_demonstration",
    "move_good",
)

#: feature set name -> its feature names, in column order
FEATURE_SETS: dict[str, tuple[str, ...]] = {"paper": FEATURES, "history": FEATURES + HISTORY_FEATURES}
DEFAULT_FEATURE_SET = "paper"

#: dataset columns the features are computed from
FEATURE_COLUMNS: tuple[str, ...] = (
    "cum_demo_steps",
    "demo_budget",
    "cum_feedback",
    "feedback_budget",
    "t_episode",
    "t_session",
    "distance_to_goal",
    "cum_reward",
)
#: how many of the learner's last moves ``recent_good`` looks at
RECENT_MOVES = 5

_NONE, _DEMONSTRATION, _FEEDBACK = "none", "demonstration", "feedback"


def check_feature_set(name: Any) -> str:
    """``name`` if it is a feature set, else a ``ValueError`` naming the sets."""
    if name not in FEATURE_SETS:
        raise ValueError(f"features must be one of {', '.join(FEATURE_SETS)}, got {name!r}")
    return name


class SessionHistory:
    """The running history of one session, from which the history features of a row are read.

    ``features(...)`` gives a row's history features (before its decision); ``record(...)`` is
    told what happened at that row afterwards. Offline every row of a session is recorded;
    online only the rows the teacher decides at, which are every row but a demonstration's
    continuations: a row after a recorded demonstration row is read as following a run of
    demonstrated moves up to the row before it (``t_prev``), which is what they are.
    """

    __slots__ = ("last_feedback", "last_demo", "label", "episode", "recent", "stuck")

    def __init__(self) -> None:
        self.last_feedback: float | None = None  #: t_session of the last feedback row
        self.last_demo: float | None = None  #: t_session of the last demonstration row recorded
        self.label: str | None = None  #: label of the last row recorded
        self.episode: int | None = None  #: episode of the last row recorded
        self.recent: deque[bool] = deque(maxlen=RECENT_MOVES)  #: goodness of the learner's last moves
        self.stuck = 0  #: the learner's moves off a shortest path since the last good move or demonstration

    def features(self, t_session: float, t_prev: float, episode: int, step: int,
                 good: bool | None) -> tuple[float, ...]:
        """The history features (:data:`HISTORY_FEATURES` order) of a row at ``t_session`` (``t_prev``:
        the session's previous row's ``t_session``), before its decision; ``good``: the learner's move
        is good (None: not recorded, a dataset's demonstration row: its previous move's, 0 if none)."""
        if good is None:
            good = bool(self.recent[-1]) if self.recent else False
        after_demo = self.label == _DEMONSTRATION  # every row since that one was demonstrated
        if after_demo:  # the last demonstrated move was the previous row's (kept: reading again is the same)
            self.last_demo = t_prev
        last_demo = self.last_demo
        stuck = 0 if (after_demo or episode != self.episode) else self.stuck
        return (
            t_session - (self.last_feedback if self.last_feedback is not None else 0.0),
            t_session - (last_demo if last_demo is not None else 0.0),
            float(sum(self.recent)),
            float(stuck),
            float(after_demo and step > 1),
            float(good),
        )

    def record(self, t_session: float, episode: int, label: str, good: bool) -> None:
        """What happened at the row at ``t_session``: its ``label`` and whether its move was good."""
        if episode != self.episode:
            self.stuck = 0
        self.episode, self.label = episode, label
        if label == _DEMONSTRATION:
            self.last_demo, self.stuck = t_session, 0
            return
        if label == _FEEDBACK:
            self.last_feedback = t_session
        self.recent.append(bool(good))
        self.stuck = 0 if good else self.stuck + 1


def move_good(state_keys: Any, actions: Any, optimal: Mapping[str, Any] | None) -> np.ndarray:
    """Per row: its action is in ``optimal[state_key]`` (False where the table has no entry or is None)."""
    if not optimal:
        return np.zeros(len(actions), dtype=bool)
    return np.array([int(a) in optimal.get(str(k), ()) for k, a in zip(state_keys, actions)], dtype=bool)


def history_columns(frame: Any, optimal: Mapping[str, Mapping[str, Any]] | None) -> dict[str, np.ndarray]:
    """The history features of every row of a dataset ``frame`` (aligned with its rows), each session
    read in time order by one :class:`SessionHistory`.

    ``optimal``: ``{task: {state_key: good moves}}``; a task without a table counts its moves as
    not good.
    """
    n = len(frame)
    out = np.zeros((n, len(HISTORY_FEATURES)))
    if n == 0:
        return dict(zip(HISTORY_FEATURES, out.T))
    good = np.zeros(n, dtype=bool)
    tasks = frame["task"].astype(str).to_numpy()
    keys, actions = frame["state_key"].astype(str).to_numpy(), frame["action"].to_numpy()
    for task in np.unique(tasks):
        at = np.flatnonzero(tasks == task)
        good[at] = move_good(keys[at], actions[at], (optimal or {}).get(task))
    order = np.lexsort((frame["step"].to_numpy(), frame["episode"].to_numpy(),
                        frame["session_id"].astype(str).to_numpy()))
    session = frame["session_id"].astype(str).to_numpy()[order]
    t = frame["t_session"].to_numpy(dtype=float)[order]
    episode, step = frame["episode"].to_numpy()[order], frame["step"].to_numpy()[order]
    label, g = frame["label"].astype(str).to_numpy()[order], good[order]
    history, previous = None, None
    for r in range(n):
        if session[r] != previous:
            history, previous, t_prev = SessionHistory(), session[r], 0.0
        learner_move = None if label[r] == _DEMONSTRATION else bool(g[r])  # a demonstrated move is not the learner's
        out[order[r]] = history.features(t[r], t_prev, int(episode[r]), int(step[r]), learner_move)
        history.record(t[r], int(episode[r]), label[r], bool(g[r]))
        t_prev = t[r]
    return dict(zip(HISTORY_FEATURES, out.T))


def compute_features(table: Mapping[str, Any] | Any, feature_set: str = DEFAULT_FEATURE_SET,
                     optimal: Mapping[str, Mapping[str, Any]] | None = None) -> np.ndarray:
    """Feature matrix (n_rows, len(FEATURE_SETS[feature_set])) from dataset columns: a DataFrame,
    or a mapping of scalars/arrays.

    ``history``: the table's :data:`HISTORY_FEATURES` columns where it has them (the deployed
    teacher passes its :class:`SessionHistory`'s), else :func:`history_columns` of the table's
    rows with ``optimal`` (``{task: {state_key: good moves}}``).
    """
    check_feature_set(feature_set)
    col = {c: np.atleast_1d(np.asarray(table[c], dtype=float)) for c in FEATURE_COLUMNS}
    demo_budget = np.where(col["demo_budget"] > 0, col["demo_budget"], 1.0)
    feedback_budget = np.where(col["feedback_budget"] > 0, col["feedback_budget"], 1.0)
    paper = [
        col["cum_demo_steps"] / demo_budget,
        col["cum_feedback"] / feedback_budget,
        col["t_episode"],
        col["t_session"],
        col["distance_to_goal"],
        col["cum_reward"],
    ]
    if feature_set == "paper":
        return np.column_stack(paper)
    have = all(c in table for c in HISTORY_FEATURES) if isinstance(table, Mapping) else \
        all(c in table.columns for c in HISTORY_FEATURES)
    history = table if have else history_columns(table, optimal)
    n = max(len(c) for c in paper)
    extra = [np.broadcast_to(np.atleast_1d(np.asarray(history[c], dtype=float)), (n,)) for c in HISTORY_FEATURES]
    return np.column_stack([np.broadcast_to(c, (n,)) for c in paper] + extra)
