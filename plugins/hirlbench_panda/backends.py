"""The task factory: one of the two backends of a grid task, by name.

``kinematic`` is :class:`~hirlbench_panda.envs.GridEnv` (the grid MDP, no physics);
``pybullet`` is :class:`~hirlbench_panda.pybullet_env.PandaGridEnv` (panda-gym's arm), imported
only when it is asked for, so the kinematic backend never loads PyBullet.
"""

from __future__ import annotations

from typing import Any

from hirlbench_panda.envs import GridEnv
from hirlbench_panda.grid import GridGeometry

#: the backends every grid task has, in the order ``TaskSpec.backends`` lists them
BACKENDS: tuple[str, ...] = ("pybullet", "kinematic")


def make_task(task: str | GridGeometry = "reach", backend: str = "pybullet", **kwargs: Any) -> GridEnv:
    """Build grid task ``task`` (a name or a :class:`GridGeometry`) on ``backend`` ("pybullet" or
    "kinematic"); the TaskSpec and gym factory of every grid task."""
    if backend == "kinematic":
        return GridEnv(task, **kwargs)
    if backend == "pybullet":
        from hirlbench_panda.pybullet_env import PandaGridEnv

        return PandaGridEnv(task, **kwargs)
    raise ValueError(f"unknown backend {backend!r}; choose one of: {', '.join(BACKENDS)}")
