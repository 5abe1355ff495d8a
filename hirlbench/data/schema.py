"""Dataset schema v1 (docs/dataset-schema.md): one row per timestep of a teaching session."""

from __future__ import annotations

SCHEMA_VERSION = 1

#: required columns and their kind: str, int, float, bool, label, optional-int, optional-str
COLUMNS: dict[str, str] = {
    "participant_id": "str",
    "session_id": "str",
    "task": "str",
    "episode": "int",
    "step": "int",
    "t_episode": "float",
    "t_session": "float",
    "state_key": "str",
    "action": "int",
    "reward": "float",
    "cum_reward": "float",
    "distance_to_goal": "float",
    "label": "label",
    "feedback_value": "optional-int",
    "demo_id": "optional-str",
    "cum_demo_steps": "int",
    "cum_feedback": "int",
    "demo_budget": "int",
    "feedback_budget": "int",
    "episode_success": "bool",
}
REQUIRED_COLUMNS: tuple[str, ...] = tuple(COLUMNS)
