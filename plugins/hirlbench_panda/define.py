"""Declare a grid task of your own: ``grid_task(...)`` returns a ready :class:`~hirlbench.TaskSpec`.

A plugin's ``register_tasks`` hook registers what it returns::

    from hirlbench import hookimpl
    from hirlbench_panda import grid_task

    MY_TASK = grid_task("two_shelves", start=(2, 0, 1), targets=[(-2, 2, 0), (-2, -2, 0)],
                        description="Reach the left shelf, then the right one.")

    @hookimpl
    def register_tasks(register):
        register(MY_TASK)

The task gets what the built-in tasks have, from the same code: both backends (``pybullet``:
panda-gym's arm, ``kinematic``: the grid alone), the batched kinematic path
(:class:`~hirlbench_panda.batch.BatchGridEnv`), the expert interface the scripted teachers use
(``action_outcomes()``, ``expert_path()``, ...), the self-checks of ``hirlbench tasks check`` and a
gymnasium id if you give one. Cells are integer offsets of ``cell_size`` (0.05 m) from the origin
(0, 0, 0.15) m inside the workspace ``lo``..``hi`` (default i, j in -3..3, k in -2..2); see
docs/tasks.md for the frame and the rules.
"""

from __future__ import annotations

from typing import Any, Iterable, Sequence

import gymnasium

from hirlbench import TaskSpec
from hirlbench_panda.backends import BACKENDS
from hirlbench_panda.grid import Cell, GridGeometry, mdp_for, register_geometry

FACTORY = "hirlbench_panda.backends:make_task"
BATCH_FACTORY = "hirlbench_panda.batch:BatchGridEnv"
CHECK = "hirlbench_panda.checks:check_task"


def _cell(what: str, name: str, value: Any) -> Cell:
    try:
        cell = tuple(value)
    except TypeError:
        cell = ()
    if len(cell) != 3 or any(isinstance(c, bool) or not isinstance(c, int) for c in cell):
        raise ValueError(f"grid task {name!r}: {what} must be a cell of three ints (i, j, k), got {value!r}")
    return cell  # type: ignore[return-value]


def grid_task(
    name: str,
    *,
    start: Sequence[int],
    targets: Iterable[Sequence[int]],
    description: str,
    version: int = 1,
    obstacle: tuple[Sequence[int], Sequence[int]] | None = None,
    obstacle_inset: float = 0.01,
    max_episode_steps: int | None = None,
    tags: Sequence[str] | None = None,
    gym_id: str | None = None,
    **geometry: Any,
) -> TaskSpec:
    """A grid task's spec: both backends, the batched path and the self-checks of the built-ins.

    name: snake_case task name (unique across plugins). start: the start cell ``(i, j, k)``.
    targets: the target cells, visited in this order (entering the last ends the episode).
    obstacle: ``(lo, hi)``, the inclusive corner cells of one box of obstacle cells (a move into
    it is blocked and costs -2); ``obstacle_inset`` thins the physical box of the pybullet
    backend on its x faces (metres; default 1 cm, as ``reach_obstacle``: without it the hand
    touches a wall from the free cells just in front of it). Run ``hirlbench tasks check NAME``
    to see that the arm lands where the grid says on your geometry. max_episode_steps: moves before truncation (default:
    five times the shortest path, at least 50). tags: snake_case features (default: ``obstacle``
    with an obstacle, ``multi_target`` with several targets). gym_id: also register the task with
    gymnasium (``gym.make(gym_id, backend="kinematic")``). Any other keyword is a
    :class:`~hirlbench_panda.grid.GridGeometry` field (``lo``, ``hi``, ``cell_size``, ``origin``,
    ``seconds_per_step``, ``session_time_limit``). Bump ``version`` whenever a number changes.

    Raises ``ValueError`` in one sentence naming the task when a cell is malformed, off the
    workspace, inside the obstacle, or a target cannot be reached.
    """
    start_cell = _cell("start", name, start)
    target_cells = tuple(_cell(f"target {i}", name, t) for i, t in enumerate(targets))
    if not target_cells:
        raise ValueError(f"grid task {name!r}: give at least one target cell")
    lo = hi = None
    if obstacle is not None:
        if len(obstacle) != 2:
            raise ValueError(f"grid task {name!r}: obstacle must be (lo cell, hi cell), got {obstacle!r}")
        lo, hi = _cell("obstacle lo", name, obstacle[0]), _cell("obstacle hi", name, obstacle[1])
        if any(a > b for a, b in zip(lo, hi)):
            raise ValueError(f"grid task {name!r}: obstacle lo {lo} must not exceed hi {hi} on any axis")
    unknown = set(geometry) - {"lo", "hi", "cell_size", "origin", "seconds_per_step", "session_time_limit"}
    if unknown:
        raise ValueError(f"grid task {name!r}: unknown geometry field(s) {', '.join(sorted(unknown))}")
    for key in ("lo", "hi"):
        if key in geometry:
            geometry[key] = _cell(key, name, geometry[key])
    probe = GridGeometry(task=name, version=version, start=start_cell, targets=target_cells, max_episode_steps=1,
                         obstacle_lo=lo, obstacle_hi=hi, obstacle_inset=obstacle_inset, **geometry)
    if max_episode_steps is None:
        max_episode_steps = max(50, 5 * mdp_for(probe).optimal_path_length)
    geo = register_geometry(GridGeometry(
        task=name, version=version, start=start_cell, targets=target_cells, max_episode_steps=int(max_episode_steps),
        obstacle_lo=lo, obstacle_hi=hi, obstacle_inset=obstacle_inset, **geometry))
    if tags is None:
        tags = tuple(t for t, on in (("obstacle", lo is not None), ("multi_target", len(target_cells) > 1)) if on)
    if gym_id is not None and gym_id not in gymnasium.registry:
        gymnasium.register(id=gym_id, entry_point=FACTORY, kwargs={"task": geo})
    return TaskSpec(
        name=name,
        factory=FACTORY,
        description=description,
        version=version,
        backends=BACKENDS,
        gym_id=gym_id,
        params={"task": geo},
        batch_factory=BATCH_FACTORY,
        batch_backends=("kinematic",),
        check=CHECK,
        tags=tuple(tags),
    )
