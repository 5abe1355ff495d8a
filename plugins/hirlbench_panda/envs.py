"""The task environments: one gymnasium API over the grid MDP, two backends.

:class:`GridEnv` holds the grid state and everything the session loop and the teachers call
(``state_key``, ``distance_to_goal()``, ``expert_action()``, ...); as it stands it is the
``kinematic`` backend (no physics). The ``pybullet`` backend
(:class:`hirlbench_panda.pybullet_env.PandaGridEnv`) subclasses it and only adds the arm: it
places the Panda in every cell the grid moves to and blocks the move when the arm cannot get
there. :func:`make_task` builds either; PyBullet is imported only when it is asked for.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from hirlbench_panda.grid import MOVED, N_ACTIONS, GridGeometry, GridMDP, mdp_for


class GridEnv(gym.Env):
    """A hirlbench task on the grid MDP without physics (the ``kinematic`` backend).

    Observation (float32): end-effector position (m), current target position (m), index of
    the current target. Reward: ``step_reward`` (-1) per action, plus ``obstacle_penalty`` (-1)
    for a move into the obstacle. ``terminated`` when the last target is reached,
    ``truncated`` after ``max_episode_steps`` actions. Info: ``blocked``,
    ``physically_blocked``, ``cell``, ``subgoal``, ``subgoal_reached``.
    """

    metadata: dict[str, Any] = {"render_modes": []}
    backend = "kinematic"

    def __init__(self, task: str | GridGeometry = "reach", render_mode: str | None = None) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"the {self.backend} backend cannot render {render_mode!r}; "
                f"it supports: {self.metadata['render_modes'] or 'none'}"
            )
        self.render_mode = render_mode
        self.mdp: GridMDP = mdp_for(task)
        geo = self.mdp.geometry
        self.task_name: str = geo.task
        self.task_version: int = geo.version
        self.seconds_per_step: float = geo.seconds_per_step
        self.max_episode_steps: int = geo.max_episode_steps
        self.session_time_limit: float = geo.session_time_limit
        self.action_space = spaces.Discrete(N_ACTIONS)
        margin = geo.cell_size  # room for a measured end effector slightly off its cell
        low_m = self.mdp.centres.min(axis=0) - margin
        high_m = self.mdp.centres.max(axis=0) + margin
        self.observation_space = spaces.Box(
            low=np.concatenate([low_m, low_m, [0.0]]).astype(np.float32),
            # (a bound of at least 1: gymnasium warns about a degenerate Box dimension)
            high=np.concatenate([high_m, high_m, [max(self.mdp.n_subgoals - 1, 1)]]).astype(np.float32),
            dtype=np.float32,
        )
        self._target_obs = [self.mdp.centres[t].astype(np.float32) for t in self.mdp.targets]
        self._cell = self.mdp.start
        self._subgoal = 0
        self._steps = 0

    # --- gymnasium API -------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Back to the fixed start cell and the first target (the task has no randomness)."""
        super().reset(seed=seed)
        self._cell = self.mdp.start
        self._subgoal = 0
        self._steps = 0
        self._place_arm(self._cell)
        return self._obs(), self._info(False, False, False)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Move one cell by the grid rule (blocked moves leave the arm where it is)."""
        a = int(action)
        if not 0 <= a < N_ACTIONS:
            raise ValueError(f"action must be an int in 0..{N_ACTIONS - 1}, got {action!r}")
        self._steps += 1
        cell, subgoal, reward, kind, reached, terminated = self.mdp.step(self._cell, self._subgoal, a)
        physically_blocked = False
        if kind == MOVED:
            failure = self._move_arm(cell)
            if failure is not None:  # the arm cannot get there: blocked after all
                physically_blocked = True
                geo = self.mdp.geometry
                reward = geo.step_reward + (geo.obstacle_penalty if failure == "obstacle" else 0.0)
                cell, subgoal, reached, terminated = self._cell, self._subgoal, False, False
        self._cell, self._subgoal = cell, subgoal
        truncated = not terminated and self._steps >= self.max_episode_steps
        info = self._info(kind != MOVED or physically_blocked, physically_blocked, reached)
        return self._obs(), float(reward), terminated, truncated, info

    def close(self) -> None:
        """Nothing to release without physics."""

    # --- hirlbench task API (hot path: plain lookups) -------------------------------------
    @property
    def state_key(self) -> str:
        """The discretised state: ``"i,j,k"``, or ``"i,j,k|g"`` with the index of the next target."""
        return self.mdp.state_keys[self._subgoal][self._cell]

    @property
    def cell(self) -> tuple[int, int, int]:
        """The end effector's grid cell."""
        return self.mdp.cells[self._cell]

    @property
    def subgoal(self) -> int:
        """Index of the current target."""
        return self._subgoal

    def distance_to_goal(self) -> float:
        """Euclidean distance (m) from the end effector's cell centre to the current target."""
        return self.mdp.distance_list[self._subgoal][self._cell]

    def expert_action(self) -> int | None:
        """One move on a shortest path (the lowest action index among them); None at the goal."""
        return self.mdp.expert[self._subgoal][self._cell]

    def optimal_actions(self) -> list[int]:
        """Every move that lies on some shortest path from the current state."""
        return list(self.mdp.optimal[self._subgoal][self._cell])

    def action_outcomes(self) -> tuple[list[float], list[int]]:
        """Per action 0..5: the reward the move would give and the moves left after it (0 at the goal).

        The expert's one-step model, read from the grid without moving the arm (the task
        contract's optional expert interface: scripted teachers judge moves with it).
        """
        return self.mdp.action_outcomes(self._cell, self._subgoal)

    def optimal_actions_by_state(self) -> dict[str, tuple[int, ...]]:
        """Every state's shortest-path moves, ``{state_key: actions}`` (the goal has none)."""
        mdp = self.mdp
        return {
            mdp.state_keys[g][c]: tuple(mdp.optimal[g][c])
            for g in range(mdp.n_subgoals)
            for c in range(mdp.n_cells)
        }

    def expert_path(self, max_len: int | None = None) -> list[int]:
        """The expert's moves from the current state to the goal (at most ``max_len``)."""
        return self.mdp.expert_path(self._cell, self._subgoal, max_len)

    def shortest_path_length(self) -> int:
        """Moves left on a shortest path from the current state to the goal."""
        return self.mdp.value_list[self._subgoal][self._cell]

    def optimal_path_length(self) -> int:
        """Moves on a shortest path from the start state to the goal."""
        return self.mdp.optimal_path_length

    def geometry(self) -> dict[str, Any]:
        """The task's fixed geometry (JSON-able), as recorded with every result."""
        return {**self.mdp.geometry.as_dict(), "optimal_path_length": self.mdp.optimal_path_length}

    # --- backend hooks --------------------------------------------------------------------
    def _place_arm(self, cell: int) -> None:
        """Put the arm in ``cell`` unconditionally (reset)."""

    def _move_arm(self, cell: int) -> str | None:
        """Try to move the arm to ``cell``: None when it got there, else why not ("obstacle", ...)."""
        return None

    def _ee_position(self) -> np.ndarray:
        return self.mdp.centres[self._cell]

    def _obs(self) -> np.ndarray:
        obs = np.empty(7, dtype=np.float32)
        obs[:3] = self._ee_position()
        obs[3:6] = self._target_obs[self._subgoal]
        obs[6] = self._subgoal
        return obs

    def _info(self, blocked: bool, physically_blocked: bool, reached: bool) -> dict[str, Any]:
        return {
            "blocked": blocked,
            "physically_blocked": physically_blocked,
            "cell": self.mdp.cells[self._cell],
            "subgoal": self._subgoal,
            "subgoal_reached": reached,
        }
