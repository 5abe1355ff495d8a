"""Learned decision model + the paper's content policy -> a runtime teacher.

The decision model says *whether and how* to intervene; the content policy says *what*:

- feedback (content ``"model"``, the default of the learned teachers since version 3): the sign
  predicted by the **valence model** (:class:`ValenceModel`), a logistic regression fitted on the
  training participants' feedback of this task from whether the judged move is good (on a
  shortest path to the current target, the task's ``optimal_actions_by_state()``) and the six
  decision features; content ``"lookup"``: the majority human label recorded for this (state,
  action), else the valence model (never a coin flip). The paper's policy (majority for the
  (state, action), else for the state, else the progress rule "good iff the move is on a
  shortest path") is :meth:`ContentPolicy.feedback`, which ``human_rate`` keeps;
- demonstration (``demo_content="lookup"``, the default): a recorded human demonstration that
  started in this state, replayed, else a length drawn from a Gaussian fitted to the human
  demonstration lengths, with moves taken from the recorded demonstrations of the *most similar*
  state (same target index, nearest grid cell by city-block distance, ties to the lowest key),
  repeated or cut to that length; where state keys are not grid cells, moves drawn from the
  recorded demonstration moves' frequencies. Never expert paths: the paper's fallback is
  dataset-derived or random. ``demo_content="model"``: the
  moves of the learned :class:`DemoMoveModel` from this state (:meth:`ContentPolicy.model_moves`).

A policy is built per task (:func:`content_policies`): a state two tasks share answers from its
own task's sessions only. Every answer's source is counted in ``teacher.sources`` so a run can
report how often each fallback was used.
"""

from __future__ import annotations

from collections import Counter, defaultdict
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
import pandas as pd

from hirlbench.sim.teaching import (
    DECISION_MODES, DEMONSTRATION, FEEDBACK, Demonstration, Feedback, SessionContext, StepContext,
)
MAX_DEMO_LENGTH = 12
#: a deterministic feedback sign stated on a recorded session gets 1 − ε/2 (``valence_distribution``)
VALENCE_EPSILON = 0.05
#: what a learned teacher says when it gives feedback: the valence model, or the recorded lookup first
CONTENT_MODES = ("model", "lookup")


#: the decision features (positions in :data:`hirlbench.data.features.FEATURES`) the valence model
#: reads besides move goodness: feedback followed / budget and the distance to the goal. Chosen by
#: grouped CV on hirl-synth-v2 (agreement with held-out people, pooled over tasks): goodness alone
#: 0.800, + these two 0.799, + all six 0.788 (per task 0.773): more inputs only overfit.
VALENCE_FEATURES: tuple[int, ...] = (1, 4)


@dataclass
class ValenceModel:
    """P(feedback is +1) from whether the judged move is good and two decision features.

    A standardised logistic regression (scikit-learn, ``C=1``) fitted on feedback rows, kept as
    plain arrays so one answer is a dot product. ``good`` is the first input column when the
    task could say which moves are good (``uses_good``); then feedback followed / budget and
    the distance to the goal (:data:`VALENCE_FEATURES`). With feedback of one sign only, the
    model is that sign (``constant``).
    """

    mean: np.ndarray
    scale: np.ndarray
    coef: np.ndarray
    intercept: float
    uses_good: bool
    constant: int | None = None

    @classmethod
    def fit(cls, good: np.ndarray | None, features: np.ndarray, values: np.ndarray) -> "ValenceModel":
        """Fit on feedback rows: ``good`` (bool per row, or None), the six features (n, 6), values (+1/-1)."""
        values = np.asarray(values, dtype=int)
        Z = _valence_inputs(good, features)
        if len(values) == 0 or len(np.unique(values)) < 2:
            sign = int(values[0]) if len(values) else 1
            return cls(np.zeros(Z.shape[1]), np.ones(Z.shape[1]), np.zeros(Z.shape[1]), 0.0, good is not None, sign)
        from sklearn.linear_model import LogisticRegression

        mean, scale = Z.mean(axis=0), Z.std(axis=0)
        scale = np.where(scale > 0, scale, 1.0)
        model = LogisticRegression(C=1.0, max_iter=1000).fit((Z - mean) / scale, values > 0)
        return cls(mean, scale, model.coef_[0].astype(float), float(model.intercept_[0]), good is not None)

    def probability(self, good: np.ndarray | None, features: np.ndarray) -> np.ndarray:
        """P(+1) of rows under the fitted regression (``positive`` is its sign at 0.5); a one-sign
        model states that sign with probability 1."""
        features = np.atleast_2d(features)
        if self.constant is not None:
            return np.full(len(features), 1.0 if self.constant > 0 else 0.0)
        Z = _valence_inputs(np.asarray(good) if self.uses_good else None, features)
        z = ((Z - self.mean) / self.scale) @ self.coef + self.intercept
        return 0.5 * (1.0 + np.tanh(0.5 * z))

    def positive(self, good: np.ndarray | None, features: np.ndarray) -> np.ndarray:
        """The predicted signs (+1 iff P(+1) >= 0.5) of rows (``good`` ignored unless ``uses_good``)."""
        features = np.atleast_2d(features)
        if self.constant is not None:
            return np.full(len(features), self.constant, dtype=int)
        Z = _valence_inputs(np.asarray(good) if self.uses_good else None, features)
        z = ((Z - self.mean) / self.scale) @ self.coef + self.intercept
        return np.where(z >= 0.0, 1, -1)


def _valence_inputs(good: np.ndarray | None, features: np.ndarray) -> np.ndarray:
    features = np.atleast_2d(np.asarray(features, dtype=float))[:, list(VALENCE_FEATURES)]
    if good is None:
        return features
    return np.column_stack([np.asarray(good, dtype=float).reshape(-1), features])


#: what a learned teacher demonstrates: the recorded-state lookup (replay), or the learned move model
DEMO_CONTENT_MODES = ("lookup", "model")


def demo_move_inputs(good: np.ndarray, previous: np.ndarray, position: np.ndarray) -> np.ndarray:
    """The demonstration move model's inputs per move: which of the six moves are on a shortest path
    from the move's state (``good``, (n, 6)), the demonstration's previous move one-hot (``previous``:
    -1 at its first move) and whether this is the first move."""
    good = np.asarray(good, dtype=float).reshape(-1, 6)
    previous = np.asarray(previous, dtype=int).reshape(-1)
    one_hot = np.zeros((len(previous), 6))
    has = previous >= 0
    one_hot[np.flatnonzero(has), previous[has]] = 1.0
    return np.column_stack([good, one_hot, (np.asarray(position).reshape(-1) == 0).astype(float)])


@dataclass
class DemoMoveModel:
    """P(demonstrated move | state, the demonstration so far): a multinomial logistic regression
    (scikit-learn, ``C=1``) of the move on :func:`demo_move_inputs`, fitted on demonstration rows,
    kept as plain arrays. ``moves`` are the move codes seen in training (a single one: ``constant``).
    """

    coef: np.ndarray  #: (len(moves), inputs)
    intercept: np.ndarray
    moves: np.ndarray

    @classmethod
    def fit(cls, inputs: np.ndarray, moves: np.ndarray) -> "DemoMoveModel | None":
        """Fit on demonstrated moves (None without any)."""
        moves = np.asarray(moves, dtype=int)
        if len(moves) == 0:
            return None
        seen = np.unique(moves)
        if len(seen) == 1:
            return cls(np.zeros((1, inputs.shape[1])), np.zeros(1), seen)
        from sklearn.linear_model import LogisticRegression

        model = LogisticRegression(C=1.0, max_iter=2000).fit(inputs, moves)
        coef, intercept = model.coef_.astype(float), model.intercept_.astype(float)
        if len(seen) == 2:  # binary: one row of coefficients for the second class
            coef, intercept = np.vstack([-coef / 2, coef / 2]), np.array([-intercept[0] / 2, intercept[0] / 2])
        return cls(coef, intercept, np.asarray(model.classes_, dtype=int))

    def predict(self, inputs: np.ndarray) -> np.ndarray:
        """The most likely move of each input row (ties to the lowest move code)."""
        z = np.atleast_2d(inputs) @ self.coef.T + self.intercept
        return self.moves[np.argmax(z, axis=1)]


def demo_rows(frame: pd.DataFrame) -> pd.DataFrame:
    """The demonstration rows of ``frame`` in time order with ``position`` (the move's index in its
    demonstration) and ``previous`` (the demonstration's previous move, -1 at its first)."""
    columns = ["session_id", "episode", "step", "demo_id", "state_key", "action"]
    rows = frame.loc[frame["label"] == "demonstration", columns + (["task"] if "task" in frame.columns else [])]
    rows = rows.sort_values(["session_id", "episode", "step"], kind="stable")
    group = rows.groupby(["session_id", "demo_id"], sort=False)
    position = group.cumcount().to_numpy()
    previous = group["action"].shift(1).fillna(-1).astype(int).to_numpy()
    return rows.assign(position=position, previous=previous)


def _good_masks(keys: Any, table: Mapping[str, Any] | None) -> np.ndarray:
    mask = np.zeros((len(keys), 6))
    for i, key in enumerate(keys):
        for a in (table or {}).get(str(key), ()):
            mask[i, int(a)] = 1.0
    return mask


def fit_demo_moves(frame: pd.DataFrame, optimal: Mapping[str, Any] | None) -> DemoMoveModel | None:
    """The :class:`DemoMoveModel` of ``frame``'s demonstrations, pooled over its tasks (``optimal``:
    ``{task: {state_key: good moves}}``; which moves are good is task-specific, how people
    demonstrate given that is not)."""
    rows = demo_rows(frame)
    if rows.empty:
        return None
    masks = np.zeros((len(rows), 6))
    tasks = rows["task"].astype(str).to_numpy() if "task" in rows.columns else np.full(len(rows), "")
    for task in np.unique(tasks):
        at = tasks == task
        masks[at] = _good_masks(rows["state_key"].to_numpy()[at], (optimal or {}).get(task))
    inputs = demo_move_inputs(masks, rows["previous"].to_numpy(), rows["position"].to_numpy())
    return DemoMoveModel.fit(inputs, rows["action"].to_numpy())


def transitions_of(frame: pd.DataFrame) -> dict[tuple[str, int], str]:
    """``(state_key, move) -> next state_key`` seen in ``frame``'s sessions (consecutive steps of an
    episode; the most frequent next state where moves were seen to lead to several)."""
    rows = frame[["session_id", "episode", "step", "state_key", "action"]].sort_values(
        ["session_id", "episode", "step"], kind="stable")
    same = (rows["session_id"].to_numpy()[1:] == rows["session_id"].to_numpy()[:-1]) & \
        (rows["episode"].to_numpy()[1:] == rows["episode"].to_numpy()[:-1])
    keys, moves = rows["state_key"].astype(str).to_numpy(), rows["action"].astype(int).to_numpy()
    seen = pd.DataFrame({"s": keys[:-1][same], "a": moves[:-1][same], "t": keys[1:][same]})
    if seen.empty:
        return {}
    counts = seen.groupby(["s", "a", "t"]).size().reset_index(name="n")
    counts = counts.sort_values(["s", "a", "n", "t"], ascending=[True, True, False, True], kind="stable")
    first = counts.drop_duplicates(["s", "a"])
    return {(str(s), int(a)): str(t) for s, a, t in zip(first["s"], first["a"], first["t"])}


@dataclass
class ContentPolicy:
    """What a learned teacher says when it intervenes, built from recorded sessions."""

    feedback_by_state_action: dict[tuple[str, int], int]
    feedback_by_state: dict[str, int]
    demos_by_state: dict[str, list[tuple[int, ...]]]
    demo_length_mean: float
    demo_length_sd: float
    label_share: dict[str, float] = field(default_factory=dict)  #: at decision points
    demo_action_share: tuple[float, ...] = (1 / 6,) * 6  #: frequencies of demonstrated moves
    valence: ValenceModel | None = None  #: the learned feedback-sign model (None: built without one)
    demo_model: DemoMoveModel | None = None  #: the learned demonstration-move model (None: built without one)
    transitions: dict[tuple[str, int], str] = field(default_factory=dict)  #: (state, move) -> next state seen
    optimal: Mapping[str, Any] | None = None  #: this task's {state_key: good moves}, or None

    @classmethod
    def from_frame(cls, frame: pd.DataFrame, optimal: Mapping[str, Any] | None = None,
                   valence: "ValenceModel | None" = None, demo_model: "DemoMoveModel | None" = None) -> "ContentPolicy":
        """Majority feedback labels, demonstrations by start state, the demo-length Gaussian, the
        valence model and the demonstration-move model: ``valence`` / ``demo_model`` when given
        (:func:`content_policies` fits them over all tasks), else fitted on this frame
        (``optimal``: ``{state_key: good moves}`` of this task, or None)."""
        fb_rows = frame[frame["label"] == "feedback"]
        if valence is None:
            valence = fit_valence(frame, {None: optimal} if optimal is not None else None)
        if demo_model is None:
            demo_model = fit_demo_moves(frame.assign(task=""), {"": optimal} if optimal is not None else None)
        fb = fb_rows[["state_key", "action", "feedback_value"]]
        values = fb["feedback_value"].astype(int)
        by_sa = _majority(values.groupby([fb["state_key"], fb["action"].astype(int)]).sum())
        by_s = _majority(values.groupby(fb["state_key"]).sum())
        demos = frame.loc[frame["label"] == "demonstration", ["session_id", "demo_id", "state_key", "action"]]
        demos_by_state: dict[str, list[tuple[int, ...]]] = defaultdict(list)
        lengths = []
        for _, rows in demos.groupby(["session_id", "demo_id"], sort=True):
            actions = tuple(int(a) for a in rows["action"])
            demos_by_state[str(rows["state_key"].iloc[0])].append(actions)
            lengths.append(len(actions))
        from hirlbench.data.structure import decision_points

        # label frequencies at decision points: a demonstration counts once, at its start
        share = frame.loc[decision_points(frame), "label"].value_counts(normalize=True)
        moves = np.bincount(demos["action"].astype(int).to_numpy(), minlength=6)[:6].astype(float)
        return cls(
            feedback_by_state_action={(str(s), int(a)): v for (s, a), v in by_sa.items()},
            feedback_by_state={str(s): v for s, v in by_s.items()},
            demos_by_state=dict(demos_by_state),
            demo_length_mean=float(np.mean(lengths)) if lengths else 3.0,
            demo_length_sd=float(np.std(lengths)) if len(lengths) > 1 else 1.0,
            label_share={k: float(share.get(k, 0.0)) for k in ("none", "demonstration", "feedback")},
            demo_action_share=tuple((moves / moves.sum()).tolist()) if moves.sum() else (1 / 6,) * 6,
            valence=valence,
            demo_model=demo_model,
            transitions=transitions_of(frame),
            optimal=optimal,
        )

    def feedback(self, env: Any, state: str, action: int) -> tuple[int, str]:
        """(value, source) for feedback on ``action`` in ``state``."""
        value = self.feedback_by_state_action.get((state, action))
        if value is not None:
            return value, "state_action"
        value = self.feedback_by_state.get(state)
        if value is not None:
            return value, "state"
        return (1 if action in env.optimal_actions() else -1), "progress"

    def learned_feedback(self, mode: str, good: bool, state: str, action: int, features: np.ndarray) -> tuple[int, str]:
        """(value, source) of a learned teacher's feedback: the valence model (``mode="model"``), or the
        recorded majority for (state, action) and else the valence model (``"lookup"``)."""
        if mode == "lookup":
            value = self.feedback_by_state_action.get((state, action))
            if value is not None:
                return value, "state_action"
        if self.valence is None:
            raise ValueError("this content policy was built without a valence model")
        return int(self.valence.positive(np.array([good]), features)[0]), "valence_model"

    def demonstration(self, env: Any, state: str, rng: np.random.Generator, budget_left: int) -> tuple[list[int], str]:
        """(actions, source) for a demonstration starting in ``state``."""
        recorded = self.demos_by_state.get(state)
        if recorded:
            actions = list(recorded[int(rng.integers(len(recorded)))])
            return actions[: max(budget_left, 1)], "replay"
        n = int(round(rng.normal(self.demo_length_mean, self.demo_length_sd)))
        n = max(1, min(n, MAX_DEMO_LENGTH, budget_left))
        near = self._similar_state(state)
        if near is not None:
            recorded = self.demos_by_state[near]
            source = list(recorded[int(rng.integers(len(recorded)))])
            return [source[k % len(source)] for k in range(n)], "similar_state"
        return [int(a) for a in rng.choice(6, size=n, p=np.asarray(self.demo_action_share))], "random"

    def learned_demonstration(self, mode: str, env: Any, state: str, rng: np.random.Generator,
                              budget_left: int) -> tuple[list[int], str]:
        """(actions, source) of a learned teacher's demonstration: the recorded-state lookup
        (``mode="lookup"``, :meth:`demonstration`), or the demonstration-move model (``"model"``):
        a length drawn from the human demonstration lengths' Gaussian, then :meth:`model_moves`."""
        if mode == "lookup":
            return self.demonstration(env, state, rng, budget_left)
        n = int(round(rng.normal(self.demo_length_mean, self.demo_length_sd)))
        n = max(1, min(n, MAX_DEMO_LENGTH, budget_left))
        moves, complete = self.model_moves(state, n)
        return moves, "model" if complete else "model_cut"

    def model_moves(self, state: str, n: int) -> tuple[list[int], bool]:
        """The demonstration-move model's ``n`` moves from ``state`` (the most likely move each time;
        the next state by :meth:`next_state`) and whether all ``n`` were made: the demonstration
        ends early at a move whose next state is unknown."""
        if self.demo_model is None:
            raise ValueError("this content policy was built without a demonstration-move model")
        moves: list[int] = []
        previous = -1
        for k in range(n):
            x = demo_move_inputs(_good_masks([state], self.optimal), np.array([previous]), np.array([k]))
            move = int(self.demo_model.predict(x)[0])
            moves.append(move)
            state = self.next_state(state, move)
            if state is None:
                return moves, len(moves) == n
            previous = move
        return moves, True

    def next_state(self, state: str, move: int) -> str | None:
        """Where ``move`` leads from ``state``: the recorded transition; else, for grid-cell keys, the
        neighbouring cell in the move's direction (the schema's moves: +x, -x, +y, -y, +z, -z) with
        the same target, if the task knows that state (``optimal``); else None (unknown)."""
        seen = self.transitions.get((state, move))
        if seen is not None:
            return seen
        here = _parse_state(state)
        if here is None or len(here[0]) != 3 or not self.optimal:
            return None
        cell = list(here[0])
        cell[move // 2] += 1 if move % 2 == 0 else -1
        key = ",".join(map(str, cell)) + ("|" + here[1] if "|" in state else "")
        return key if key in self.optimal else None

    def _similar_state(self, state: str) -> str | None:
        """The recorded demonstration start state nearest to ``state`` (same target), if keys are cells.

        Memoised per policy: the answer depends only on the key and the recorded starts.
        """
        memo = self.__dict__.setdefault("_similar_memo", {})
        if state not in memo:
            memo[state] = self._nearest_start(state)
        return memo[state]

    def _nearest_start(self, state: str) -> str | None:
        here = _parse_state(state)
        if here is None:
            return None
        best, best_d = None, None
        for key in sorted(self.demos_by_state):
            there = _parse_state(key)
            if there is None or there[1] != here[1]:
                continue
            d = sum(abs(a - b) for a, b in zip(here[0], there[0]))
            if best_d is None or d < best_d:
                best, best_d = key, d
        return best


def _parse_state(key: str) -> tuple[tuple[int, ...], str] | None:
    """``("i,j,k|g")`` -> ((i, j, k), "g"); None when the key is not a grid cell."""
    cell, _, target = str(key).partition("|")
    try:
        return tuple(int(v) for v in cell.split(",")), target
    except ValueError:
        return None


def optimal_tables(tasks: Any) -> dict[str, Mapping[str, frozenset[int]]]:
    """``{task: {state_key: good moves}}`` of the registered ``tasks`` whose env can say (memoised)."""
    key = tuple(sorted(dict.fromkeys(str(t) for t in tasks)))
    if key not in _OPTIMAL:
        from hirlbench.data.judge import optimal_moves
        from hirlbench.plugin.manager import get_registry

        _OPTIMAL[key] = optimal_moves(get_registry(), key)
    return _OPTIMAL[key]


_OPTIMAL: dict[tuple[str, ...], dict] = {}


def move_good(rows: pd.DataFrame, optimal: Mapping[str, Any]) -> np.ndarray:
    """Per row: whether its ``action`` is a good move (in ``optimal[state_key]``) of one task
    (:func:`hirlbench.data.features.move_good` on the rows' columns)."""
    from hirlbench.data.features import move_good as good_moves

    return good_moves(rows["state_key"], rows["action"], optimal)


def fit_valence(frame: pd.DataFrame, optimal: Mapping[Any, Any] | None) -> ValenceModel | None:
    """The :class:`ValenceModel` of ``frame``'s feedback rows, pooled over its tasks.

    ``optimal``: ``{task: {state_key: good moves}}`` (the key ``None`` stands for every row's
    task), or None for a model without move goodness; a row whose task has no table counts as
    not good. None when the frame lacks the feature columns (it is not a dataset).
    """
    from hirlbench.data.features import FEATURE_COLUMNS, compute_features

    if not all(c in frame.columns for c in FEATURE_COLUMNS):
        return None
    rows = frame[frame["label"] == "feedback"]
    good = None
    if optimal is not None:
        good = np.zeros(len(rows), dtype=bool)
        tasks = rows["task"].astype(str).to_numpy() if "task" in rows.columns else np.full(len(rows), "")
        for task in np.unique(tasks):
            table = optimal.get(None, optimal.get(task))
            if table is not None:
                at = tasks == task
                good[at] = move_good(rows[at], table)
    return ValenceModel.fit(good, compute_features(rows), rows["feedback_value"].astype(int).to_numpy())


def content_policies(frame: pd.DataFrame, optimal: Mapping[str, Any] | None = None) -> dict[str, ContentPolicy]:
    """One :class:`ContentPolicy` per task of ``frame``, each from that task's sessions only, sharing
    one valence model fitted on the feedback of every task (move goodness is task-specific, the
    sign people give to a good move is not).

    ``optimal``: ``{task: {state_key: good moves}}`` (default: :func:`optimal_tables` of the
    frame's registered tasks); a task without a table counts its moves as not good.
    """
    if optimal is None:
        optimal = optimal_tables(frame["task"].unique())
    valence = fit_valence(frame, optimal) if optimal else fit_valence(frame, None)
    demo_model = fit_demo_moves(frame, optimal)
    return {
        str(task): ContentPolicy.from_frame(rows, optimal.get(str(task)), valence, demo_model)
        for task, rows in frame.groupby("task", sort=True)
    }


#: bump when what a cached fold's content policies hold changes: entries of another version are not read
CONTENT_CACHE_VERSION = 1


def fold_content_policies(frame: pd.DataFrame, folds: list[list[str]], dataset_sha256: str = "",
                          n_jobs: int = 1) -> list[dict[str, ContentPolicy]]:
    """:func:`content_policies` of every fold's training people (those not in ``folds[k]``), as a run deploys them.

    A pure function of the dataset, the held-out people, the tasks' optimal moves and the code: kept
    in ``content`` under :func:`hirlbench.fit.cache.cache_root` when the dataset has a digest
    (``dataset_sha256``), so the next run on the same dataset and folds loads them (measured: 0.45 s
    a fold to build, 6 ms to load). Those not kept are built in ``n_jobs`` processes.
    """
    import hashlib
    import json

    from hirlbench.fit import cache

    optimal = optimal_tables(frame["task"].unique())
    who = frame["participant_id"].astype(str)
    keys: list[str | None] = [None] * len(folds)
    if dataset_sha256:
        tables = json.dumps({t: {k: sorted(v) for k, v in table.items()} for t, table in optimal.items()}, sort_keys=True)
        base = repr((dataset_sha256, cache.code_digest(), hashlib.sha256(tables.encode()).hexdigest()))
        keys = [hashlib.sha256(repr((base, sorted(map(str, held)))).encode()).hexdigest() for held in folds]
    hits = [cache.load_entry("content", k, CONTENT_CACHE_VERSION) if k else None for k in keys]
    out: list[Any] = [None if hit is None else hit.get("policies") for hit in hits]
    todo = [k for k, got in enumerate(out) if got is None]
    parts = [frame[~who.isin(folds[k])] for k in todo]
    if n_jobs > 1 and len(todo) > 1:
        from joblib import Parallel, delayed

        made = Parallel(n_jobs=min(n_jobs, len(todo)), backend="loky")(
            delayed(content_policies)(part, optimal) for part in parts)
    else:
        made = [content_policies(part, optimal) for part in parts]
    for k, policies in zip(todo, made):
        out[k] = policies
        if keys[k]:
            cache.store_entry("content", keys[k], CONTENT_CACHE_VERSION, {"policies": policies})
    return out


def valence_agreement(frame: pd.DataFrame, folds: list[list[str]], mode: str = "model") -> dict[str, Any]:
    """Cross-fitted agreement of a learned teacher's feedback sign with held-out people's feedback.

    For each fold of participants, the content policies are built from the other folds (as a run
    deploys them) and asked, for every feedback row of the fold's people, the sign for the logged
    (state, move, features); returns ``{"agreement", "n", "by_source"}`` (share of rows whose sign
    equals the person's, overall and per answer source).
    """
    if mode not in CONTENT_MODES:
        raise ValueError(f"content must be one of {CONTENT_MODES}, got {mode!r}")
    from hirlbench.data.features import compute_features

    optimal = optimal_tables(frame["task"].unique())
    who = frame["participant_id"].astype(str)
    hits: Counter[str] = Counter()
    seen: Counter[str] = Counter()
    for held, policies in zip(folds, fold_content_policies(frame, folds)):
        test = frame[who.isin(held).to_numpy() & (frame["label"] == "feedback").to_numpy()]
        for task, rows in test.groupby("task", sort=True):
            policy = policies.get(str(task))
            if policy is None:
                continue
            table = optimal.get(str(task))
            good = move_good(rows, table) if table is not None else np.zeros(len(rows), bool)
            feats = compute_features(rows)
            for i, (key, action, value) in enumerate(zip(rows["state_key"], rows["action"], rows["feedback_value"])):
                said, source = policy.learned_feedback(mode, bool(good[i]), str(key), int(action), feats[i])
                seen[source] += 1
                hits[source] += int(said == int(value))
    n = sum(seen.values())
    return {
        "agreement": round(sum(hits.values()) / n, 4) if n else None,
        "n": n,
        "by_source": {k: {"n": seen[k], "agreement": round(hits[k] / seen[k], 4)} for k in sorted(seen)},
    }


def _majority(net: pd.Series) -> dict:
    """Keys whose net label (sum of +1/-1) is non-zero -> its sign; ties have no majority."""
    net = net[net != 0]
    return {k: int(np.sign(v)) for k, v in net.items()}


@dataclass
class LearnedPlan:
    """A learned teacher's parts, shared by all its sessions: a predictor, a content policy, a decision mode.

    ``predictor``: ``predict_proba(X) -> (m, 3)`` and ``predict_labels(proba, X)`` /
    ``predict_label(proba, x)`` (a :class:`hirlbench.fit.compile.CompiledModel`).
    """

    predictor: Any
    policy: "ContentPolicy"
    decision: str = "argmax"


_HASH = np.array([0x9E3779B97F4A7C15, 0xC2B2AE3D27D4EB4F, 0x165667B19E3779F9,
                  0xD6E8FEB86659FD93, 0xFF51AFD7ED558CCD, 0xC4CEB9FE1A85EC53], dtype=np.uint64)


def predict_unique(predictor: Any, X: np.ndarray) -> np.ndarray:
    """``predictor.predict_proba(X)`` in one call on the distinct rows of ``X`` only.

    Sessions in lock-step often share a feature row (same step, budgets, cell); a row's
    probabilities do not depend on the other rows of the call, so predicting each distinct row
    once and spreading the answers back gives exactly ``predict_proba(X)``. Rows are grouped by a
    hash of their bytes and the grouping is verified (no collision can merge different rows).
    """
    if len(X) < 8 or X.shape[1] != len(_HASH):
        return predictor.predict_proba(X)
    with np.errstate(over="ignore"):
        h = (np.ascontiguousarray(X).view(np.uint64) * _HASH).sum(axis=1)
    _, first, inverse = np.unique(h, return_index=True, return_inverse=True)
    if len(first) > 0.9 * len(X) or not np.array_equal(X[first][inverse], X):
        return predictor.predict_proba(X)
    return np.asarray(predictor.predict_proba(X[first]))[inverse]


class _Population:
    """A personalised predictor's population probabilities behind ``predict_proba`` (for :func:`predict_unique`)."""

    def __init__(self, predictor: Any):
        self.predict_proba = predictor.population_proba


def decide_labels(predictor: Any, decision: str, X: np.ndarray, rngs: Any, effects: np.ndarray | None = None) -> np.ndarray:
    """The decided labels of feature rows ``X`` (one session each).

    ``argmax``: the fitted model's rule (for layered models the staged rule, stage 2 only where
    it matters); ``sample``: drawn from the predicted probabilities with one uniform per row from
    that row's session stream ``rngs[w]`` (the draw ``Generator.choice(3, p=p)`` makes).
    ``effects``: a personalised model's person effects, one row per session (its drawn person):
    the probabilities are then the person's (:func:`hirlbench.fit.calibration.personalise` of
    the population probabilities), decided by the model's rule or sampled.
    """
    if effects is not None:
        from hirlbench.fit.calibration import personalise

        proba = personalise(predict_unique(_Population(predictor), X), effects)
        if decision == "argmax":
            if getattr(predictor, "rule", None) is not None:
                return np.asarray(predictor.rule_labels(proba, X))
            return np.argmax(proba, axis=1)
    elif decision == "argmax":
        decide = getattr(predictor, "decide_labels", None)
        if decide is not None:
            return np.asarray(decide(X))
        proba = predict_unique(predictor, X)
        batch_labels = getattr(predictor, "predict_labels", None)
        if batch_labels is not None:
            return np.asarray(batch_labels(proba, X))
        return np.array([predictor.predict_label(proba[w : w + 1], X[w : w + 1]) for w in range(len(X))])
    else:
        proba = predict_unique(predictor, X)
    from hirlbench.sim.rng import inverse_cdf

    p = proba / proba.sum(axis=1, keepdims=True)
    return inverse_cdf(p, np.array([rng.random() for rng in rngs]))


class DeployedTeacher:
    """A fitted decision model deployed with the content policy.

    ``predictor`` is a :class:`hirlbench.fit.compile.CompiledModel` (or anything with
    ``predict_proba(X)`` and ``predict_label(proba)``). ``decision="argmax"`` takes the label the
    fitted model predicts (the paper's; for layered models the staged rule: intervene when
    P(intervene) >= 0.5, then demonstration when P(demonstration | intervene) >= 0.5);
    ``"sample"`` draws the label from the predicted probabilities.
    """

    def __init__(self, predictor: Any, policy: ContentPolicy, decision: str = "argmax"):
        if decision not in DECISION_MODES:
            raise ValueError(f"decision must be one of {DECISION_MODES}, got {decision!r}")
        self.predictor = predictor
        self.policy = policy
        self.decision = decision
        #: the fitted model's content option ("model" unless it says otherwise)
        self.content = getattr(predictor, "content", "model")
        if self.content not in CONTENT_MODES:
            raise ValueError(f"content must be one of {CONTENT_MODES}, got {self.content!r}")
        self.sources: Counter[str] = Counter()
        #: the feature set the fitted model reads ("paper" unless it says otherwise)
        self.features = getattr(predictor, "features", "paper")
        #: what its demonstrations are: "lookup" (recorded-state replay) or "model" (the learned move model)
        self.demo_content = getattr(predictor, "demo_content", "lookup")
        if self.demo_content not in DEMO_CONTENT_MODES:
            raise ValueError(f"demo_content must be one of {DEMO_CONTENT_MODES}, got {self.demo_content!r}")
        self.history: Any = None

    def reset(self, session_context: SessionContext) -> None:
        self.rng = session_context.rng
        self.sources = Counter()
        if self.features != "paper":
            from hirlbench.data.features import SessionHistory

            self.seconds_per_step = float(session_context.seconds_per_step)
            #: the session's history (the one running state of the history features, online and offline)
            self.history = SessionHistory()
        #: a personalised model: this session's person, drawn from the fitted people (None otherwise)
        people = getattr(self.predictor, "person_effects", None)
        self.person = None if people is None else int(self.rng.integers(len(people)))
        self.effect = None if people is None else np.asarray(people)[self.person]

    def decide(self, ctx: StepContext):
        effects = None if self.effect is None else self.effect.reshape(1, 2)
        good = None
        X = ctx.features.reshape(1, -1)
        if self.history is not None:
            good = np.array([ctx.learner_action in ctx.env.optimal_actions()])
            X = self._with_history([self], X, np.array([ctx.session_step]), np.array([ctx.episode]),
                                   np.array([ctx.step]), good)
        label = int(decide_labels(self.predictor, self.decision, X, [self.rng], effects)[0])
        decision = answer(label, ctx, self.policy, self.rng, self.sources, self.content, self.demo_content)
        if good is not None:
            self._remember([self], X, np.array([ctx.episode]), good, {0: decision})
        return decision

    def _with_history(self, teachers: "list[DeployedTeacher]", X: np.ndarray, session_step: np.ndarray,
                      episode: np.ndarray, step: np.ndarray, good: np.ndarray) -> np.ndarray:
        """The six features ``X`` of the sessions' rows followed by each session's history features
        (:func:`hirlbench.data.features.compute_features`' ``history`` set)."""
        from hirlbench.data.features import HISTORY_FEATURES, compute_features

        sps = self.seconds_per_step
        H = np.array([t.history.features(float(X[w, 3]), float((int(session_step[w]) - 2) * sps), int(episode[w]),
                                         int(step[w]), bool(good[w])) for w, t in enumerate(teachers)])
        return compute_features(_paper_columns(X) | dict(zip(HISTORY_FEATURES, H.T)), self.features)

    @staticmethod
    def _remember(teachers: "list[DeployedTeacher]", X: np.ndarray, episode: np.ndarray, good: np.ndarray,
                  decisions: Mapping[int, Any]) -> None:
        """Tell each session's history what its row was: demonstration, feedback or none."""
        for w, t in enumerate(teachers):
            d = decisions.get(w)
            label = ("demonstration" if isinstance(d, Demonstration)
                     else "feedback" if isinstance(d, Feedback) else "none")
            t.history.record(float(X[w, 3]), int(episode[w]), label, bool(good[w]))

    def decision_distribution(self, rows: Any, recorded: Any) -> np.ndarray:
        """The fitted model's probabilities (``predict_proba``) at each recorded row's features (its
        feature set; the history set judges moves with ``recorded.optimal``)."""
        from hirlbench.data.features import compute_features

        optimal = None
        if self.features != "paper":
            rows = rows if "task" in rows else rows.assign(task=recorded.task_name)
            optimal = {str(t): recorded.optimal for t in rows["task"].unique()}
        proba = np.asarray(self.predictor.predict_proba(compute_features(rows, self.features, optimal)), dtype=float)
        return proba / proba.sum(axis=1, keepdims=True)

    def valence_distribution(self, rows: Any, recorded: Any) -> np.ndarray:
        """P(+1 | feedback) at each recorded row: the content policy's valence model
        (:meth:`ValenceModel.probability` of the judged move's goodness and the features); with
        content ``"lookup"``, the recorded majority for the (state, move) where there is one,
        stated with probability 1 − ε/2 (ε = 0.05, the scripted teachers' convention)."""
        from hirlbench.data.features import compute_features

        valence = self.policy.valence
        if valence is None:
            raise ValueError("this content policy was built without a valence model")
        optimal = recorded.optimal or {}
        good = move_good(rows, optimal)
        p = valence.probability(good, compute_features(rows))
        if self.content == "lookup":
            keys, acts = rows["state_key"].astype(str).tolist(), rows["action"].astype(int).tolist()
            said = [self.policy.feedback_by_state_action.get((k, a)) for k, a in zip(keys, acts)]
            p = np.array([q if v is None else (1.0 - VALENCE_EPSILON / 2 if v > 0 else VALENCE_EPSILON / 2)
                          for q, v in zip(p.tolist(), said)])
        return p

    @staticmethod
    def decide_batch(teachers: "list[DeployedTeacher]", batch: Any) -> dict[int, Any]:
        """:meth:`decide` for many sessions of one deployed model: one model call for all of them."""
        first = teachers[0]
        rngs = [t.rng for t in teachers] if first.decision == "sample" else None
        effects = None if first.effect is None else np.stack([t.effect for t in teachers])
        X = batch.features
        if first.history is not None:
            good = batch.optimal_mask()[np.arange(len(batch)), batch.learner_action]
            X = first._with_history(teachers, X, batch.session_step, batch.episode, batch.step, good)
        labels = decide_labels(first.predictor, first.decision, X, rngs, effects)
        out = {}
        for w in np.flatnonzero(labels).tolist():  # the content policy only where the decision asks for it
            t = teachers[w]
            decision = answer(int(labels[w]), batch.context(w), t.policy, t.rng, t.sources, t.content, t.demo_content)
            if decision is not None:
                out[w] = decision
        if first.history is not None:
            first._remember(teachers, X, batch.episode, good, out)
        return out


def _paper_columns(X: np.ndarray) -> dict[str, np.ndarray]:
    """Dataset columns whose six features are ``X`` (budgets 1): the paper part of a deployed row."""
    ones = np.ones(len(X))
    return {"cum_demo_steps": X[:, 0], "demo_budget": ones, "cum_feedback": X[:, 1], "feedback_budget": ones,
            "t_episode": X[:, 2], "t_session": X[:, 3], "distance_to_goal": X[:, 4], "cum_reward": X[:, 5]}


def answer(label: int, ctx: StepContext, policy: ContentPolicy, rng: np.random.Generator, sources: Counter,
           content: str | None = None, demo_content: str = "lookup") -> Any:
    """Turn a decided label into an answer with the content policy, within the budgets.

    ``content``: None, the paper's feedback policy (:meth:`ContentPolicy.feedback`, ``human_rate``'s);
    ``"model"`` or ``"lookup"``, a learned teacher's (:meth:`ContentPolicy.learned_feedback`).
    ``demo_content``: ``"lookup"`` (:meth:`ContentPolicy.demonstration`, the recorded-state replay) or
    ``"model"`` (:meth:`ContentPolicy.learned_demonstration`).
    """
    if label == DEMONSTRATION and ctx.demo_budget_left > 0:
        actions, source = policy.learned_demonstration(demo_content, ctx.env, ctx.state_key, rng, ctx.demo_budget_left)
        sources["demo_" + source] += 1
        return Demonstration(actions)
    if label == FEEDBACK and ctx.feedback_budget_left > 0:
        if content is None:
            value, source = policy.feedback(ctx.env, ctx.state_key, ctx.learner_action)
        else:
            good = ctx.learner_action in ctx.env.optimal_actions()
            value, source = policy.learned_feedback(content, good, ctx.state_key, ctx.learner_action, ctx.features)
        sources["feedback_" + source] += 1
        return Feedback(value)
    return None


def demo_move_accuracy(frame: pd.DataFrame, folds: list[list[str]]) -> dict[str, Any]:
    """Cross-fitted accuracy of demonstrated moves against held-out people's demonstrations.

    For each fold of participants, the content policies are built from the other folds (as a run
    deploys them); for every demonstration of the fold's people (its start state and its ``L``
    moves) each option says its ``L`` moves from the start state, compared move by move:

    - ``model``: the demonstration-move model as deployed (:meth:`ContentPolicy.model_moves`, open
      loop: its own moves and :meth:`ContentPolicy.next_state`; moves after an early end count as wrong);
    - ``lookup``: the recorded-state lookup as deployed (:meth:`ContentPolicy.demonstration`), as its
      expected accuracy over the recorded demonstrations it draws from (replay of one starting in
      the state; else the most similar state's, repeated; else moves with the recorded frequencies);
    - ``optimal``: the baseline "the lowest-numbered shortest-path move", at the person's own state
      of every move (given the true states, which the deployed options are not).

    Returns ``{option: accuracy}``, ``n`` (demonstrated moves scored), ``demonstrations`` and
    ``model_ended_early`` (demonstrations the model's moves ended before ``L``).
    """
    optimal = optimal_tables(frame["task"].unique())
    who = frame["participant_id"].astype(str)
    hits = {"model": 0.0, "lookup": 0.0, "optimal": 0.0}
    n, demos, early = 0, 0, 0
    for held, policies in zip(folds, fold_content_policies(frame, folds)):
        test = demo_rows(frame[who.isin(held).to_numpy()])
        for (task, _, _), rows in test.groupby(["task", "session_id", "demo_id"], sort=True):
            policy = policies.get(str(task))
            if policy is None:
                continue
            moves = rows["action"].astype(int).to_numpy()
            start, L = str(rows["state_key"].iloc[0]), len(moves)
            said, complete = policy.model_moves(start, L)
            demos, early = demos + 1, early + int(not complete)
            hits["model"] += sum(int(a == b) for a, b in zip(said, moves))
            hits["lookup"] += _expected_lookup_hits(policy, start, moves)
            table = optimal.get(str(task)) or {}
            for key, move in zip(rows["state_key"], moves):
                good = sorted(table.get(str(key), ()))
                hits["optimal"] += int(bool(good) and good[0] == move)
            n += L
    return {**{k: (round(v / n, 4) if n else None) for k, v in hits.items()}, "n": n, "demonstrations": demos,
            "model_ended_early": early}


def _expected_lookup_hits(policy: ContentPolicy, start: str, moves: np.ndarray) -> float:
    """Expected matches of :meth:`ContentPolicy.demonstration`'s moves from ``start`` with ``moves``
    (over its draw of a recorded demonstration; a shorter replay misses the moves after its end)."""
    recorded = policy.demos_by_state.get(start)
    if recorded:
        return float(np.mean([sum(int(a == b) for a, b in zip(r, moves)) for r in recorded]))
    near = policy._similar_state(start)
    if near is not None:
        demos = policy.demos_by_state[near]
        return float(np.mean([sum(int(r[k % len(r)] == m) for k, m in enumerate(moves)) for r in demos]))
    share = np.asarray(policy.demo_action_share)
    return float(share[moves].sum())
