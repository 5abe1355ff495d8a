"""The ``kinematic`` backend, batched: n independent copies of a task's grid MDP as arrays.

:class:`BatchGridEnv` holds one cell, one sub-goal index and one step counter per copy and
advances any subset of the copies with one NumPy fancy-indexing operation, by exactly the rule
of :meth:`hirlbench_panda.grid.GridMDP.step` (blocked moves stay put, a move into the obstacle
costs ``obstacle_penalty`` on top of ``step_reward``, entering the current target advances to the
next one, entering the last terminates, ``truncated`` on the ``max_episode_steps``-th action).
:meth:`BatchGridEnv.view` gives a light per-copy object with the single-env task API the
teachers use (``state_key``, ``distance_to_goal()``, ``expert_action()``, ...), so a teacher
without a batched decision runs per session unchanged (the built-in ones decide for all copies
in one call from the grid's tables: ``docs/engine.md``).

``hirlbench tasks check`` replays the
same action sequences on the batch and on the single envs and counts the differences
(:func:`compare_with_single_env`).
"""

from __future__ import annotations

from operator import attrgetter
from typing import Any

import numpy as np

from hirlbench_panda.grid import INTO_OBSTACLE, MOVED, N_ACTIONS, OUT_OF_BOUNDS, GridGeometry, GridMDP, mdp_for


class BatchGridEnv:
    """``n`` independent copies of task ``task``'s grid MDP (the kinematic backend, vectorised).

    State per copy: ``cell`` (cell number, see :class:`~hirlbench_panda.grid.GridMDP`),
    ``subgoal`` (index of the current target) and ``steps`` (actions in the episode). There is
    no randomness: every reset returns to the task's start cell and first target.
    """

    backend = "kinematic"

    def __init__(self, task: str | GridGeometry | GridMDP, n: int) -> None:
        if int(n) != n or n < 0:
            raise ValueError(f"n must be an int >= 0, got {n!r}")
        self.mdp: GridMDP = task if isinstance(task, GridMDP) else mdp_for(task)
        mdp = self.mdp
        geo = mdp.geometry
        self.n = int(n)
        self.task_name: str = geo.task
        self.task_version: int = geo.version
        self.seconds_per_step: float = geo.seconds_per_step
        self.max_episode_steps: int = geo.max_episode_steps
        self.session_time_limit: float = geo.session_time_limit
        self.n_cells: int = mdp.n_cells
        self.n_subgoals: int = mdp.n_subgoals
        self.n_states: int = mdp.n_cells * mdp.n_subgoals
        # flat lookup tables: index [cell * 6 + action], [subgoal * n_cells + cell]
        self._next = np.ascontiguousarray(mdp.next_cell, dtype=np.int64).ravel()
        self._kind = np.ascontiguousarray(mdp.move_kind, dtype=np.int64).ravel()
        self._reward_of_kind = np.array(
            [
                geo.step_reward if k != INTO_OBSTACLE else geo.step_reward + geo.obstacle_penalty
                for k in (MOVED, OUT_OF_BOUNDS, INTO_OBSTACLE)
            ],
            dtype=np.float64,
        )
        self._targets = np.asarray(mdp.targets, dtype=np.int64)
        self._last_subgoal = mdp.n_subgoals - 1
        #: distance (m) to the current target by state number (cell + subgoal * n_cells)
        self.distance_by_state = np.ascontiguousarray(mdp.distance_m, dtype=np.float64).ravel()
        self._value = np.ascontiguousarray(mdp.value, dtype=np.int64).ravel()
        optimal = np.zeros((mdp.n_subgoals, mdp.n_cells, N_ACTIONS), dtype=bool)
        expert = np.full((mdp.n_subgoals, mdp.n_cells), -1, dtype=np.int64)
        for g in range(mdp.n_subgoals):
            for c in range(mdp.n_cells):
                acts = mdp.optimal[g][c]
                optimal[g, c, list(acts)] = True
                if mdp.expert[g][c] is not None:
                    expert[g, c] = mdp.expert[g][c]
        self._optimal = optimal.reshape(self.n_states, N_ACTIONS)
        self._expert = expert.ravel()
        self._target_centres = mdp.centres[mdp.targets].astype(np.float32)
        self.state_keys: list[str] = [k for row in mdp.state_keys for k in row]  #: by state index
        self.state_index_of: dict[str, int] = {k: i for i, k in enumerate(self.state_keys)}
        self.cell = np.full(self.n, mdp.start, dtype=np.int64)
        self.subgoal = np.zeros(self.n, dtype=np.int64)
        self.steps = np.zeros(self.n, dtype=np.int64)
        self._views: list[BatchEnvView] | None = None

    # --- vectorised API -------------------------------------------------------------------
    def _index(self, mask: np.ndarray | None) -> np.ndarray:
        if mask is None:
            return np.arange(self.n)
        mask = np.asarray(mask)
        if mask.dtype == bool:
            if mask.shape != (self.n,):
                raise ValueError(f"mask must have shape ({self.n},), got {mask.shape}")
            return np.flatnonzero(mask)
        return mask.astype(np.int64, copy=False)

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Back to the start cell and first target: every copy, or those in ``mask`` (bool or indices)."""
        self.reset_index(self._index(mask))

    def reset_index(self, idx: np.ndarray, seed_offsets: np.ndarray | None = None) -> None:
        """:meth:`reset` for the copies ``idx`` (int array); the grid has no randomness, so
        ``seed_offsets`` (the session engine's per-episode reset seeds) change nothing."""
        self.cell[idx] = self.mdp.start
        self.subgoal[idx] = 0
        self.steps[idx] = 0

    def step(
        self, actions: np.ndarray, mask: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """Advance every copy (or those in ``mask``) by one move; ``actions`` has shape (n,).

        Returns (rewards, terminated, truncated, info), arrays of shape (n,); copies outside
        ``mask`` are not moved and report reward 0, ``False``. Info: ``blocked``,
        ``physically_blocked`` (always False: no physics), ``subgoal_reached``, ``move_kind``,
        ``cell`` (cell numbers) and ``subgoal`` after the move.
        """
        actions = np.asarray(actions)
        if actions.shape != (self.n,):
            raise ValueError(f"actions must have shape ({self.n},), got {actions.shape}")
        idx = self._index(mask)
        acts = actions[idx].astype(np.int64, copy=False)
        if acts.size and (acts.min() < 0 or acts.max() >= N_ACTIONS):
            raise ValueError(f"actions must be ints in 0..{N_ACTIONS - 1}")
        r, term, trunc, kind, reached = self.step_index(idx, acts)
        rewards = np.zeros(self.n)
        terminated = np.zeros(self.n, dtype=bool)
        truncated = np.zeros(self.n, dtype=bool)
        blocked = np.zeros(self.n, dtype=bool)
        sub_reached = np.zeros(self.n, dtype=bool)
        move_kind = np.zeros(self.n, dtype=np.int64)
        rewards[idx], terminated[idx], truncated[idx] = r, term, trunc
        blocked[idx], sub_reached[idx], move_kind[idx] = kind != MOVED, reached, kind
        info = {
            "blocked": blocked,
            "physically_blocked": np.zeros(self.n, dtype=bool),
            "subgoal_reached": sub_reached,
            "move_kind": move_kind,
            "cell": self.cell.copy(),
            "subgoal": self.subgoal.copy(),
        }
        return rewards, terminated, truncated, info

    def step_index(
        self, idx: np.ndarray, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The hot path: move copies ``idx`` by ``actions`` (same length, unchecked).

        Returns (rewards, terminated, truncated, move kinds, subgoal reached) for those copies.
        """
        cell = self.cell[idx]
        sub = self.subgoal[idx]
        flat = cell * N_ACTIONS + actions
        kind = self._kind[flat]
        nxt = self._next[flat]  # the cell itself when blocked
        reward = self._reward_of_kind[kind]
        reached = (kind == MOVED) & (nxt == self._targets[sub])
        last = sub == self._last_subgoal
        terminated = reached & last
        steps = self.steps[idx] + 1
        self.cell[idx] = nxt
        self.subgoal[idx] = sub + (reached & ~last)
        self.steps[idx] = steps
        truncated = ~terminated & (steps >= self.max_episode_steps)
        return reward, terminated, truncated, kind, reached

    @property
    def state_index(self) -> np.ndarray:
        """State numbers ``cell + subgoal * n_cells`` (n,); ``state_keys[i]`` is the key of state i."""
        return self.cell + self.subgoal * self.n_cells

    def state_ids(self, idx: np.ndarray) -> np.ndarray:
        """State numbers of the copies ``idx``."""
        return self.cell[idx] + self.subgoal[idx] * self.n_cells

    def optimal_mask_of(self, idx: np.ndarray) -> np.ndarray:
        """(len(idx), 6) booleans: the moves on some shortest path from the copies ``idx``."""
        return self._optimal[self.cell[idx] + self.subgoal[idx] * self.n_cells]

    def distance_to_goal(self, idx: np.ndarray | None = None) -> np.ndarray:
        """Euclidean distance (m) from each copy's cell centre to its current target."""
        if idx is None:
            return self.distance_by_state[self.state_index]
        return self.distance_by_state[self.cell[idx] + self.subgoal[idx] * self.n_cells]

    def optimal_mask(self) -> np.ndarray:
        """(n, 6) booleans: the moves on some shortest path from each copy's state."""
        return self._optimal[self.state_index]

    def expert_actions(self) -> np.ndarray:
        """(n,) the expert move of each copy (lowest optimal action index), -1 at the goal."""
        return self._expert[self.state_index]

    def shortest_path_length(self) -> np.ndarray:
        """(n,) moves left on a shortest path from each copy's state."""
        return self._value[self.state_index]

    def optimal_path_length(self) -> int:
        """Moves on a shortest path from the start state."""
        return self.mdp.optimal_path_length

    def expert_path(self, i: int, n: int | None = None) -> list[int]:
        """The expert's moves from copy ``i``'s state to the goal (at most ``n``)."""
        return self.mdp.expert_path(int(self.cell[i]), int(self.subgoal[i]), n)

    # --- the expert's model of every state (the batched form of ``action_outcomes()``) ----
    @property
    def expert_model_key(self) -> GridGeometry:
        """Equal for batch envs whose per-state expert tables are equal (the geometry): teachers share them."""
        return self.mdp.geometry

    def action_outcomes_by_state(self) -> list[tuple[list[float], list[int]]]:
        """Per state number (``state_ids``): the single env's ``action_outcomes()`` there."""
        mdp, n_c = self.mdp, self.n_cells
        return [mdp.action_outcomes(s % n_c, s // n_c) for s in range(self.n_states)]

    def shortest_path_length_by_state(self) -> np.ndarray:
        """(n_states,) moves left on a shortest path from every state."""
        return self._value.copy()

    def expert_path_by_state(self) -> list[list[int]]:
        """Per state number: the single env's ``expert_path()`` from there (to the goal)."""
        mdp, n_c = self.mdp, self.n_cells
        return [mdp.expert_path(s % n_c, s // n_c) for s in range(self.n_states)]

    def observations(self) -> np.ndarray:
        """(n, 7) float32, as :class:`~hirlbench_panda.envs.GridEnv`'s observation."""
        obs = np.empty((self.n, 7), dtype=np.float32)
        obs[:, :3] = self.mdp.centres[self.cell]
        obs[:, 3:6] = self._target_centres[self.subgoal]
        obs[:, 6] = self.subgoal
        return obs

    def geometry(self) -> dict[str, Any]:
        """The task's fixed geometry (JSON-able), as :meth:`GridEnv.geometry`."""
        return {**self.mdp.geometry.as_dict(), "optimal_path_length": self.mdp.optimal_path_length}

    # --- per-copy views -------------------------------------------------------------------
    def view(self, i: int) -> "BatchEnvView":
        """The single-env task API of copy ``i`` (reads the batch's arrays live)."""
        if self._views is None:
            self._views = [BatchEnvView(self, j) for j in range(self.n)]
        return self._views[i]


class BatchEnvView:
    """One copy of a :class:`BatchGridEnv` seen through the single-env task API.

    Implements what teachers call: ``state_key``, ``cell``, ``subgoal``, ``distance_to_goal()``,
    ``expert_action()``, ``optimal_actions()``, ``expert_path(n)``, ``shortest_path_length()``,
    ``optimal_path_length()``, ``geometry()`` and the constants ``seconds_per_step``,
    ``max_episode_steps``, ``session_time_limit``. It exposes ``mdp`` like
    :class:`~hirlbench_panda.envs.GridEnv`, so teachers that plan on the grid find it. It cannot
    ``step`` or ``reset``: the session loop moves all copies at once.
    """

    __slots__ = ("batch", "i", "mdp")

    def __init__(self, batch: BatchGridEnv, i: int) -> None:
        self.batch = batch
        self.i = int(i)
        self.mdp = batch.mdp

    backend = "kinematic"

    @property
    def unwrapped(self) -> "BatchEnvView":
        return self

    # the batch's constants, the same for every copy
    task_name = property(attrgetter("batch.task_name"))
    task_version = property(attrgetter("batch.task_version"))
    seconds_per_step = property(attrgetter("batch.seconds_per_step"))
    max_episode_steps = property(attrgetter("batch.max_episode_steps"))
    session_time_limit = property(attrgetter("batch.session_time_limit"))

    def _cs(self) -> tuple[int, int]:
        return int(self.batch.cell[self.i]), int(self.batch.subgoal[self.i])

    @property
    def state_key(self) -> str:
        c, g = self._cs()
        return self.mdp.state_keys[g][c]

    @property
    def cell(self) -> tuple[int, int, int]:
        return self.mdp.cells[int(self.batch.cell[self.i])]

    @property
    def subgoal(self) -> int:
        return int(self.batch.subgoal[self.i])

    def distance_to_goal(self) -> float:
        c, g = self._cs()
        return self.mdp.distance_list[g][c]

    def expert_action(self) -> int | None:
        c, g = self._cs()
        return self.mdp.expert[g][c]

    def optimal_actions(self) -> list[int]:
        c, g = self._cs()
        return list(self.mdp.optimal[g][c])

    def expert_path(self, max_len: int | None = None) -> list[int]:
        c, g = self._cs()
        return self.mdp.expert_path(c, g, max_len)

    def shortest_path_length(self) -> int:
        c, g = self._cs()
        return self.mdp.value_list[g][c]

    def action_outcomes(self) -> tuple[list[float], list[int]]:
        c, g = self._cs()
        return self.mdp.action_outcomes(c, g)

    def optimal_path_length(self) -> int:
        return self.mdp.optimal_path_length

    def geometry(self) -> dict[str, Any]:
        return self.batch.geometry()

    def __repr__(self) -> str:
        return f"BatchEnvView({self.batch.task_name!r}, copy {self.i}, state {self.state_key!r})"


# --- equivalence with the single envs ------------------------------------------------------


def expert_biased_actions(
    task: str, n_copies: int, moves: int, seed: int = 0, p_random: float | np.ndarray | None = None
) -> np.ndarray:
    """(n_copies, moves) action sequences: the expert move with prob. ``1 - p_random``, else uniform.

    Generated on a :class:`BatchGridEnv` (reset after every episode end), so that the
    sequences reach sub-goals and goals often; uniform actions alone almost never do. The
    default ``p_random`` runs from 0.3 (first copy) to 0.95 (last copy): goals and step-limit
    truncations both occur.
    """
    if p_random is None:
        p_random = np.linspace(0.3, 0.95, n_copies) if n_copies > 1 else 0.5
    rng = np.random.default_rng(seed)
    env = BatchGridEnv(task, n_copies)
    out = np.empty((n_copies, moves), dtype=np.int64)
    for t in range(moves):
        expert = env.expert_actions()
        rand = rng.integers(0, N_ACTIONS, size=n_copies)
        use_random = (rng.random(n_copies) < p_random) | (expert < 0)
        a = np.where(use_random, rand, expert)
        out[:, t] = a
        _, term, trunc, _ = env.step(a)
        env.reset(term | trunc)
    return out


def compare_with_single_env(
    task: str, backend: str = "kinematic", n_copies: int = 4, moves: int = 500, seed: int = 0, env: Any = None
) -> dict[str, Any]:
    """Play the same action sequences on a :class:`BatchGridEnv` and on the single env; count differences.

    Each copy's sequence is replayed on one single env of ``backend`` (``make_task``), reset
    after every episode end. A difference is any move where cell, sub-goal, reward,
    ``terminated`` or ``truncated`` disagree. Returns counts: ``differences``, the single env's
    ``physically_blocked`` moves (which the grid cannot model), and, to show every branch of the
    rule was exercised, ``goals``, ``truncations`` and ``blocked_by_grid`` moves.
    """
    from hirlbench_panda.backends import make_task

    actions = expert_biased_actions(task, n_copies, moves, seed)
    batch = BatchGridEnv(task, n_copies)
    single = env if env is not None else make_task(task, backend=backend)
    b_rec = np.empty((n_copies, moves, 5))
    s_rec = np.empty((n_copies, moves, 5))
    grid_blocked = 0
    for t in range(moves):
        r, term, trunc, info = batch.step(actions[:, t])
        b_rec[:, t] = np.column_stack([info["cell"], info["subgoal"], r, term, trunc])
        grid_blocked += int(info["blocked"].sum())
        batch.reset(term | trunc)
    physically_blocked = 0
    for i in range(n_copies):
        single.reset(seed=seed)
        for t in range(moves):
            _, r, term, trunc, info = single.step(int(actions[i, t]))
            physically_blocked += bool(info["physically_blocked"])
            s_rec[i, t] = (single.mdp.index_of(info["cell"]), info["subgoal"], r, term, trunc)
            if term or trunc:
                single.reset(seed=seed)
    if env is None:
        single.close()
    differ = np.any(b_rec != s_rec, axis=-1)
    return {
        "task": task,
        "backend": backend,
        "moves": int(n_copies * moves),
        "differences": int(differ.sum()),
        "physically_blocked": int(physically_blocked),
        "goals": int(b_rec[..., 3].sum()),
        "truncations": int(b_rec[..., 4].sum()),
        "blocked_by_grid": grid_blocked,
    }
