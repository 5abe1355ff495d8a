"""The plugin's own test: hirlbench's task checker on both backends, and its self-checks."""

from hirlbench.plugin.registry import resolve
from hirlbench.testing import check_task
from hirlbench_example_task import TWO_SHELVES


def test_two_shelves_keeps_the_task_contract_on_both_backends():
    assert TWO_SHELVES.backends == ("pybullet", "kinematic")
    check_task(TWO_SHELVES)


def test_two_shelves_self_checks_pass():
    rows = resolve(TWO_SHELVES.check)(TWO_SHELVES.name, moves=300, seed=0)
    assert rows and all(r["ok"] for r in rows), rows
