"""pluggy hook specifications: the five ways a plugin adds to hirlbench."""

from __future__ import annotations

from pluggy import HookimplMarker, HookspecMarker

hookspec = HookspecMarker("hirlbench")
hookimpl = HookimplMarker("hirlbench")


@hookspec
def register_teachers(register):
    "Register teachers: call register(TeacherSpec(...)) once per teacher."


@hookspec
def register_tasks(register):
    "Register tasks: call register(TaskSpec(...)) once per task."


@hookspec
def register_metrics(register):
    "Register metrics: call register(MetricSpec(...)) once per metric."


@hookspec
def register_datasets(register):
    "Register datasets: call register(DatasetSpec(...)) once per dataset."


@hookspec
def register_learners(register):
    "Register learners: call register(LearnerSpec(...)) once per learner."
