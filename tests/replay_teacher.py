"""A state-blind replay teacher: the regression fixture of issue 22 (realism must not be won by it).

Each session replays one recorded person's *event schedule*, the person drawn from the task's
sessions of the dataset with the session's own stream: feedback at that person's session steps
with that person's +1/−1 values, demonstrations started at that person's steps with that person's
lengths but made of uniformly random moves. It never looks at the state, the learner's move or its
progress, so it matches people's counts, timing, gaps and valence by construction while it does
not teach. The marginal realism score rated it at 0.90–1.06 of the human ceiling; the conditional
headline must put it far below (docs/metrics-and-leaderboard.md, "Why the headline is what it is").

Run it through the command line as an outside plugin would be:
``python tests/replay_teacher.py run --teacher replay_schedule ...`` (any ``hirlbench`` arguments; ``run`` gets
``--jobs 1 --plugin-isolation none`` unless told otherwise, since the teacher is registered in this process only).
"""

from __future__ import annotations

import sys
import types
from functools import lru_cache

from hirlbench import Demonstration, Feedback, TeacherSpec


@lru_cache(maxsize=4)
def schedules(dataset: str | None = None) -> dict[str, list[dict[int, tuple[str, int]]]]:
    """``{task: [one schedule per recorded session]}``; a schedule maps session step -> (kind, value or length)."""
    from hirlbench.data.catalog import open_dataset

    frame = open_dataset(dataset).frame
    out: dict[str, list] = {}
    for (task, _sid), rows in frame.groupby(["task", "session_id"], sort=True):
        rows = rows.sort_values(["episode", "step"])
        labels, values, demos = rows["label"].tolist(), rows["feedback_value"].tolist(), rows["demo_id"].tolist()
        sched: dict[int, tuple[str, int]] = {}
        k = 0
        while k < len(labels):
            if labels[k] == "feedback":
                sched[k + 1] = ("feedback", int(values[k]))
                k += 1
            elif labels[k] == "demonstration":
                j = k
                while j < len(labels) and labels[j] == "demonstration" and demos[j] == demos[k]:
                    j += 1
                sched[k + 1] = ("demonstration", j - k)
                k = j
            else:
                k += 1
        out.setdefault(str(task), []).append(sched)
    return out


class ReplayTeacher:
    """Replays a recorded person's intervention times and values, blind to everything else."""

    def __init__(self, dataset: str | None = None):
        self.dataset = dataset

    def reset(self, session_context) -> None:
        self.rng = session_context.rng
        pool = schedules(self.dataset)[session_context.task_name]
        self.schedule = pool[int(self.rng.integers(len(pool)))]

    def decide(self, ctx):
        event = self.schedule.get(ctx.session_step)
        if event is None:
            return None
        kind, v = event
        if kind == "feedback":
            return Feedback(v) if ctx.feedback_budget_left > 0 else None
        if ctx.demo_budget_left <= 0:
            return None
        return Demonstration([int(a) for a in self.rng.integers(6, size=max(1, min(v, ctx.demo_budget_left)))])


REPLAY = TeacherSpec(name="replay_schedule", factory=ReplayTeacher, family="scripted", version=1, params={},
                     description="state-blind replay of a recorded person's event schedule (issue 22 fixture)")


def plugin_module() -> types.ModuleType:
    """The fixture as a plugin module (``register_teachers``)."""
    from hirlbench import hookimpl

    module = types.ModuleType("replay_fixture")

    @hookimpl
    def register_teachers(register):
        register(REPLAY)

    module.register_teachers = register_teachers
    return module


def registry_with_replay():
    """The built-in plugins plus this fixture, as the process-wide registry would be."""
    from hirlbench.plugin import manager

    pm, failures = manager.make_plugin_manager(extra=[("replay_fixture", plugin_module())])
    return manager.build_registry(pm, failures)


if __name__ == "__main__":  # `python tests/replay_teacher.py run --teacher replay_schedule ...`
    from hirlbench.plugin import manager

    registry = registry_with_replay()
    manager.get_registry = lambda: registry  # type: ignore[assignment]
    from hirlbench.cli import main

    args = sys.argv[1:]
    if args[:1] == ["run"]:
        # the replay teacher is registered in this process only: worker processes and the isolated
        # child of a plugin teacher would not know it (its module is this script, run as __main__)
        if not any(a in ("--jobs", "-j") or a.startswith("--jobs=") for a in args):
            args += ["--jobs", "1"]
        if not any(a.startswith("--plugin-isolation") for a in args):
            args += ["--plugin-isolation", "none"]
    sys.argv = ["hirlbench", *args]
    main()
