"""The leaderboard's input: run records gathered into groups, one per (teacher, version, decision,
learner, task, task version, backend, dataset), each with its task's human sessions and its
teacher's predictive record (docs/metrics-and-leaderboard.md)."""

from __future__ import annotations

import json

from collections import abc, defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator


from hirlbench.run.records import RecordStore
HUMAN = "human"
PREDICTIVE_PROTOCOL = "grouped"
#: a run's predictive record: cross-fitted grouped (models fitted on all rows) or decision points
PREDICTIVE_PROTOCOLS = ("grouped", "decision")
FIG5_GRID = 50
MAX_FIGURE_TEACHERS = 5  # plus the human reference: at most six series per panel


# --------------------------------------------------------------------------- grouping


@dataclass
class Group:
    """The session records of one leaderboard row and the human sessions they are compared with."""

    teacher: str
    teacher_version: int | None
    family: str
    decision: str
    learner: str | None  #: None: records written before learners were plugins (the learner was advise v1)
    learner_version: int | None
    task: str
    task_version: int | None
    backend: str
    dataset: str
    dataset_sha256: str
    sessions: list[dict] = field(default_factory=list)
    human: list[dict] = field(default_factory=list)
    predictive: dict | None = None
    likelihood: dict | None = None  # the likelihood record of its teacher and task (decision_nll)
    params: dict = field(default_factory=dict)  #: the teacher's recorded parameters (rows are grouped by them)
    row: dict | None = None  # filled by the row builder: this group's leaderboard row
    human_row: dict | None = None  # and its section's human reference row
    people: dict | None = None  #: the ``reference`` of its human record (None: recorded people, or none)

    @property
    def section(self) -> str:
        version = f" v{self.task_version}" if self.task_version is not None else ""
        return f"{self.task}{version} · {self.backend} · {self.dataset}"

    @property
    def series(self) -> tuple:
        """What identifies this teacher (teaching this learner) across tasks in the figures."""
        return (self.teacher, self.teacher_version, self.decision, self.backend, self.learner)


def load_records(folder: str | Path) -> list[dict]:
    """Every record of a run folder (``records.jsonl`` plus unmerged parts), sorted by key."""
    return RecordStore(folder).read()


def stream_records(folder: str | Path) -> Iterator[dict]:
    """The records of a run folder one at a time, in key order (:meth:`RecordStore.iter_records`)."""
    return RecordStore(folder).iter_records()


def _dataset_of(record: dict) -> dict:
    return (record.get("run") or {}).get("dataset") or record.get("dataset") or {}


def _by_key(records: Iterable[dict]) -> list[dict]:
    return sorted(records, key=lambda r: str(r.get("key", "")))


#: what the metrics read of a session record (docs/metrics-and-leaderboard.md): the leaderboard keeps only these
#: (events: the intervention events the conditional realism reads; steps: step rows, where a record carries them)
SESSION_FIELDS = ("metrics", "trace", "fold", "key", "events", "steps")


@dataclass
class RunRecords:
    """What the leaderboard keeps of a run's records, gathered in one pass by :func:`gather_records`:
    the groups (each session reduced to :data:`SESSION_FIELDS`), the failed rows and the
    predictive records. Provenance, geometry and the rest of every session record are dropped
    as the records go by, so 100,000 sessions are held as their metrics and traces only."""

    groups: list[Group]
    failed: list[dict]
    predictive: list[dict]
    n_records: int
    seed: int | None = None  #: the run's ``--seed`` (the first record's ``run.seed``): the bootstrap's seed


def gather_records(records: Iterable[dict], steps: str | Path | None = None) -> RunRecords:
    """Read ``records`` once. A sequence (a list) is sorted by key first (stable); any other iterable
    (:func:`stream_records`) must come in key order, as the leaderboard's numbers depend on it.

    ``steps``: the run folder whose ``steps/`` files give every session its intervention ``events``
    (:func:`hirlbench.run.steps.attach_events`), which the conditional realism reads; without them
    that score is undefined (the marginal one is not). When a registered metric is declared
    ``inputs="session"``, the sessions also get their ``steps`` rows
    (:func:`hirlbench.run.steps.attach_steps`)."""
    if isinstance(records, abc.Sequence):
        records = _by_key(records)
    groups: dict[tuple, Group] = {}
    humans: list[dict] = []
    predictive: list[dict] = []
    likelihood: list[dict] = []
    failed: dict[tuple, dict] = {}
    last, n, seed = "", 0, None
    for rec in records:
        key = str(rec.get("key", ""))
        if key < last:
            raise ValueError(f"records must come in key order: {key!r} came after {last!r}")
        last, n = key, n + 1
        if seed is None and isinstance(rec.get("run"), dict) and isinstance(rec["run"].get("seed"), int):
            seed = rec["run"]["seed"]
        kind = rec.get("kind")
        if kind == "session":
            _add_session(groups, rec)
        elif kind == "human":
            humans.append(rec)
        elif kind == "predictive":
            predictive.append(rec)
        elif kind == "likelihood":
            likelihood.append(rec)
        elif kind == "error":
            _add_failure(failed, rec)
    if steps is not None:
        from hirlbench.run.steps import MAX_EVENT_SESSIONS, attach_events

        attach_events(steps, (s for g in groups.values() for s in g.sessions), humans, max_sessions=MAX_EVENT_SESSIONS)
        if _metrics_read_steps():
            from hirlbench.run.steps import attach_steps

            attach_steps(steps, (s for g in groups.values() for s in g.sessions), humans, max_sessions=MAX_EVENT_SESSIONS)
    gathered = _attach(list(groups.values()), humans, predictive)
    _attach_likelihood(gathered, likelihood)
    return RunRecords(gathered, list(failed.values()), predictive, n, seed)


def _metrics_read_steps() -> bool:
    """Whether a registered metric is declared ``inputs="session"`` (reads the sessions' step rows)."""
    from hirlbench.plugin.manager import get_registry

    return any(getattr(m, "inputs", "metrics") == "session" for m in get_registry().items("metrics"))


def _attach_likelihood(groups: list[Group], likelihood: list[dict]) -> None:
    """Give each group the ``likelihood`` record of its teacher, version, task and dataset (docs/records.md)."""
    index = {}
    for rec in likelihood:
        t = rec.get("teacher") or {}
        index[(t.get("name"), t.get("version"), (rec.get("task") or {}).get("name"), _dataset_of(rec).get("sha256"))] = rec
    for g in groups:
        g.likelihood = index.get((g.teacher, g.teacher_version, g.task, g.dataset_sha256))


def _add_session(groups: dict[tuple, Group], rec: dict) -> None:
    """Put a session record's :data:`SESSION_FIELDS` in its group (the group's first record names it)."""
    teacher, task, ds = rec.get("teacher") or {}, rec.get("task") or {}, _dataset_of(rec)
    learner = rec.get("learner") or {}
    key = (
        teacher.get("name"), teacher.get("version"), teacher.get("decision") or "",
        task.get("name"), task.get("version"), rec.get("backend") or "", ds.get("sha256") or "",
        learner.get("name"), learner.get("version"),
        json.dumps(teacher.get("params") or {}, sort_keys=True, default=str),  # one row per parameter setting
    )
    group = groups.get(key)
    if group is None:
        group = groups[key] = Group(
            teacher=str(key[0] or UNKNOWN_TEACHER), teacher_version=key[1], family=str(teacher.get("family") or ""),
            decision=key[2], learner=key[7], learner_version=key[8], task=str(key[3] or "unknown task"),
            task_version=key[4], backend=key[5],
            dataset=str(ds.get("name") or (key[6][:12] if key[6] else "unknown dataset")),
            dataset_sha256=key[6], params=dict(teacher.get("params") or {}),
        )
    group.sessions.append(_slim(rec))


def _slim(rec: dict) -> dict:
    """The :data:`SESSION_FIELDS` of a session record (the rest is provenance the numbers never read)."""
    return {k: rec[k] for k in SESSION_FIELDS if k in rec}


def _attach(groups: list[Group], humans: list[dict], predictive: list[dict]) -> list[Group]:
    """Tell apart datasets that share a name; give each group its human and predictive records."""
    shas_of_name = defaultdict(set)
    for g in groups:
        shas_of_name[g.dataset].add(g.dataset_sha256)
    for g in groups:
        if len(shas_of_name[g.dataset]) > 1:  # same name, different data: keep the sections apart
            g.dataset = f"{g.dataset}@{g.dataset_sha256[:8]}"
        g.human = _human_sessions(humans, g.task, g.dataset_sha256)
        g.people = (_human_record(humans, g.task, g.dataset_sha256) or {}).get("reference")
        if g.family == "learned":
            g.predictive = _predictive_record(predictive, g.teacher, g.teacher_version, g.dataset_sha256)
    return groups


def group_sessions(records: Iterable[dict]) -> list[Group]:
    """Group the session records into rows and attach each row's human and predictive records."""
    return gather_records(records).groups


def _human_record(humans: list[dict], task: str, sha: str) -> dict | None:
    """The ``human`` record of ``task`` from the same dataset (any dataset if unrecorded)."""
    same_task = [h for h in humans if (h.get("task") or {}).get("name") == task]
    matching = [h for h in same_task if _dataset_of(h).get("sha256") == sha] if sha else same_task
    return matching[0] if matching else None


def _human_sessions(humans: list[dict], task: str, sha: str) -> list[dict]:
    """The human sessions of ``task`` from the same dataset (any dataset if unrecorded)."""
    record = _human_record(humans, task, sha)
    if record is None:
        return []
    sessions = list(record.get("sessions") or [])
    return sorted(sessions, key=lambda s: (str(s.get("participant_id", "")), str(s.get("session_id", ""))))


def _predictive_record(predictive: list[dict], teacher: str, version: Any, sha: str) -> dict | None:
    found = [
        p for p in predictive
        if p.get("teacher") == teacher and p.get("teacher_version") == version
        and p.get("protocol") in PREDICTIVE_PROTOCOLS
    ]
    same_data = [p for p in found if sha and _dataset_of(p).get("sha256") == sha]
    chosen = same_data or found
    return chosen[-1] if chosen else None


UNKNOWN_TEACHER = "unknown teacher"


def default_registry(registry: Any = None) -> Any:
    if registry is None:
        from hirlbench.plugin.manager import get_registry

        registry = get_registry()
    return registry


def failed_rows(records: Iterable[dict]) -> list[dict]:
    """One row per (teacher, decision, task, plugin) whose sessions failed: ``status: failed`` and the reason."""
    return gather_records(records).failed


def _add_failure(out: dict[tuple, dict], rec: dict) -> None:
    """Count an ``error`` record in its failed row (the first record of the row, in key order, names it)."""
    teacher, task, err = rec.get("teacher") or {}, rec.get("task") or {}, rec.get("error") or {}
    key = (str(teacher.get("name")), str(teacher.get("decision") or ""), str(task.get("name")), str(err.get("plugin")))
    row = out.setdefault(key, {
        "status": "failed", "teacher": key[0], "teacher_version": teacher.get("version"),
        "decision": key[1] or None, "task": key[2], "backend": rec.get("backend"),
        "plugin": key[3], "reason": err.get("reason"), "n_failed_sessions": 0,
    })
    row["n_failed_sessions"] += 1
