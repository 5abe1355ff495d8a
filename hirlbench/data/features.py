"""The one feature function, shared by dataset generation, training and deployment.

Every feature describes the moment of decision, before the step's action is executed
(docs/dataset-schema.md — the paper's six features):

=====================  =======================================================
``demo_followed``      cumulative demonstration steps so far / demonstration budget
``feedback_followed``  cumulative feedback signals so far / feedback budget
``t_episode``          simulated seconds elapsed in the episode
``t_session``          simulated seconds elapsed in the session ("game time")
``distance_to_goal``   Euclidean distance (m) from the end effector to the current target
``cum_reward``         reward accumulated in the episode so far
=====================  =======================================================
"""

from __future__ import annotations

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


def compute_features(table: Mapping[str, Any] | Any) -> np.ndarray:
    """Feature matrix (n_rows, 6) from dataset columns: a DataFrame, or a mapping of scalars/arrays."""
    col = {c: np.atleast_1d(np.asarray(table[c], dtype=float)) for c in FEATURE_COLUMNS}
    demo_budget = np.where(col["demo_budget"] > 0, col["demo_budget"], 1.0)
    feedback_budget = np.where(col["feedback_budget"] > 0, col["feedback_budget"], 1.0)
    return np.column_stack(
        [
            col["cum_demo_steps"] / demo_budget,
            col["cum_feedback"] / feedback_budget,
            col["t_episode"],
            col["t_session"],
            col["distance_to_goal"],
            col["cum_reward"],
        ]
    )
