"""The scripted teachers' decision rules applied to a recorded session: what each would do at every
recorded row, as probabilities (``decision_distribution``, ``valence_distribution``;
docs/plugin-hooks.md, docs/metrics-and-leaderboard.md "decision_nll").

A recorded row is the moment before its step, with the recorded history before it: the state
(``state_key``), the budgets left (the session's budgets minus ``cum_demo_steps`` /
``cum_feedback``), the episode and the session step (the row's position, one row per step). The
judged move is the learner's move, the row's ``action`` — except on a demonstration's first row,
where the demonstration replaced it and the learner's own choice was not recorded: it is taken as
a *wasted move* (off every shortest path, improvement 0, expert advantage −1), what makes the
oracles demonstrate. Rows inside a demonstration are not decision points (the teacher is not
asked there, as in a session).

Deterministic decisions are stated with probability 1 − ε and ε/3 on every label
(:data:`DISTRIBUTION_EPSILON`), a deterministic feedback sign with 1 − ε/2, so that the log-loss
of a person who does otherwise is finite; a teacher's own randomness (Huang's frequency,
accuracy and bias; B-Pref's frequency, β and mistakes) enters with its true probabilities and
is then mixed the same way.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass
from typing import Any

import numpy as np

from hirlbench_teachers.expert import A_REF, _expert_q

#: the stated distributions put 1 − ε on the rule's probabilities and ε/3 on each label (ε/2 on each sign)
DISTRIBUTION_EPSILON = 0.05


@dataclass
class RecordedRows:
    """A recorded session's rows as the scripted teachers read them (see the module doc)."""

    n: int
    keys: list[str]
    actions: np.ndarray  #: the row's recorded move
    decision: np.ndarray  #: the teacher is asked here (not a demonstration's continuation)
    demo_row: np.ndarray  #: the row is a demonstration's (the learner's own move unrecorded)
    episode: np.ndarray
    fb_left: np.ndarray  #: feedback budget left (bool: > 0)
    demo_left: np.ndarray  #: demonstration budget left (bool: > 0)
    good: np.ndarray  #: the judged move is on a shortest path (False on demonstration rows)
    improvement: np.ndarray  #: Δ(s, a) of the judged move (0 on demonstration rows)
    advantage: np.ndarray  #: A(s, a) of the judged move (−1 on demonstration rows)
    expert: list[Any] | None  #: per row (rewards, lengths, moves left), or None when the task cannot say


#: views already built, by the id of the rows' DataFrame (a weak reference beside it proves it the
#: same object; the entry goes with the frame): every scripted teacher of a run reads the same
#: session's view twice (decision_nll, valence_nll), for the same RecordedSession tables
_VIEWS: dict[int, tuple[Any, list]] = {}


def recorded_rows(rows: Any, recorded: Any) -> RecordedRows:
    """The rows of one recorded session (in order) under the scripted teachers' view.

    Built once per (rows, tables): a later call with the same ``rows`` object and a
    ``recorded`` with the same ``optimal`` and ``expert`` tables and budgets returns the same
    view, whose arrays are read-only (the rows must not be changed in between; the likelihood
    records never do).
    """
    held = _VIEWS.get(id(rows))
    if held is not None and held[0]() is rows:
        kept = held[1]
    else:
        kept = []
        try:
            ref = weakref.ref(rows, lambda _, key=id(rows): _VIEWS.pop(key, None))
        except TypeError:  # rows that cannot be weakly referenced: no memo
            ref = None
        if ref is not None:
            _VIEWS[id(rows)] = (ref, kept)
    for optimal, expert, budgets, view in kept:
        if optimal is recorded.optimal and expert is recorded.expert and budgets == (recorded.demo_budget,
                                                                                       recorded.feedback_budget):
            return view
    view = _recorded_rows(rows, recorded)
    for value in vars(view).values():
        if isinstance(value, np.ndarray):
            value.flags.writeable = False
    # the tables are held here, so an `is` match cannot be a new table at a freed table's address
    kept.append((recorded.optimal, recorded.expert, (recorded.demo_budget, recorded.feedback_budget), view))
    return view


def _recorded_rows(rows: Any, recorded: Any) -> RecordedRows:
    from hirlbench.data.features import move_good
    from hirlbench.data.structure import decision_points  # pandas: not imported with the teachers

    n = len(rows)
    optimal = recorded.optimal
    if optimal is None:
        raise ValueError(f"task {recorded.task_name!r} cannot say which moves are on a shortest path")
    keys = rows["state_key"].astype(str).tolist()
    acts = rows["action"].astype(int).to_numpy()
    demo_row = (rows["label"].astype(str) == "demonstration").to_numpy()
    good = move_good(keys, acts, optimal) & ~demo_row
    table = recorded.expert
    expert = None
    if table is not None:
        missing = next((k for k in keys if k not in table), None)
        if missing is not None:
            raise ValueError(f"the expert model of task {recorded.task_name!r} has no state {missing!r}")
        expert = [table[k] for k in keys]
        improvement = np.array([here - ln[a] for (_, ln, here), a in zip(expert, acts)], dtype=float)
        advantage = np.array([rw[a] + here - ln[a] for (rw, ln, here), a in zip(expert, acts)], dtype=float)
    else:  # what the scripted teachers assume without action_outcomes() (expert.successor_outcomes)
        improvement = good.astype(float)
        advantage = np.where(good, 0.0, -1.0)
    improvement = np.where(demo_row, 0.0, improvement)
    advantage = np.where(demo_row, -1.0, advantage)
    return RecordedRows(
        n=n, keys=keys, actions=acts, decision=decision_points(rows), demo_row=demo_row,
        episode=rows["episode"].astype(int).to_numpy(),
        fb_left=(recorded.feedback_budget - rows["cum_feedback"].to_numpy()) > 0,
        demo_left=(recorded.demo_budget - rows["cum_demo_steps"].to_numpy()) > 0,
        good=good, improvement=improvement, advantage=advantage, expert=expert,
    )


def learner_gamma(recorded: Any, who: str) -> float:
    """The run's learner's discount, which ``who``'s rule reads; a ValueError when the run has none."""
    if recorded.gamma is None:
        raise ValueError(f"{who} reads the learner's discount gamma, and the run's learner has none")
    return float(recorded.gamma)


def importance(view: RecordedRows, gamma: float, who: str) -> np.ndarray:
    """``I*(s) = max_a Q*(s,a) − min_a Q*(s,a)`` at every row (:func:`expert.expert_importance`)."""
    if view.expert is None:
        raise ValueError(f"{who} needs the expert's model of every state (the task's batched action_outcomes_by_state())")
    memo: dict[tuple, float] = {}
    out = np.empty(view.n)
    for i, (rw, ln, _) in enumerate(view.expert):
        key = (rw, ln)
        if key not in memo:
            q = _expert_q(list(rw), list(ln), gamma)
            memo[key] = float(q.max() - q.min())
        out[i] = memo[key]
    return out


def advise_labels(view: RecordedRows) -> np.ndarray:
    """The oracles' advice (:func:`hirlbench_teachers.oracles.advise`) as a label per row: a good move
    gets feedback while the budget lasts; otherwise a demonstration while its budget lasts, else feedback."""
    return np.where(view.good, np.where(view.fb_left, 2, 0),
                    np.where(view.demo_left, 1, np.where(view.fb_left, 2, 0)))


def certain(labels: np.ndarray, epsilon: float = DISTRIBUTION_EPSILON) -> np.ndarray:
    """Deterministic labels as probabilities: 1 − ε on the label plus ε/3 on each."""
    n = len(labels)
    out = np.full((n, 3), epsilon / 3.0)
    out[np.arange(n), labels] += 1.0 - epsilon
    return out


def mixed(proba: np.ndarray, epsilon: float = DISTRIBUTION_EPSILON) -> np.ndarray:
    """A rule's label probabilities mixed with ε: ``(1 − ε) P + ε/3``."""
    return (1.0 - epsilon) * np.asarray(proba, dtype=float) + epsilon / 3.0


def mixed_valence(p_positive: np.ndarray, epsilon: float = DISTRIBUTION_EPSILON) -> np.ndarray:
    """A rule's P(+1 | feedback) mixed with ε: ``(1 − ε) p + ε/2`` (a certain sign gets 1 − ε/2)."""
    return (1.0 - epsilon) * np.asarray(p_positive, dtype=float) + epsilon / 2.0


#: most queue contents :func:`delayed_feedback` follows exactly (2 ** delay with a delay of `delay` steps)
MAX_QUEUE_STATES = 1 << 14


def delayed_feedback(view: RecordedRows, push: np.ndarray, positive: np.ndarray, delay: int) -> tuple[np.ndarray, np.ndarray]:
    """Huang's delayed labels, exactly: (P(feedback) per row, P(+1 | feedback) per row).

    At every decision point ``i`` a label is queued with probability ``push[i]`` (its P(+1)
    ``positive[i]``), due at session step ``i + 1 + delay``; at a decision point the head of the
    queue is handed out once due (one a step), as feedback while the budget lasts. The queue's
    contents (which decision points queued a label) are followed as a distribution.
    """
    states: dict[tuple[int, ...], float] = {(): 1.0}
    p_fb = np.zeros(view.n)
    num = np.zeros(view.n)
    for i in np.flatnonzero(view.decision).tolist():
        step = i + 1
        out: dict[tuple[int, ...], float] = {}
        f = float(push[i])
        for st, p in states.items():
            for queued, w in ((st + (i,), p * f), (st, p * (1.0 - f))):
                if w <= 0.0:
                    continue
                if queued and queued[0] + 1 + delay <= step:
                    if view.fb_left[i]:
                        p_fb[i] += w
                        num[i] += w * positive[queued[0]]
                    queued = queued[1:]
                out[queued] = out.get(queued, 0.0) + w
        if len(out) > MAX_QUEUE_STATES:
            raise ValueError(f"delay {delay} keeps more than {MAX_QUEUE_STATES} queue contents: not stated exactly")
        states = out
    valence = np.divide(num, p_fb, out=np.full(view.n, 0.5), where=p_fb > 0)
    return np.clip(p_fb, 0.0, 1.0), valence


def myopic_margins(view: RecordedRows, gamma: float, segment: int) -> np.ndarray:
    """B-Pref's myopic margin ``m = sum_k gamma**k (A_{t-k} − A_REF)`` at every decision point, over
    the last ``segment`` decision points of the episode (NaN elsewhere)."""
    out = np.full(view.n, np.nan)
    weights = gamma ** np.arange(segment, dtype=float)
    hist: list[float] = []
    episode = None
    for i in np.flatnonzero(view.decision).tolist():
        if view.episode[i] != episode:
            episode, hist = view.episode[i], []
        hist.append(float(view.advantage[i]))
        if len(hist) > segment:
            hist.pop(0)
        recent = np.array(hist[::-1])
        out[i] = float(np.dot(weights[: len(recent)], recent - A_REF))
    return out


def sigmoid(x: np.ndarray) -> np.ndarray:
    """``1 / (1 + exp(−x))`` without overflow (as B-Pref's critic computes it)."""
    return np.array([0.5 * (1.0 + math.tanh(0.5 * v)) for v in np.asarray(x, dtype=float).tolist()])
