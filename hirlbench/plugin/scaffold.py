"""``hirlbench new KIND NAME --out DIR``: a pip-installable plugin package that passes its own test.

:func:`write_scaffold` writes, for a teacher, learner, task or metric called ``NAME``:

- ``pyproject.toml`` with the one entry point in the group ``hirlbench`` (``NAME = "NAME"``);
- ``NAME/__init__.py``: a docstring'd, working skeleton and its ``register_*`` hook;
- ``tests/test_NAME.py``: the checker of its kind from ``hirlbench.testing``;
- ``README.md``: how to install, test, check and run it.

The files are written into a fresh temporary folder beside ``DIR`` and moved into place at the
end, so a refused or failed scaffold leaves nothing behind.
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from pathlib import Path

from hirlbench.errors import HirlbenchError

KINDS: tuple[str, ...] = ("teacher", "learner", "task", "metric")
_NAME = re.compile(r"^[a-z][a-z0-9_]*$")


class ScaffoldError(HirlbenchError):
    """``hirlbench new`` was given a bad name or an output folder it must not write into."""


_PYPROJECT = '''[build-system]
requires = ["setuptools>=69"]
build-backend = "setuptools.build_meta"

[project]
name = "{dist}"
version = "0.1.0"
description = "A hirlbench {kind} plugin: {name}"
requires-python = ">=3.11"
dependencies = ["hirlbench"]

[project.optional-dependencies]
test = ["pytest"]

# This one line is what makes hirlbench find the plugin.
[project.entry-points.hirlbench]
{name} = "{name}"

[tool.setuptools]
packages = ["{name}"]
'''

_TEACHER = '''"""{name}: a scripted hirlbench teacher (docs/plugin-hooks.md, "register_teachers").

Every step the session engine asks the teacher ``decide(step_context)`` and the teacher answers
None (no intervention), ``Feedback(+1 | -1)`` on the learner's chosen move, or
``Demonstration([moves])`` (the teacher takes over for those moves). Edit ``decide``.
"""

from __future__ import annotations

from hirlbench import Demonstration, Feedback, SessionContext, StepContext, TeacherSpec, hookimpl


class Teacher:
    """Judges the learner's move every ``every``-th step: "good" on a shortest path, else shows the
    expert's next ``demo_length`` moves (while the budgets last)."""

    def __init__(self, every: int = 3, demo_length: int = 2) -> None:
        self.every = every
        self.demo_length = demo_length

    def reset(self, session_context: SessionContext) -> None:
        """A session starts; draw any randomness from ``session_context.rng`` only."""
        self.rng = session_context.rng
        self.steps = 0

    def decide(self, step_context: StepContext):
        """None, Feedback(+1 | -1) or Demonstration(moves) for this step."""
        self.steps += 1
        if self.steps % self.every:
            return None
        env = step_context.env  # the task API: optimal_actions(), expert_path(n), ...
        if step_context.learner_action in env.optimal_actions():
            return Feedback(+1) if step_context.feedback_budget_left > 0 else None
        moves = env.expert_path(min(self.demo_length, step_context.demo_budget_left))
        if moves:
            return Demonstration(moves)
        return Feedback(-1) if step_context.feedback_budget_left > 0 else None


SPEC = TeacherSpec(
    name="{name}",
    factory=Teacher,
    family="scripted",
    description="{name}: every k-th move, good feedback on a shortest path, else a short demonstration.",
    version=1,  # bump whenever its behaviour changes
    params={{"every": 3, "demo_length": 2}},
)


@hookimpl
def register_teachers(register):
    """Register the teacher with hirlbench."""
    register(SPEC)
'''

_LEARNER = '''"""{name}: a hirlbench learner, the learning robot (docs/learners.md).

``factory(rng=..., **params)`` is called once per session. The learner acts on string state
keys, learns from every executed move (``observe``) and from the teacher's feedback
(``receive_feedback``); ``receive_demonstration`` is optional. Edit the update rules.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hirlbench import N_ACTIONS, LearnerSpec, hookimpl


@dataclass(frozen=True)
class Params:
    """The learner's parameters, recorded with every result (teachers read ``gamma``)."""

    alpha: float = 0.5
    gamma: float = 0.9
    epsilon: float = 0.1
    bonus: float = 1.0


class Learner:
    """Epsilon-greedy tabular Q-learning; a teacher's +1/-1 adds ``bonus * value`` to Q(s, a)."""

    def __init__(self, rng: np.random.Generator, alpha: float = 0.5, gamma: float = 0.9,
                 epsilon: float = 0.1, bonus: float = 1.0) -> None:
        self.rng = rng
        self.params = Params(alpha, gamma, epsilon, bonus)
        self.q: dict[str, np.ndarray] = {{}}

    def q_values(self, s: str) -> np.ndarray:
        """Q(s, .) (teachers may read it)."""
        if s not in self.q:
            self.q[s] = np.zeros(N_ACTIONS)
        return self.q[s]

    def action_probabilities(self, s: str) -> np.ndarray:
        """The acting policy over the six moves."""
        q = self.q_values(s)
        best = q >= q.max() - 1e-12
        return (1 - self.params.epsilon) * best / best.sum() + self.params.epsilon / N_ACTIONS

    def act(self, s: str) -> int:
        """The move to make in ``s`` (drawn from ``rng``)."""
        return int(self.rng.choice(N_ACTIONS, p=self.action_probabilities(s)))

    def greedy_action(self, s: str) -> int:
        """The move of the post-session evaluation (ties broken by ``rng``)."""
        q = self.q_values(s)
        best = np.flatnonzero(q >= q.max() - 1e-12)
        return int(best[0] if len(best) == 1 else self.rng.choice(best))

    def observe(self, s: str, a: int, r: float, s2: str, done: bool) -> None:
        """One executed move (demonstrated ones too): the Q-learning update."""
        target = r if done else r + self.params.gamma * self.q_values(s2).max()
        q = self.q_values(s)
        q[a] += self.params.alpha * (target - q[a])

    def receive_feedback(self, s: str, a: int, value: int) -> None:
        """The teacher's +1 / -1 on the move just made."""
        self.q_values(s)[a] += self.params.bonus * value

    def receive_demonstration(self, s: str, a: int) -> None:
        """Told (after ``observe``) that ``a`` in ``s`` was the teacher's move."""
        self.q_values(s)[a] += self.params.bonus


SPEC = LearnerSpec(
    name="{name}",
    factory=Learner,
    family="q_bonus",
    description="{name}: epsilon-greedy Q-learning, feedback and demonstrations add a bonus to Q.",
    version=1,  # bump whenever its behaviour changes
    params={{"alpha": 0.5, "gamma": 0.9, "epsilon": 0.1, "bonus": 1.0}},
)


@hookimpl
def register_learners(register):
    """Register the learner with hirlbench."""
    register(SPEC)
'''

_TASK = '''"""{name}: a hirlbench grid task on the Panda end-effector grid (docs/plugin-hooks.md, "Writing a task").

``grid_task`` gives it both backends (``pybullet``: panda-gym's arm; ``kinematic``: the grid
alone), the batched kinematic path, the expert interface the scripted teachers use and the
self-checks of ``hirlbench tasks check``. Cells are integer (i, j, k) offsets of 0.05 m from
(0, 0, 0.15) m; the workspace is i, j in -3..3, k in -2..2 (docs/tasks.md). Change the cells,
then bump ``version``.
"""

from __future__ import annotations

from hirlbench import hookimpl
from hirlbench_panda import grid_task

SPEC = grid_task(
    "{name}",
    start=(2, 0, 1),
    targets=[(-2, 2, 0)],  # visited in order; add more for a multi-target task
    obstacle=((0, -3, -2), (0, 3, -1)),  # inclusive corner cells of one obstacle box, or None
    description="{name}: from (2, 0, 1) over a low wall to (-2, 2, 0).",
    version=1,  # bump whenever a number changes
)


@hookimpl
def register_tasks(register):
    """Register the task with hirlbench."""
    register(SPEC)
'''

_METRIC = '''"""{name}: a hirlbench downstream metric (docs/plugin-hooks.md, "Writing a metric").

A downstream metric maps one session record's ``metrics`` (and, when it asks for them, the
session's ``trace`` and ``steps``) to a number; every downstream metric becomes a leaderboard
column with a bootstrap interval. Edit ``value``.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

from hirlbench import MetricSpec, hookimpl


def value(metrics: Mapping[str, Any]) -> float:
    """The share of the session's moves the teacher demonstrated (NaN when the session made none)."""
    steps = metrics.get("steps") or 0
    if not steps:
        return math.nan
    return float(metrics.get("demo_steps") or 0) / float(steps)


SPEC = MetricSpec(
    name="{name}",
    fn=value,
    kind="downstream",
    higher_is_better=False,
    description="{name}: share of the session's moves that were demonstrated.",
    version=1,  # bump whenever its definition changes
    label="{name}",  # its column header in the Markdown, HTML and terminal tables
    digits=3,
)


@hookimpl
def register_metrics(register):
    """Register the metric with hirlbench."""
    register(SPEC)
'''

_CHECKER = {"teacher": "check_teacher", "learner": "check_learner", "task": "check_task", "metric": "check_metric"}

_TEST = '''"""{name}'s own test: hirlbench's contract checker for a {kind}, as hirlbench's suite runs it."""

from hirlbench.testing import {checker}

from {name} import SPEC


def test_{name}_keeps_the_{kind}_contract():
    {checker}(SPEC)


def test_{name}_is_found_through_its_entry_point():
    from hirlbench.plugin.manager import get_registry

    assert get_registry().get("{kind}s", "{name}").plugin == "{name}"
'''

_RUN = {
    "teacher": "hirlbench run --teacher {name} --tasks reach --sessions 4 --out runs/{name}",
    "learner": "hirlbench run --teacher oracle --learner {name} --tasks reach --sessions 4 --out runs/{name}",
    "task": ("hirlbench run --teacher oracle --tasks {name} --backend kinematic --sessions 4 --out runs/{name}\n"
             "hirlbench tasks check {name}"),
    "metric": "hirlbench run --teacher oracle --tasks reach --sessions 4 --out runs/{name}   # a column of the leaderboard",
}

_README = '''# {dist}

A hirlbench {kind} plugin, made by `hirlbench new {kind} {name}`.

```sh
pip install -e ".[test]"     # registers entry point `{name}` in the group `hirlbench`
pytest                       # hirlbench.testing.{checker} on it
hirlbench check {name}        # the same checker from the command line
{run}
```

The contract is in hirlbench's docs/plugin-hooks.md.
'''

_TEMPLATES = {"teacher": _TEACHER, "learner": _LEARNER, "task": _TASK, "metric": _METRIC}


def scaffold_files(kind: str, name: str) -> dict[str, str]:
    """Relative path -> text of the package ``hirlbench new KIND NAME`` writes."""
    if kind not in KINDS:
        raise ScaffoldError(f"cannot make a {kind!r} plugin; choose one of {', '.join(KINDS)}")
    if not isinstance(name, str) or not _NAME.match(name):
        raise ScaffoldError(f"plugin name {name!r} must be snake_case (a lowercase letter, then letters, digits, _)")
    dist = "hirlbench-" + name.replace("_", "-")
    fields = {"name": name, "kind": kind, "dist": dist, "checker": _CHECKER[kind]}
    return {
        "pyproject.toml": _PYPROJECT.format(**fields),
        f"{name}/__init__.py": _TEMPLATES[kind].format(**fields),
        f"tests/test_{name}.py": _TEST.format(**fields),
        "README.md": _README.format(**fields, run=_RUN[kind].format(name=name)),
    }


def write_scaffold(kind: str, name: str, out: str | os.PathLike[str]) -> list[Path]:
    """Write the package into ``out`` (absent or an empty folder); returns the files written.

    Refuses, in one sentence and before writing anything, a bad kind or name, an ``out`` that
    is a file or a folder that is not empty.
    """
    files = scaffold_files(kind, name)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ScaffoldError(f"--out {str(out)!r} is a file; give a new or empty folder")
    if out.is_dir() and any(out.iterdir()):
        raise ScaffoldError(f"--out {str(out)!r} is not empty; give a new or empty folder so nothing is overwritten")
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}-", dir=out.parent))
    try:
        for rel, text in files.items():
            path = staging / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text, encoding="utf-8")
        if out.is_dir():
            out.rmdir()  # empty, checked above
        staging.rename(out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return [out / rel for rel in files]
