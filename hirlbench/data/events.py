"""The one featuriser of intervention *events*, for people's sessions and simulated ones alike.

Both sides are schema-v1 rows (docs/dataset-schema.md): a dataset's rows for people, the step
records of a run for simulated teachers (docs/records.md, ``steps/``). :func:`event_table` turns
the rows of many sessions into one row per intervention event — a feedback row, or the first row
of a demonstration — with state-conditioned features of that moment; a session without any event
gets a single row whose ``label`` is 0 and whose other features are NaN, so every session is
represented. The classifier two-sample test of realism (``hirlbench_metrics.c2st``) reads these.

=========================  ==============================================================
``label``                  1 demonstration, 2 feedback (0: the session has no event)
``feedback_value``         +1 / −1 on feedback, 0 on a demonstration
``move_good``              the judged move (feedback) or the first demonstrated move is on a
                           shortest path (the task's ``optimal_actions_by_state()``)
``demo_length``            moves of the demonstration (0 on feedback)
``demo_quality``           share of the demonstration's moves on a shortest path (NaN on feedback)
``recent_good``            share of the previous five moves of the session on a shortest path
``recent_progress``        distance to the goal five moves ago minus now (same episode), else NaN
``since_last_s``           simulated seconds since the session's previous event (NaN: first)
``prev_label``             the previous event's label (0: none)
``prev_value``             the previous event's feedback value (0: none or a demonstration)
``session_progress``       ``t_session`` / the session's last ``t_session``
``t_session``              simulated seconds into the session
``episode``, ``step``      episode number, step within the episode
=========================  ==============================================================

No feature is constant over a session (its event count, its share of positive feedback): with
one, the classifier learned to recognise the training sessions themselves and its out-of-fold
scores got noisier — the replay teacher's AUC in ``sequential`` was 0.72 with them, 0.99 without
(docs/metrics-and-leaderboard.md). Counts still enter through the number of events a session
contributes and ``since_last_s``.
"""

from __future__ import annotations

from typing import Mapping

import numpy as np
import pandas as pd

EVENT_FEATURES: tuple[str, ...] = (
    "label", "feedback_value", "move_good", "demo_length", "demo_quality",
    "recent_good", "recent_progress", "since_last_s", "prev_label", "prev_value",
    "session_progress", "t_session", "episode", "step",
)
#: the schema-v1 columns :func:`event_table` reads
EVENT_COLUMNS: tuple[str, ...] = (
    "episode", "step", "t_session", "state_key", "action", "distance_to_goal", "label", "feedback_value", "demo_id",
)
RECENT = 5  #: moves of "recent" history


def _good_moves(state_key: np.ndarray, action: np.ndarray, optimal: Mapping[str, frozenset[int]] | None) -> np.ndarray:
    """1.0 where ``action`` is a shortest-path move in ``state_key``, 0.0 elsewhere, NaN where unknown."""
    if not optimal:
        return np.full(len(action), np.nan)
    masks = {str(k): sum(1 << int(a) for a in v) for k, v in optimal.items()}
    m = pd.Series(state_key).map(masks).to_numpy(dtype=float)
    known = ~np.isnan(m)
    out = np.full(len(action), np.nan)
    out[known] = (m[known].astype(np.int64) >> action[known].astype(np.int64)) & 1
    return out


def event_table(rows: pd.DataFrame, optimal: Mapping[str, frozenset[int]] | None, key: str = "session_id") -> pd.DataFrame:
    """One row per intervention event of every session of ``rows`` (schema v1; sessions told apart
    by column ``key``), columns ``key`` then :data:`EVENT_FEATURES` (float); sessions sorted by key.

    ``optimal`` is ``{state_key: shortest-path actions}`` of the rows' task
    (:func:`hirlbench.data.judge.optimal_moves`); without it the move-quality features are NaN.
    """
    if rows.empty:
        return pd.DataFrame(columns=[key, *EVENT_FEATURES])
    rows = rows.sort_values([key, "episode", "step"], kind="stable")
    keys, sess = np.unique(rows[key].astype(str).to_numpy(), return_inverse=True)
    n_sess, n = len(keys), len(rows)
    first = np.searchsorted(sess, np.arange(n_sess))  # first row of each session
    lab = rows["label"].astype(str).to_numpy()
    is_fb, is_demo = lab == "feedback", lab == "demonstration"
    action = rows["action"].to_numpy(dtype=np.int64)
    good = _good_moves(rows["state_key"].astype(str).to_numpy(), action, optimal)
    fbv = pd.to_numeric(rows["feedback_value"], errors="coerce").fillna(0).to_numpy(dtype=float)
    demo = rows["demo_id"].astype(object).where(rows["demo_id"].notna(), "").to_numpy()
    t = rows["t_session"].to_numpy(dtype=float)
    ep = rows["episode"].to_numpy(dtype=np.int64)
    st = rows["step"].to_numpy(dtype=np.int64)
    dist = rows["distance_to_goal"].to_numpy(dtype=float)
    idx = np.arange(n)
    new_sess = np.r_[True, sess[1:] != sess[:-1]]
    starts = is_demo & (new_sess | np.r_[True, demo[1:] != demo[:-1]])
    # demonstration runs: length and good moves of each, read at its first row
    run = np.cumsum(starts) - 1
    # (at least one bin: a session of feedback only indexes bin 0, masked out, in the features below)
    runs = max(int(starts.sum()), 1)
    run_len = np.bincount(run[is_demo], minlength=runs)
    run_good = np.bincount(run[is_demo], weights=np.nan_to_num(good[is_demo]), minlength=runs)
    # recent history within the session
    lo = np.maximum(first[sess], idx - RECENT)
    cg = np.r_[0.0, np.cumsum(np.nan_to_num(good))]
    span = idx - lo
    with np.errstate(invalid="ignore", divide="ignore"):
        recent_good = np.where(span > 0, (cg[idx] - cg[lo]) / span, np.nan)
    recent_progress = np.where((span > 0) & (ep[lo] == ep), dist[lo] - dist, np.nan)
    t_end = np.maximum.reduceat(t, first) if n else np.zeros(0)
    ev = np.flatnonzero(is_fb | starts)
    es = sess[ev]
    m = len(ev)
    elab = np.where(is_fb[ev], 2.0, 1.0)
    efb = np.where(is_fb[ev], fbv[ev], 0.0)
    prev_same = np.r_[False, es[1:] == es[:-1]] if m else np.zeros(0, bool)
    shift = lambda a, fill: np.where(prev_same, np.r_[fill, a[:-1]] if m else a, fill)  # noqa: E731
    n_ev = np.bincount(es, minlength=n_sess).astype(float)
    demo_run = run[ev]
    is_d = elab == 1
    with np.errstate(invalid="ignore", divide="ignore"):
        feats = {
            "label": elab,
            "feedback_value": efb,
            "move_good": good[ev],
            "demo_length": np.where(is_d, run_len[np.where(is_d, demo_run, 0)] if m else 0, 0.0),
            "demo_quality": np.where(is_d, (run_good / np.maximum(run_len, 1))[np.where(is_d, demo_run, 0)] if m else 0,
                                     np.nan),
            "recent_good": recent_good[ev],
            "recent_progress": recent_progress[ev],
            "since_last_s": t[ev] - shift(t[ev], np.nan),
            "prev_label": shift(elab, 0.0),
            "prev_value": shift(efb, 0.0),
            "session_progress": t[ev] / np.where(t_end[es] > 0, t_end[es], 1.0),
            "t_session": t[ev],
            "episode": ep[ev].astype(float),
            "step": st[ev].astype(float),
        }
    events = pd.DataFrame({key: keys[es], **feats})
    silent = np.flatnonzero(n_ev == 0)
    if len(silent):
        empty = {f: np.full(len(silent), np.nan) for f in EVENT_FEATURES}
        empty.update(label=np.zeros(len(silent)))
        events = pd.concat([events, pd.DataFrame({key: keys[silent], **empty})], ignore_index=True)
        events = events.sort_values(key, kind="stable", ignore_index=True)
    return events
