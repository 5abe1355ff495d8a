"""The session record a metric function sees, with the session's step events (docs/plugin-hooks.md).

A downstream metric declared ``MetricSpec(inputs="session")`` is called ``fn(session)`` instead of
``fn(metrics)``; realism metrics always get session dicts. :func:`session_view` builds that dict:

- ``metrics``: the session's outcome mapping (docs/records.md);
- ``trace``: the intervention trace (counts, progress times of demonstrations and feedback, gaps);
- ``steps``: a pandas DataFrame of the session's step events in the dataset row form
  (``hirlbench.data.schema.COLUMNS``: one row per timestep, ``label`` none/demonstration/feedback,
  ``feedback_value``, ``t_session``, ``state_key``, ``action``, ...) when the record carries them
  (a ``steps`` list of row dicts, or a DataFrame), else None. Human sessions and simulated ones
  recorded with step-level records have them; a metric must return NaN when it needs ``steps``
  and gets None.
"""

from __future__ import annotations

from typing import Any, Mapping

SESSION_INPUTS: tuple[str, ...] = ("metrics", "session")


def steps_frame(session: Mapping[str, Any]) -> Any:
    """The session's step rows as a DataFrame (dataset row form), or None when it has none."""
    steps = session.get("steps")
    if steps is None:
        return None
    import pandas as pd

    if isinstance(steps, pd.DataFrame):
        return steps
    return pd.DataFrame(list(steps))


def session_view(session: Mapping[str, Any]) -> dict[str, Any]:
    """``{"metrics", "trace", "steps"}`` of one session record (see the module docstring)."""
    return {"metrics": dict(session.get("metrics") or {}), "trace": dict(session.get("trace") or {}),
            "steps": steps_frame(session)}


class SessionInput:
    """A metric function called with :func:`session_view` rather than the ``metrics`` mapping."""

    session_input = True

    def __init__(self, fn: Any) -> None:
        self.fn = fn

    def __call__(self, metrics: Mapping[str, Any]) -> float:  # the plain form, for callers that have no session
        return self.fn({"metrics": dict(metrics), "trace": {}, "steps": None})
