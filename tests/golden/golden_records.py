"""Golden session records: a small fixed-seed run of every built-in teacher on both backends.

``records.json.gz`` was written by the code *before* the single-engine refactor (issue 11: main at
d58991b, the two loops ``session.py`` and ``vector_session.py``); the
test ``tests/test_golden_records.py`` checks that today's code, with the default learner
``advise``, writes the same session records apart from what legitimately differs (wall time,
git commit, package versions, the record key's format and the new ``learner`` field).

Regenerate only when a deliberate behaviour change lands (a new teacher/task version, a
different dataset), from the commit *before* the change you want to check::

    python tests/golden/golden_records.py --write
"""

from __future__ import annotations

import gzip
import json
import sys
import tempfile
from pathlib import Path

FIXTURE = Path(__file__).with_name("records.json.gz")
SCRIPTED = ("none", "oracle", "oracle_importance", "oracle_mistake", "huang", "bpref_stoc",
            "bpref_mistake", "bpref_skip", "bpref_myopic", "persona", "persona_v1", "human_rate")
SCRIPTED_TASKS = ("reach", "reach_obstacle", "sequential")
LEARNED_TASKS = ("reach_obstacle",)
SESSIONS = 2
SEED = 3
FOLDS = 2  #: cross-fitting folds: sessions 0 and 1 are deployed with different folds' models
BACKENDS = ("kinematic", "pybullet")
#: fields that legitimately differ between two runs of the same code, or between code versions
#: that must give the same numbers
DROPPED = ("wall_time_s", "git_commit", "packages", "key", "learner", "hirlbench_version")


def learned_teachers() -> list[str]:
    from hirlbench.plugin.manager import get_registry

    return [s.name for s in get_registry().items("teachers") if s.family == "learned" and s.plugin == "hirlbench_teachers"]


def identity(rec: dict) -> str:
    """What makes a session record unique regardless of the key's format."""
    t = rec["teacher"]
    return f"{t['name']}|{t['decision']}|{rec['task']['name']}|{rec['backend']}|{rec['seeds']['session_index']}"


def comparable(rec: dict) -> dict:
    out = {k: v for k, v in rec.items() if k not in DROPPED}
    dataset = (out.get("run") or {}).get("dataset")
    if dataset and dataset.get("path"):  # where the checkout lives is not a result
        out["run"] = {**out["run"], "dataset": {**dataset, "path": Path(dataset["path"]).name}}
    return out


def run(backend: str, teachers, tasks, decision: str = "argmax,sample", **config) -> dict[str, dict]:
    """Session records of a small run, by :func:`identity`, made comparable."""
    from hirlbench.run.execute import RunConfig, run_benchmark
    from hirlbench.run.records import RecordStore

    with tempfile.TemporaryDirectory() as out:
        cfg = RunConfig(teachers=list(teachers), tasks=list(tasks), sessions=SESSIONS, seed=SEED,
                        decision=decision, backend=backend, out=Path(out), folds=FOLDS, **config)
        run_benchmark(cfg, leaderboard=False)
        records = RecordStore(Path(out)).read()
    # round-trip through JSON so values compare as the fixture stores them
    return {identity(r): json.loads(json.dumps(comparable(r))) for r in records if r["kind"] == "session"}


def all_records() -> dict[str, dict]:
    out: dict[str, dict] = {}
    for backend in BACKENDS:
        out.update(run(backend, SCRIPTED, SCRIPTED_TASKS))
        out.update(run(backend, learned_teachers(), LEARNED_TASKS))
    return out


def load() -> dict[str, dict]:
    with gzip.open(FIXTURE, "rt") as fh:
        return json.load(fh)


if __name__ == "__main__":
    if "--write" not in sys.argv:
        sys.exit("usage: python tests/golden/golden_records.py --write")
    records = all_records()
    with gzip.open(FIXTURE, "wt") as fh:
        json.dump(records, fh, sort_keys=True)
    print(f"{len(records)} session records -> {FIXTURE} ({FIXTURE.stat().st_size} bytes)")
