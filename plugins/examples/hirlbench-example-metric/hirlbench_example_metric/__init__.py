"""An example external hirlbench plugin: two downstream metrics, one from ``metrics``, one from the steps.

* ``positive_share``: the share of a session's feedback that is positive (from ``metrics``).
* ``feedback_agreement``: of every two feedback signals given in the same state, the share that
  agree in sign (from the session's step events, ``inputs="session"``; NaN when the session
  record carries no step rows or no state got feedback twice).
"""

from __future__ import annotations

import math
from typing import Any, Mapping

from hirlbench import MetricSpec, hookimpl


def positive_share(metrics: Mapping[str, Any]) -> float:
    """Positive feedback / all feedback of one session (NaN without feedback)."""
    n = metrics.get("feedback") or 0
    return float(metrics.get("feedback_positive") or 0) / n if n else math.nan


def feedback_agreement(session: Mapping[str, Any]) -> float:
    """Of all pairs of feedback signals in the same state, the share with the same sign."""
    steps = session["steps"]  # a DataFrame in the dataset row form, or None
    if steps is None:
        return math.nan
    feedback = steps[steps["label"] == "feedback"]
    pairs = agree = 0
    for _, group in feedback.groupby("state_key"):
        values = group["feedback_value"].tolist()
        for i in range(len(values)):
            for j in range(i + 1, len(values)):
                pairs += 1
                agree += values[i] == values[j]
    return agree / pairs if pairs else math.nan


POSITIVE_SHARE = MetricSpec(
    name="positive_share", fn=positive_share, kind="downstream", higher_is_better=True,
    description="Example plugin: share of a session's feedback that is positive.",
    label="positive share", digits=2,
)
FEEDBACK_AGREEMENT = MetricSpec(
    name="feedback_agreement", fn=feedback_agreement, kind="downstream", higher_is_better=True,
    description="Example plugin: share of same-state feedback pairs that agree (needs step rows).",
    inputs="session", label="same-state agreement", digits=2,
)


@hookimpl
def register_metrics(register):
    """Register both metrics."""
    register(POSITIVE_SHARE)
    register(FEEDBACK_AGREEMENT)
