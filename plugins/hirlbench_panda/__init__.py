"""hirlbench's built-in tasks: reach, reach_obstacle and sequential on a Panda end-effector grid.

Registers the three tasks with hirlbench (``register_tasks`` hook) and with gymnasium
(``gym.make("hirlbench/Reach-v1")``, ``backend="kinematic"`` for the physics-free backend).
A plugin declares a grid task of its own with :func:`grid_task` (the same backends, batched
path and self-checks; docs/plugin-hooks.md "Writing a task").
Importing this package loads NumPy and gymnasium only; PyBullet waits for a pybullet env.
"""

from __future__ import annotations

import gymnasium

from hirlbench import TaskSpec, hookimpl
from hirlbench_panda.backends import BACKENDS
from hirlbench_panda.define import grid_task
from hirlbench_panda.grid import GEOMETRIES, GridGeometry

__all__ = ["BACKENDS", "GEOMETRIES", "GridGeometry", "TASKS", "grid_task", "register_tasks"]

FACTORY = "hirlbench_panda.backends:make_task"

#: name -> (gymnasium id, one-line description, tags)
TASKS: dict[str, tuple[str, str, tuple[str, ...]]] = {
    "reach": (
        "hirlbench/Reach-v1",
        "Reach one fixed target with the Panda end effector on a 7x7x5 grid of 5 cm cells.",
        (),
    ),
    "reach_obstacle": (
        "hirlbench/ReachObstacle-v1",
        "Reach a target behind a wall on the table: bumping into it is blocked and costs -2.",
        ("obstacle",),
    ),
    "sequential": (
        "hirlbench/Sequential-v1",
        "Reach target A, then target B; the state includes which target is next.",
        ("multi_target",),
    ),
}


@hookimpl
def register_tasks(register):
    """Register the three Panda grid tasks."""
    for name, (gym_id, description, tags) in TASKS.items():
        register(
            TaskSpec(
                name=name,
                factory=FACTORY,
                description=description,
                version=GEOMETRIES[name].version,
                backends=BACKENDS,
                gym_id=gym_id,
                params={"task": name},
                batch_factory="hirlbench_panda.batch:BatchGridEnv",
                batch_backends=("kinematic",),
                check="hirlbench_panda.checks:check_task",
                tags=tags,
            )
        )


def _register_with_gymnasium() -> None:
    for name, (gym_id, *_) in TASKS.items():
        if gym_id not in gymnasium.registry:  # importing twice (or reloading) must not warn
            # no max_episode_steps here: the env truncates itself, TimeLimit would only repeat it
            gymnasium.register(id=gym_id, entry_point=FACTORY, kwargs={"task": name})


_register_with_gymnasium()
