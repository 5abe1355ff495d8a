"""The grid MDP behind every hirlbench task, in NumPy, shared by both backends.

A task is a bounded 3-D grid of end-effector cells (0.05 m each), six moves (+x, -x, +y, -y,
+z, -z), a fixed start cell, one or more targets visited in order and optionally a box of
obstacle cells. :class:`GridGeometry` fixes those numbers per task version;
:class:`GridMDP` derives from it everything the environments look up on the hot path
(neighbour table, blocking rule, shortest-path distances, expert moves, state keys), so the
kinematic and the PyBullet backend cannot disagree about the MDP.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from hirlbench.sim.teaching import N_ACTIONS

Cell = tuple[int, int, int]

#: Action index -> unit move in cells (0:+x, 1:-x, 2:+y, 3:-y, 4:+z, 5:-z).
MOVES: np.ndarray = np.array(
    [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.int64
)
ACTION_NAMES: tuple[str, ...] = ("+x", "-x", "+y", "-y", "+z", "-z")
assert len(MOVES) == len(ACTION_NAMES) == N_ACTIONS  # the contract's six moves

#: Outcome of a move by the grid rule.
MOVED, OUT_OF_BOUNDS, INTO_OBSTACLE = 0, 1, 2


@dataclass(frozen=True)
class GridGeometry:
    """Everything that defines one task version; recorded with every result.

    Cells are integer offsets from ``origin`` (metres): the centre of cell (i, j, k) is
    ``origin + cell_size * (i, j, k)``. ``lo``/``hi`` are the inclusive cell bounds of the
    workspace; ``obstacle_lo``/``obstacle_hi`` the inclusive cell bounds of the obstacle box
    (``None``: no obstacle). ``obstacle_inset`` shrinks the physical box of the PyBullet
    backend on its x faces (metres) so that the arm fits in the free cells next to it; the grid
    always treats whole cells as obstacle.
    """

    task: str
    version: int
    start: Cell
    targets: tuple[Cell, ...]
    max_episode_steps: int
    obstacle_lo: Cell | None = None
    obstacle_hi: Cell | None = None
    obstacle_inset: float = 0.0
    cell_size: float = 0.05
    origin: tuple[float, float, float] = (0.0, 0.0, 0.15)
    lo: Cell = (-3, -3, -2)
    hi: Cell = (3, 3, 2)
    step_reward: float = -1.0
    obstacle_penalty: float = -1.0  #: added to step_reward when a move runs into the obstacle
    seconds_per_step: float = 1.0
    session_time_limit: float = 600.0

    def __post_init__(self) -> None:
        if not self.targets:
            raise ValueError(f"grid task {self.task!r}: give at least one target cell")
        for what, cell in [("start", self.start), ("lo", self.lo), ("hi", self.hi), *[("target", t) for t in self.targets],
                           *([("obstacle_lo", self.obstacle_lo), ("obstacle_hi", self.obstacle_hi)]
                             if self.obstacle_lo is not None or self.obstacle_hi is not None else [])]:
            if cell is None or len(cell) != 3 or any(isinstance(c, bool) or int(c) != c for c in cell):
                raise ValueError(f"grid task {self.task!r}: {what} must be a cell of three ints, got {cell!r}")
        if int(self.max_episode_steps) != self.max_episode_steps or self.max_episode_steps < 1:
            raise ValueError(f"grid task {self.task!r}: max_episode_steps must be an int >= 1, got {self.max_episode_steps!r}")

    def centre(self, cell: Cell | np.ndarray) -> np.ndarray:
        """Centre of ``cell`` in metres."""
        return np.asarray(self.origin) + self.cell_size * np.asarray(cell, dtype=float)

    def in_bounds(self, cell: Cell) -> bool:
        return all(l <= c <= h for c, l, h in zip(cell, self.lo, self.hi))

    def is_obstacle(self, cell: Cell) -> bool:
        if self.obstacle_lo is None or self.obstacle_hi is None:
            return False
        return all(l <= c <= h for c, l, h in zip(cell, self.obstacle_lo, self.obstacle_hi))

    def obstacle_box(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The obstacle cells' outer faces in metres, as (low corner, high corner)."""
        if self.obstacle_lo is None or self.obstacle_hi is None:
            return None
        half = self.cell_size / 2
        return self.centre(self.obstacle_lo) - half, self.centre(self.obstacle_hi) + half

    def physical_obstacle_box(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The PyBullet box: the obstacle cells, inset on the x faces, standing on the table."""
        box = self.obstacle_box()
        if box is None:
            return None
        low, high = box[0].copy(), box[1].copy()
        low[0] += self.obstacle_inset
        high[0] -= self.obstacle_inset
        low[2] = 0.0  # the table top: the box stands on it rather than floating
        return low, high

    def as_dict(self) -> dict[str, Any]:
        """JSON-able description, in cells and in metres."""

        def m(v: np.ndarray) -> list[float]:
            return [round(float(x), 6) for x in v]

        obstacle = None
        if self.obstacle_lo is not None:
            box, phys = self.obstacle_box(), self.physical_obstacle_box()
            assert box is not None and phys is not None
            obstacle = {
                "lo": list(self.obstacle_lo),
                "hi": list(self.obstacle_hi),
                "box_m": {"lo": m(box[0]), "hi": m(box[1])},
                "physical_box_m": {"lo": m(phys[0]), "hi": m(phys[1])},
                "inset_m": self.obstacle_inset,
            }
        return {
            "task": self.task,
            "version": self.version,
            "cell_size": self.cell_size,
            "origin": list(self.origin),
            "bounds": {"lo": list(self.lo), "hi": list(self.hi)},
            "centre_bounds_m": {"lo": m(self.centre(self.lo)), "hi": m(self.centre(self.hi))},
            "shape": [h - l + 1 for l, h in zip(self.lo, self.hi)],
            "start": list(self.start),
            "start_m": m(self.centre(self.start)),
            "targets": [list(t) for t in self.targets],
            "targets_m": [m(self.centre(t)) for t in self.targets],
            "obstacle": obstacle,
            "actions": list(ACTION_NAMES),
            "step_reward": self.step_reward,
            "obstacle_penalty": self.obstacle_penalty,
            "max_episode_steps": self.max_episode_steps,
            "seconds_per_step": self.seconds_per_step,
            "session_time_limit": self.session_time_limit,
        }


#: The built-in task geometries (version 1). Changing any number here is a new task version.
GEOMETRIES: dict[str, GridGeometry] = {
    "reach": GridGeometry(
        task="reach",
        version=1,
        start=(1, 0, 1),
        targets=((-2, 3, -1),),
        max_episode_steps=50,
    ),
    "reach_obstacle": GridGeometry(
        task="reach_obstacle",
        version=1,
        start=(2, 0, -2),
        targets=((-3, 0, -2),),
        # a wall 2 cells deep and 2 high across the whole workspace width, standing on the
        # table between start and target: the only way is over it
        obstacle_lo=(-1, -3, -2),
        obstacle_hi=(0, 3, -1),
        obstacle_inset=0.01,
        max_episode_steps=60,
    ),
    "sequential": GridGeometry(
        task="sequential",
        version=1,
        start=(1, 0, 1),
        targets=((-2, -2, 0), (-1, 2, -1)),
        max_episode_steps=80,
    ),
}


#: Every geometry by task name: the built-ins, then those :func:`register_geometry` adds
#: (``hirlbench_panda.grid_task`` calls it for a plugin's task).
_REGISTERED: dict[str, GridGeometry] = dict(GEOMETRIES)


def register_geometry(geometry: GridGeometry) -> GridGeometry:
    """Make ``geometry`` known by its task name (for ``make_task(name)``, ``gym.make`` and the checks).

    The geometry is validated first (start and targets inside the workspace, off the obstacle,
    every target reachable); a name already taken by a different geometry is refused, the same
    one again is a no-op (a plugin module imported twice).
    """
    if not isinstance(geometry, GridGeometry):
        raise TypeError(f"expected a GridGeometry, got {type(geometry).__name__}")
    known = _REGISTERED.get(geometry.task)
    if known is not None and known != geometry:
        raise ValueError(f"grid task {geometry.task!r} is already defined with another geometry "
                         f"(version {known.version}); pick another name")
    mdp_for(geometry)  # validates: raises ValueError naming the task and the bad cell
    _REGISTERED[geometry.task] = geometry
    return geometry


def get_geometry(task: "str | GridGeometry") -> GridGeometry:
    """The geometry of grid task ``task`` (a name: a built-in or registered one; or the geometry itself)."""
    if isinstance(task, GridGeometry):
        return task
    try:
        return _REGISTERED[task]
    except KeyError:
        raise KeyError(f"unknown grid task {task!r}; known: {', '.join(_REGISTERED)}") from None


class GridMDP:
    """Lookup tables of one geometry: cells, moves, BFS distances, expert moves, state keys.

    Cells are numbered 0..n_cells-1 (C order over the workspace box). ``next_cell[c, a]`` is
    where action ``a`` leads from cell ``c`` (``c`` itself when blocked) and
    ``move_kind[c, a]`` is MOVED, OUT_OF_BOUNDS or INTO_OBSTACLE. ``dist[g, c]`` is the number of
    moves from ``c`` to target ``g`` (-1 where unreachable); the moves left from state (c, g) are
    ``dist[g, c] + cost_after[g]`` (the remaining targets are then visited target to target).
    The arrays serve vectorised use; the Python lists (``*_list``) serve the one-env hot path.
    """

    def __init__(self, geometry: GridGeometry) -> None:
        g = geometry
        self.geometry = g
        lo, hi = np.array(g.lo), np.array(g.hi)
        self.shape = tuple(int(x) for x in hi - lo + 1)
        axes = [np.arange(l, h + 1) for l, h in zip(lo, hi)]
        self.coords = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        self.n_cells = len(self.coords)
        self.centres = np.asarray(g.origin) + g.cell_size * self.coords
        self.obstacle = np.array([g.is_obstacle(tuple(c)) for c in self.coords.tolist()])
        self.n_subgoals = len(g.targets)

        dest = self.coords[:, None, :] + MOVES[None, :, :]
        inside = np.all((dest >= lo) & (dest <= hi), axis=-1)
        dest_idx = np.where(inside, self.index_of(np.clip(dest, lo, hi)), -1)
        into_obstacle = inside & self.obstacle[np.maximum(dest_idx, 0)]
        kind = np.where(~inside, OUT_OF_BOUNDS, np.where(into_obstacle, INTO_OBSTACLE, MOVED))
        self.move_kind = kind.astype(np.int8)
        self.next_cell = np.where(self.move_kind == MOVED, dest_idx, np.arange(self.n_cells)[:, None])

        self.start = int(self.index_of(g.start))
        self.targets = [int(self.index_of(t)) for t in g.targets]
        for name, cell in [("start", g.start), *[("target", t) for t in g.targets]]:
            if not g.in_bounds(cell) or g.is_obstacle(cell):
                raise ValueError(f"{g.task}: {name} cell {cell} is off the workspace or in the obstacle")
        self.dist = np.stack([self._bfs(t) for t in self.targets])
        legs = [int(self.dist[h, self.targets[h - 1]]) for h in range(1, self.n_subgoals)]
        if min([int(self.dist[0, self.start]), *legs]) < 0:
            raise ValueError(f"{g.task}: a target cannot be reached")
        self.cost_after = np.array([sum(legs[h:]) for h in range(self.n_subgoals)])
        self.value = self.dist + self.cost_after[:, None]  # moves left from (cell, subgoal)
        self.value[self.dist < 0] = -1
        self.optimal_path_length = int(self.value[0, self.start])

        # the moves on a shortest path: legal and one step closer to the current target
        closer = (self.move_kind[None] == MOVED) & (
            self.dist[:, self.next_cell] == self.dist[:, :, None] - 1
        )
        self.optimal = [
            [tuple(np.flatnonzero(row).tolist()) for row in closer[s]] for s in range(self.n_subgoals)
        ]
        self.expert = [[(acts[0] if acts else None) for acts in row] for row in self.optimal]

        to_target = self.centres[None, :, :] - self.centres[self.targets][:, None, :]
        self.distance_m = np.linalg.norm(to_target, axis=-1)  # (subgoal, cell) -> metres
        cell_keys = [",".join(str(x) for x in c) for c in self.coords.tolist()]
        if self.n_subgoals == 1:
            self.state_keys = [cell_keys]
        else:
            self.state_keys = [[f"{k}|{s}" for k in cell_keys] for s in range(self.n_subgoals)]

        # plain-Python copies: indexing lists of ints is several times faster than NumPy scalars
        self.next_cell_list = self.next_cell.tolist()
        self.move_kind_list = self.move_kind.tolist()
        self.value_list = self.value.tolist()
        self.distance_list = self.distance_m.tolist()
        self.cells = [tuple(c) for c in self.coords.tolist()]

    def index_of(self, cell: Cell | np.ndarray) -> np.ndarray | int:
        """Cell number(s) of grid coordinates (no bounds check)."""
        rel = np.asarray(cell) - np.asarray(self.geometry.lo)
        return np.ravel_multi_index(np.moveaxis(rel, -1, 0), self.shape)

    def _bfs(self, target: int) -> np.ndarray:
        """Moves from every cell to ``target`` over free cells (moves are reversible)."""
        dist = np.full(self.n_cells, -1, dtype=np.int64)
        dist[target] = 0
        queue = deque([target])
        while queue:
            c = queue.popleft()
            for a in range(N_ACTIONS):
                if self.move_kind[c, a] == MOVED:
                    n = int(self.next_cell[c, a])
                    if dist[n] < 0:
                        dist[n] = dist[c] + 1
                        queue.append(n)
        return dist

    def step(self, cell: int, subgoal: int, action: int) -> tuple[int, int, float, int, bool, bool]:
        """One move by the grid rule.

        Returns (next cell, next subgoal, reward, move kind, subgoal reached, terminated). A
        blocked move leaves the cell unchanged; running into the obstacle also costs
        ``obstacle_penalty``. Reaching the current target advances to the next one; reaching
        the last terminates.
        """
        kind = self.move_kind_list[cell][action]
        g = self.geometry
        if kind != MOVED:
            reward = g.step_reward + (g.obstacle_penalty if kind == INTO_OBSTACLE else 0.0)
            return cell, subgoal, reward, kind, False, False
        nxt = self.next_cell_list[cell][action]
        if nxt != self.targets[subgoal]:
            return nxt, subgoal, g.step_reward, kind, False, False
        last = subgoal == self.n_subgoals - 1
        return nxt, subgoal if last else subgoal + 1, g.step_reward, kind, True, last

    def action_outcomes(self, cell: int, subgoal: int) -> tuple[list[float], list[int]]:
        """Per action from (cell, subgoal): the reward and the moves left afterwards (0 at the goal).

        The expert's model of one step (the task contract's ``action_outcomes()``), remembered per state.
        """
        cache = self.__dict__.setdefault("_outcomes", {})
        key = (cell, subgoal)
        out = cache.get(key)
        if out is None:
            rewards, lengths = [], []
            for a in range(N_ACTIONS):
                c2, g2, r, _kind, _reached, terminated = self.step(cell, subgoal, a)
                rewards.append(float(r))
                lengths.append(0 if terminated else int(self.value_list[g2][c2]))
            out = cache[key] = (rewards, lengths)
        return list(out[0]), list(out[1])

    def expert_path(self, cell: int, subgoal: int, max_len: int | None = None) -> list[int]:
        """The expert's moves (lowest optimal action index first) from (cell, subgoal) to the end."""
        path: list[int] = []
        limit = self.value_list[subgoal][cell] if max_len is None else max_len
        while len(path) < limit:
            a = self.expert[subgoal][cell]
            if a is None:
                break
            path.append(a)
            cell, subgoal, _, _, _, done = self.step(cell, subgoal, a)
            if done:
                break
        return path


def mdp_for(task: "str | GridGeometry") -> GridMDP:
    """The (immutable, shared) MDP tables of grid task ``task`` (a name or a :class:`GridGeometry`)."""
    return _mdp_of(get_geometry(task))


@lru_cache(maxsize=None)
def _mdp_of(geometry: GridGeometry) -> GridMDP:
    return GridMDP(geometry)
