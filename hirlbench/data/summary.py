"""Dataset summaries: label balance, budget use and session outcomes derived from the rows.

Session outcomes follow docs/engine.md and :mod:`hirlbench.sim.session`:

- **Done** when some episode ended with ``episode_success`` true on a row whose label is not
  ``demonstration`` (the goal was reached by a learner-chosen action); otherwise **Time**.
- **attempts**: the episode number of that first success.
- **time_to_completion**: ``t_session`` of the successful row plus one step length, since
  ``t_session`` is the time *before* the row's action. The step length is the session's median
  positive difference of consecutive ``t_session`` values (the dataset's median when a session has
  a single row); session.py measures the same ``session_step * seconds_per_step``.
- **demonstrations**: distinct ``demo_id`` values; **demo_steps**: demonstration rows;
  **feedback**: feedback rows; **interventions** = demonstrations + feedback.

Both functions expect a frame that passed validation (:func:`hirlbench.data.validate.load_dataset`
or rows built by :func:`hirlbench.sim.session.run_session`).
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np
import pandas as pd

from hirlbench.data.schema import SCHEMA_VERSION
from hirlbench.sim.teaching import LABELS

SESSION_COLUMNS: tuple[str, ...] = (
    "participant_id",
    "session_id",
    "task",
    "outcome",
    "attempts",
    "time_to_completion",
    "demo_steps",
    "demonstrations",
    "feedback",
    "feedback_positive",
    "interventions",
    "steps",
    "episodes",
    "total_reward",
    "demo_budget",
    "feedback_budget",
)


#: decimals of a trace's progress values and gaps (records keep them rounded)
TRACE_DIGITS = 4


def make_trace(demo_progress: list[float], feedback_progress: list[float], feedback_gaps: list[float]) -> dict[str, Any]:
    """A session's trace (what realism and Fig. 5 read; docs/records.md): when demonstrations
    started and feedback came, as session progress in [0, 1], the gaps between feedback events
    (s), and the two counts. The one constructor for simulated and recorded sessions alike."""
    return {
        "demo_progress": demo_progress,
        "feedback_progress": feedback_progress,
        "feedback_gaps": feedback_gaps,
        "demonstrations": len(demo_progress),
        "feedback": len(feedback_progress),
    }


def session_table(df: pd.DataFrame) -> pd.DataFrame:
    """One row per session (in order of first appearance) with its outcomes derived from the rows.

    Columns: :data:`SESSION_COLUMNS`. ``attempts`` (nullable Int64) and ``time_to_completion``
    (float seconds) are missing for Time sessions.
    """
    label = df["label"]
    is_demo = (label == "demonstration").to_numpy()
    is_fb = (label == "feedback").to_numpy()
    positive = (df["feedback_value"] > 0).to_numpy(dtype=bool, na_value=False) & is_fb
    success = df["episode_success"].to_numpy(dtype=bool) & ~is_demo
    sessions = df["session_id"]
    step_gap = df.groupby(sessions, sort=False)["t_session"].diff()
    work = pd.DataFrame(
        {
            "session_id": sessions.to_numpy(),
            "participant_id": df["participant_id"].to_numpy(),
            "task": df["task"].to_numpy(),
            "episode": df["episode"].to_numpy(),
            "reward": df["reward"].to_numpy(dtype=float),
            "is_demo": is_demo,
            "is_fb": is_fb,
            "positive": positive,
            "demo_id": df["demo_id"].where(is_demo).to_numpy(dtype=object),
            "step_gap": step_gap.where(step_gap > 0).to_numpy(dtype=float),
            "demo_budget": df["demo_budget"].to_numpy(),
            "feedback_budget": df["feedback_budget"].to_numpy(),
        }
    )
    table = work.groupby("session_id", sort=False).agg(
        participant_id=("participant_id", "first"),
        task=("task", "first"),
        demo_steps=("is_demo", "sum"),
        demonstrations=("demo_id", "nunique"),
        feedback=("is_fb", "sum"),
        feedback_positive=("positive", "sum"),
        steps=("episode", "size"),
        episodes=("episode", "max"),
        total_reward=("reward", "sum"),
        demo_budget=("demo_budget", "first"),
        feedback_budget=("feedback_budget", "first"),
        step_length=("step_gap", "median"),
    )
    fallback = float(np.nanmedian(work["step_gap"])) if work["step_gap"].notna().any() else 0.0
    step_length = table["step_length"].fillna(fallback)

    first_success = (
        pd.DataFrame({"session_id": sessions.to_numpy(), "episode": df["episode"].to_numpy(),
                      "t_session": df["t_session"].to_numpy(dtype=float)})[success]
        .groupby("session_id", sort=False)
        .first()
        .reindex(table.index)
    )
    done = first_success["episode"].notna()
    table["outcome"] = np.where(done, "Done", "Time")
    table["attempts"] = first_success["episode"].astype("Int64")
    table["time_to_completion"] = first_success["t_session"] + step_length.where(done)
    table["interventions"] = table["demonstrations"] + table["feedback"]
    table = table.reset_index()
    for name in ("demo_steps", "demonstrations", "feedback", "feedback_positive", "interventions",
                 "steps", "episodes"):
        table[name] = table[name].astype("int64")
    return table[list(SESSION_COLUMNS)]


def summarize(df: pd.DataFrame, optimal: Mapping[str, Mapping[str, frozenset]] | None = None) -> dict[str, Any]:
    """A JSON-able summary: sizes, label balance, budget use, Done/Time, per-task outcomes and
    the teaching statistics of :func:`teaching_statistics`.

    Undefined numbers (a mean over no sessions, a share of no feedback) are ``None``.
    """
    sessions = session_table(df)
    counts = df["label"].value_counts()
    label_counts = {name: int(counts.get(name, 0)) for name in LABELS}
    rows = len(df)
    return {
        "schema_version": SCHEMA_VERSION,
        "rows": rows,
        "participants": int(df["participant_id"].nunique()),
        "sessions": len(sessions),
        "sessions_per_task": {str(t): int(n) for t, n in sessions.groupby("task", sort=True).size().items()},
        "label_counts": label_counts,
        "label_share": {name: (n / rows if rows else None) for name, n in label_counts.items()},
        "budget_use": {
            "demo_steps": _budget_use(sessions["demo_steps"], sessions["demo_budget"]),
            "feedback": _budget_use(sessions["feedback"], sessions["feedback_budget"]),
        },
        "outcomes": {
            "Done": int((sessions["outcome"] == "Done").sum()),
            "Time": int((sessions["outcome"] == "Time").sum()),
        },
        "per_task": {str(task): _outcomes(group) for task, group in sessions.groupby("task", sort=True)},
        **teaching_statistics(df, optimal),
    }


def _quartiles(values: np.ndarray, extra: bool = False) -> dict[str, Any] | None:
    values = np.asarray(values, dtype=float)
    values = values[~np.isnan(values)]
    if not len(values):
        return None
    qs = {"min": 0, "q1": 25, "median": 50, "q3": 75, "max": 100}
    if extra:
        qs = {"p10": 10, **qs, "p90": 90}
    out: dict[str, Any] = {k: round(float(np.percentile(values, q)), 4) for k, q in qs.items()}
    out["n"] = int(len(values))
    return out


def teaching_statistics(
    df: pd.DataFrame, optimal: Mapping[str, Mapping[str, frozenset]] | None = None, min_feedback: int = 5
) -> dict[str, Any]:
    """How people teach in ``df``: valence, informativeness, delays, bursts and timing.

    - ``feedback_positive_share``: share of feedback rows with value +1;
      ``feedback_positive_share_by_participant``: quartiles over participants with at least
      ``min_feedback`` feedback rows.
    - ``feedback_agrees_with_judged_move``: share of feedback whose value agrees with whether the
      logged move was a shortest-path move (``optimal``: ``{task: {state_key: actions}}``, see
      :mod:`hirlbench.data.judge`); ``None`` without it. Also per task.
    - ``reaction_delay_s``: p10/quartiles/p90 of the optional ``reaction_delay_s`` column.
    - ``feedback_bursts``: share of feedback rows that follow another feedback row of the same
      session within 2 rows.
    - ``intervention_rate_by_fifth``: per task, the share of decision points with an intervention
      (a feedback or a demonstration start) in each fifth of the session's duration.
    """
    from hirlbench.data.structure import decision_points

    fb = (df["label"] == "feedback").to_numpy()
    values = df["feedback_value"].to_numpy(dtype=float, na_value=np.nan)
    positive = values > 0
    stats: dict[str, Any] = {"feedback_positive_share": _number(positive[fb].mean()) if fb.any() else None}
    per_person = pd.DataFrame({"p": df["participant_id"].to_numpy()[fb], "pos": positive[fb]}).groupby("p")["pos"]
    counts = per_person.size()
    stats["feedback_positive_share_by_participant"] = _quartiles(
        per_person.mean()[counts >= min_feedback].to_numpy()
    )
    agree: dict[str, Any] | None = None
    if optimal:
        tasks = df["task"].to_numpy()[fb]
        keys = df["state_key"].to_numpy()[fb]
        actions = df["action"].to_numpy()[fb]
        good = np.array([
            (int(a) in optimal[t].get(str(k), ())) if t in optimal else np.nan
            for t, k, a in zip(tasks, keys, actions)
        ], dtype=float)
        known = ~np.isnan(good)
        ok = (good[known] > 0) == positive[fb][known]
        if known.any():
            agree = {"all": _number(ok.mean()), "n": int(known.sum())}
            for t in sorted(set(tasks[known])):
                sel = tasks[known] == t
                agree[str(t)] = _number(ok[sel].mean())
    stats["feedback_agrees_with_judged_move"] = agree["all"] if agree else None
    stats["feedback_agreement_by_task"] = agree
    stats["reaction_delay_s"] = (
        _quartiles(df["reaction_delay_s"].to_numpy(dtype=float, na_value=np.nan)[fb], extra=True)
        if "reaction_delay_s" in df.columns else None
    )
    session = df["session_id"].to_numpy()
    position = df.groupby("session_id", sort=False).cumcount().to_numpy()
    fb_pos, fb_sess = position[fb], session[fb]
    follows = (fb_sess[1:] == fb_sess[:-1]) & (fb_pos[1:] - fb_pos[:-1] <= 2)
    stats["feedback_bursts"] = _number(follows.sum() / fb.sum()) if fb.any() else None
    decide = decision_points(df)
    length = df.groupby("session_id", sort=False)["t_session"].transform("max").replace(0, np.nan)
    fifth = np.clip((df["t_session"] / length).to_numpy(dtype=float, na_value=0.0) * 5, 0, 4.999).astype(int)
    acted = (df["label"] != "none").to_numpy()
    timing = pd.DataFrame({"task": df["task"].to_numpy(), "fifth": fifth, "acted": acted})[decide]
    stats["intervention_rate_by_fifth"] = {
        str(task): [round(float(v), 4) for v in group.groupby("fifth")["acted"].mean().reindex(range(5)).fillna(0.0)]
        for task, group in timing.groupby("task", sort=True)
    }
    return stats


def _budget_use(used: pd.Series, budget: pd.Series) -> dict[str, Any]:
    """Mean/max use per session and the share of sessions that spent the whole budget."""
    return {
        "mean_per_session": _number(used.mean()),
        "max_per_session": int(used.max()) if len(used) else None,
        "exhausted_share": _number((used >= budget).mean()),
    }


def _outcomes(sessions: pd.DataFrame) -> dict[str, Any]:
    """Outcome statistics of one task's sessions (rows of :func:`session_table`)."""
    done = sessions[sessions["outcome"] == "Done"]
    n_feedback = int(sessions["feedback"].sum())
    return {
        "sessions": len(sessions),
        "done": len(done),
        "time": len(sessions) - len(done),
        "success_rate": _number(len(done) / len(sessions)) if len(sessions) else None,
        "mean_time_to_completion": _number(done["time_to_completion"].mean()),
        "mean_attempts": _number(done["attempts"].astype(float).mean()),
        "mean_interventions": _number(sessions["interventions"].mean()),
        "mean_demonstrations": _number(sessions["demonstrations"].mean()),
        "mean_demo_steps": _number(sessions["demo_steps"].mean()),
        "mean_feedback": _number(sessions["feedback"].mean()),
        "positive_feedback_share": (
            _number(sessions["feedback_positive"].sum() / n_feedback) if n_feedback else None
        ),
    }


def _number(value: Any) -> float | None:
    """A plain float for JSON, ``None`` for NaN/NA (e.g. the mean of an empty selection)."""
    if value is None or value is pd.NA:
        return None
    value = float(value)
    return None if math.isnan(value) else value
