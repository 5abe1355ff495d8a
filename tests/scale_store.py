"""Synthetic run folders for measuring the post-session phase at scale (docs/benchmark.md, "Scale").

``build`` takes the records of a small real run and replicates its session records with distinct
session indices (key, ``seeds.session_index``, ``spawn_key``, fold) into a run folder holding
``n`` sessions, written through :class:`hirlbench.run.records.RecordStore` exactly as
``hirlbench run`` writes them (one store write per worker chunk of ``KINEMATIC_CHUNK`` sessions),
i.e. the folder as it stands when the last session has finished. ``post`` then does what the run
does after its sessions: consolidate the records and build the leaderboard (tables printed)::

    hirlbench run --teacher layered_rf --tasks reach --sessions 20 --backend kinematic --out /tmp/stream_small
    python tests/scale_store.py build /tmp/stream_small /tmp/stream_100k --sessions 100000
    /usr/bin/time -v python tests/scale_store.py post /tmp/stream_100k

No session is run: the folder costs a minute to build, not the 15 minutes of 100,000 real sessions.
To measure the code before chunked parts, run both steps on an export of it (``git archive``),
``PYTHONPATH=<export>:<export>/plugins``, and build with ``--per-record``.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from pathlib import Path
from typing import Any, Iterator


def templates(folder: Path) -> tuple[list[dict], list[dict]]:
    """(session records sorted by index, the other records) of a small real run."""
    from hirlbench.run.records import RecordStore

    records = RecordStore(folder).read()
    sessions = sorted((r for r in records if r["kind"] == "session"), key=lambda r: r["seeds"]["session_index"])
    if not sessions:
        raise SystemExit(f"{folder} holds no session record")
    return sessions, [r for r in records if r["kind"] != "session"]


def replicate(sessions: list[dict], index: int) -> dict:
    """Session ``index`` made from the template of the same fold (``index mod len(sessions)``)."""
    template = sessions[index % len(sessions)]
    folds = template["fold"]["folds"]
    if len(sessions) % folds:
        raise SystemExit(f"the small run must have a multiple of {folds} sessions, not {len(sessions)}")
    old = template["seeds"]["session_index"]
    rec = copy.deepcopy(template)
    prefix = rec["key"][: -len(f"{old:04d}")]
    rec["key"] = f"{prefix}{index:04d}"
    rec["seeds"]["session_index"] = index
    rec["seeds"]["spawn_key"][-1] = index
    rec["fold"]["index"] = index % folds
    rec["wall_time_s"] = round(rec["wall_time_s"] + index * 1e-6, 6)
    return rec


def chunks(sessions: list[dict], n: int, size: int) -> Iterator[list[dict]]:
    """The records of ``n`` sessions, in the run's jobs: per fold, ``size`` sessions a job."""
    folds = sessions[0]["fold"]["folds"]
    for fold in range(folds):
        indices = range(fold, n, folds)
        for k in range(0, len(indices), size):
            yield [replicate(sessions, i) for i in indices[k:k + size]]


def build(small: Path, out: Path, n: int, per_record: bool = False) -> None:
    """``per_record``: write every record with ``RecordStore.add``, as ``hirlbench run`` did before
    parts held a job's records (to measure that code: main at 2d31763 has no ``add_chunk``)."""
    from hirlbench.run.records import RecordStore
    from hirlbench.run.execute import KINEMATIC_CHUNK

    sessions, others = templates(small)
    store = RecordStore(out)
    store.reset()
    started = time.perf_counter()
    for rec in others:
        store.add(rec)
    written = 0
    for records in chunks(sessions, n, KINEMATIC_CHUNK):
        if per_record:
            for rec in records:
                store.add(rec)
        else:
            store.add_chunk(records)
        written += len(records)
    print(json.dumps({"folder": str(out), "sessions": written, "write_s": round(time.perf_counter() - started, 2)}))


def post(folder: Path, seed: int = 0) -> dict[str, Any]:
    """What ``hirlbench run`` does after its sessions: consolidate, gathering the records as they are
    merged (``on_records``), then the leaderboard from them (``on_finish``)."""
    from hirlbench.cli.run import _report
    from hirlbench.report.leaderboard import gather_records
    from hirlbench.run.records import RecordStore

    started = time.perf_counter()
    gathered: list = []
    RecordStore(folder).consolidate(lambda records: gathered.append(gather_records(records)))
    merged = time.perf_counter()
    _report(folder, seed, gathered=gathered[0])
    done = time.perf_counter()
    timings = {"consolidate_s": round(merged - started, 2), "leaderboard_s": round(done - merged, 2),
               "total_s": round(done - started, 2)}
    print(json.dumps(timings), file=sys.stderr)
    return timings


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    b = sub.add_parser("build", help="a synthetic run folder of --sessions sessions from a small run's records")
    b.add_argument("small", type=Path)
    b.add_argument("out", type=Path)
    b.add_argument("--sessions", type=int, required=True)
    b.add_argument("--per-record", action="store_true", help="one RecordStore.add per record (the code before chunked parts)")
    p = sub.add_parser("post", help="consolidate + leaderboard, as the run does after its sessions")
    p.add_argument("folder", type=Path)
    args = parser.parse_args(argv)
    if args.command == "build":
        build(args.small, args.out, args.sessions, args.per_record)
    else:
        post(args.folder)


if __name__ == "__main__":
    main()
