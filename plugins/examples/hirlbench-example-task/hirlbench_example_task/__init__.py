"""An example external hirlbench plugin: one grid task, ``two_shelves``, on both backends.

``hirlbench_panda.grid_task`` gives it the pybullet and kinematic backends, the batched kinematic
path, the expert interface the scripted teachers use and ``hirlbench tasks check``'s self-checks.
"""

from hirlbench import hookimpl
from hirlbench_panda import grid_task

TWO_SHELVES = grid_task(
    "two_shelves",
    start=(2, 0, 1),
    targets=[(-2, 2, 0), (-2, -2, 0)],  # the left shelf, then the right one
    obstacle=((0, -3, -2), (0, 3, -1)),  # a low wall across the table between start and shelves
    description="Example plugin: reach the left shelf, then the right one, over a low wall.",
    version=1,
)


@hookimpl
def register_tasks(register):
    """Register the task."""
    register(TWO_SHELVES)
