"""Every registered item keeps its contract (hirlbench.testing), and the checks catch breakage."""

from __future__ import annotations

import pytest

from hirlbench import Feedback, TeacherSpec
from hirlbench.testing import ContractError, check_metric, check_teacher, parametrize_with_checks


@parametrize_with_checks("teachers")
def test_registered_teachers_keep_the_contract(spec, check):
    check(spec)


@parametrize_with_checks("tasks")
def test_registered_tasks_keep_the_contract(spec, check):
    check(spec)


@parametrize_with_checks("learners")
def test_registered_learners_keep_the_contract(spec, check):
    check(spec)


@parametrize_with_checks("metrics")
def test_registered_metrics_keep_the_contract(spec, check):
    check(spec)


@parametrize_with_checks("datasets")
def test_registered_datasets_keep_the_contract(spec, check):
    check(spec)


class Says:
    def __init__(self, answer):
        self.answer = answer

    def reset(self, ctx):
        pass

    def decide(self, ctx):
        return self.answer


@pytest.mark.parametrize("answer, problem", [
    ("feedback", "decide returned 'feedback' (a str); expected None, Feedback or Demonstration"),
    (object.__new__(Feedback), "decide returned Feedback("),
])
def test_a_broken_teacher_fails_check_teacher_naming_the_problem(answer, problem):
    if isinstance(answer, Feedback):
        object.__setattr__(answer, "value", 5)  # forged past the dataclass's own check
    spec = TeacherSpec(name="broken", factory=lambda: Says(answer), family="scripted", description="broken on purpose")
    with pytest.raises(ContractError, match="teacher 'broken'") as info:
        check_teacher(spec)
    assert problem in str(info.value)


def test_a_teacher_drawing_from_global_randomness_is_caught():
    import random

    class Noisy(Says):
        def decide(self, ctx):
            return Feedback(1) if random.random() < 0.3 else None

    spec = TeacherSpec(name="noisy", factory=lambda: Noisy(None), family="scripted", description="uses random")
    with pytest.raises(ContractError, match="differ: draw randomness from session_context.rng"):
        check_teacher(spec)


def test_a_metric_returning_text_fails_check_metric():
    from hirlbench import MetricSpec

    spec = MetricSpec(name="texty", fn=lambda m: "high", kind="downstream", higher_is_better=True, description="x")
    with pytest.raises(ContractError, match="metric 'texty': returned 'high'"):
        check_metric(spec)


def test_the_example_plugins_own_test_passes():
    """The outside example teacher's test (plugins/examples/...) uses check_teacher and passes."""
    import subprocess
    import sys
    from pathlib import Path

    example = Path(__file__).resolve().parents[1] / "plugins/examples/hirlbench-example-teacher"
    out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(example / "tests")],
                         capture_output=True, text=True, timeout=300,
                         env={**__import__("os").environ, "PYTHONPATH": str(example)})
    assert out.returncode == 0, out.stdout + out.stderr
    assert "1 passed" in out.stdout
