"""The shape of a record's fields that the leaderboard and metrics read (issue 25, item 3).

Reading a record checks only that it is JSON with a ``key``; a hand-edited record whose
``trace`` is a string, or whose ``metrics.feedback`` is a list, used to reach realism and fail
there with an ``AttributeError``. :func:`record_shape_problem` names the first field of a record
that is not of the shape hirlbench writes (docs/records.md), so the reader can refuse the file
naming the file, line and field. Only containers and the numbers the readers compute with are
checked, one ``isinstance`` per value: cheap next to parsing the line.
"""

from __future__ import annotations

from typing import Any

_NUMBER = (int, float)
#: metrics read as numbers (``None`` allowed: undefined, e.g. a Time session's attempts)
NUMERIC_METRICS = (
    "attempts", "time_to_completion", "episodes", "steps", "session_time", "total_reward", "demo_steps",
    "demonstrations", "feedback", "feedback_positive", "greedy_success", "greedy_path_ratio",
)
#: trace fields that are lists of numbers, and those that are counts
TRACE_LISTS = ("demo_progress", "feedback_progress", "feedback_gaps")
TRACE_COUNTS = ("demonstrations", "feedback")
#: per kind, the fields that are objects (a ``predictive`` record names its teacher by a string)
_OBJECTS = {
    "session": ("teacher", "task", "learner", "run", "seeds", "session_config", "fold"),
    "error": ("teacher", "task", "learner", "run", "seeds", "session_config", "fold", "error"),
    "human": ("task", "run", "dataset"),
    "predictive": ("run",),
}


def _numbers_problem(values: Any, where: str) -> str | None:
    if not isinstance(values, list):
        return f"{where} is a {type(values).__name__}, not a list of numbers"
    kinds = {type(v) for v in values}
    if not kinds <= {int, float}:
        bad = next(v for v in values if type(v) not in (int, float))
        return f"{where} holds {bad!r}, not a number"
    return None


def session_shape_problem(session: Any, where: str) -> str | None:
    """Why one session (a ``session`` record, or a ``human`` record's session) is not of hirlbench's
    shape, or None. ``where`` prefixes the field names (``"sessions[3]."``)."""
    if not isinstance(session, dict):
        return f"{where.rstrip('.')} is a {type(session).__name__}, not an object"
    metrics = session.get("metrics")
    if metrics is not None:
        if not isinstance(metrics, dict):
            return f"{where}metrics is a {type(metrics).__name__}, not an object"
        for name in NUMERIC_METRICS:
            v = metrics.get(name)
            if v is not None and (isinstance(v, bool) and name not in ("greedy_success",) or not isinstance(v, _NUMBER)):
                return f"{where}metrics.{name} is {v!r}, not a number"
    trace = session.get("trace")
    if trace is not None:
        if not isinstance(trace, dict):
            return f"{where}trace is a {type(trace).__name__}, not an object"
        for name in TRACE_LISTS:
            if trace.get(name) is not None:
                problem = _numbers_problem(trace[name], f"{where}trace.{name}")
                if problem:
                    return problem
        for name in TRACE_COUNTS:
            v = trace.get(name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, _NUMBER)):
                return f"{where}trace.{name} is {v!r}, not a number"
    return None


def record_shape_problem(rec: dict[str, Any]) -> str | None:
    """Why the record ``rec`` (a dict with a ``key``) is not of the shape hirlbench writes, or None."""
    kind = rec.get("kind")
    if kind is not None and not isinstance(kind, str):
        return f"field kind is {kind!r}, not a string"
    for name in _OBJECTS.get(kind, ()):
        v = rec.get(name)
        if v is not None and not isinstance(v, dict):
            return f"field {name} is a {type(v).__name__}, not an object"
    if kind == "session":
        return session_shape_problem(rec, "")
    if kind == "human":
        sessions = rec.get("sessions")
        if sessions is None:
            return None
        if not isinstance(sessions, list):
            return f"field sessions is a {type(sessions).__name__}, not a list"
        for i, s in enumerate(sessions):
            problem = session_shape_problem(s, f"sessions[{i}].")
            if problem:
                return problem
    return None
