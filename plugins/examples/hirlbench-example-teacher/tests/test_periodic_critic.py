"""The plugin's own test: hirlbench's reusable contract check, as any plugin author would write it."""

from hirlbench.testing import check_teacher
from hirlbench_example_teacher import PERIODIC_CRITIC


def test_periodic_critic_keeps_the_teacher_contract():
    check_teacher(PERIODIC_CRITIC)
