"""Which tasks a dataset has human sessions of, checked before a run writes anything.

A task the dataset does not cover has no human reference: teachers fitted to the human sessions
(``family="learned"``) and scripted teachers that read the dataset
(``TeacherSpec.needs_dataset``, e.g. ``human_rate``) cannot run on it, and realism cannot be
measured on it. :func:`check_coverage` refuses the first in one sentence naming the teacher, the
task and the dataset; scripted teachers run, and the leaderboard marks the task's rows as having
no human reference (:func:`covered_tasks` of the run's human records).
"""

from __future__ import annotations

from typing import Any, Iterable, Sequence

from hirlbench.errors import HirlbenchError


class CoverageError(HirlbenchError, ValueError):
    """A teacher that needs human sessions was asked to run on a task the dataset has none of."""


def dataset_tasks(frame: Any) -> set[str]:
    """The tasks with at least one session in a dataset frame (its ``task`` column)."""
    return set(map(str, frame["task"].unique())) if len(frame) else set()


def uncovered_tasks(frame: Any, tasks: Iterable[str]) -> list[str]:
    """The tasks of ``tasks``, in order, that the dataset frame has no session of."""
    have = dataset_tasks(frame)
    return [t for t in tasks if t not in have]


def needs_dataset(spec: Any) -> bool:
    """Whether teacher ``spec`` needs the dataset's human sessions of a task to run on it."""
    return spec.family == "learned" or bool(getattr(spec, "needs_dataset", False))


def check_coverage(dataset_name: str, frame: Any, tasks: Sequence[str], teachers: Sequence[Any]) -> list[str]:
    """The run's tasks the dataset does not cover (empty: all covered).

    Raises :class:`CoverageError` in one sentence when a teacher of ``teachers`` (specs) needs the
    dataset (:func:`needs_dataset`) and one of ``tasks`` has no human session in it.
    """
    missing = uncovered_tasks(frame, tasks)
    if not missing:
        return []
    blocked = [t for t in teachers if needs_dataset(t)]
    if blocked:
        have = sorted(dataset_tasks(frame))
        what = "is learned from" if blocked[0].family == "learned" else "reads"
        raise CoverageError(
            f"teacher {blocked[0].name!r} {what} human sessions, and dataset {dataset_name!r} has none on task "
            f"{missing[0]!r} (it covers {', '.join(have) or 'no task'}); leave {missing[0]!r} out of --tasks, "
            "run only scripted teachers on it, or pass a --dataset that covers it")
    return missing


def covered_tasks(human_records: Iterable[dict]) -> set[str]:
    """The task names whose ``human`` record holds at least one session (the leaderboard's human reference)."""
    return {r["task"]["name"] for r in human_records if r.get("kind") == "human" and r.get("sessions")}


def no_human_reference(members: Sequence[dict]) -> str | None:
    """The leaderboard's note for a section whose rows have no human sessions to compare with, else None."""
    if not members or any(r.get("n_human") for r in members):
        return None
    first = members[0]
    return (f"No human reference: dataset {first.get('dataset')!r} has no sessions of task {first.get('task')!r}, "
            "so realism and the teacher-vs-human tests are not computed for these rows.")
