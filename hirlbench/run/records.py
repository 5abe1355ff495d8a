"""Run records: JSON lines, written atomically, resumable (docs/records.md).

A run folder holds ``records.jsonl``: one ``session`` record per (teacher, task, session index),
one ``predictive`` record per (teacher, protocol) and one ``human`` record per (dataset, task)
with the held-out participants' sessions that realism is judged against. Every record carries
the provenance fields. Writing is atomic per chunk of records (one worker job's): each chunk
is a part file written to a temp file and renamed, so an interrupted run never leaves a broken
line; the parts are merged into ``records.jsonl`` by a streamed merge in key order, which holds a
block of each part, never every record. ``--resume`` skips records whose ``key`` is already present.
"""

from __future__ import annotations

import hashlib
import heapq
import json
import math
import os
import platform
import re
import subprocess
import tempfile
from contextlib import contextmanager
from functools import lru_cache
from importlib import metadata
from pathlib import Path
from typing import Any, BinaryIO, Callable, Iterator, Sequence

import numpy as np
import pandas as pd

from hirlbench.errors import HirlbenchError, RecordConflictError
from hirlbench.run.recordshape import record_shape_problem

RECORD_SCHEMA_VERSION = 1
RECORDS_FILE = "records.jsonl"
_PACKAGES = (
    "numpy", "pandas", "scikit-learn", "imbalanced-learn", "xgboost-cpu", "gymnasium", "panda-gym",
    "pybullet", "onnxruntime", "skl2onnx", "optuna", "pluggy",
)

#: temp files of :func:`atomic_write_bytes` (``.<name>.<random>.tmp``)
TEMP_RE = re.compile(r"^\..+\.[A-Za-z0-9_]+\.tmp$")


@lru_cache(maxsize=1)
def package_versions() -> dict[str, str]:
    """Versions of the packages results depend on."""
    out = {"python": platform.python_version()}
    for name in _PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    return out


@lru_cache(maxsize=1)
def git_commit() -> str | None:
    """The git commit of the hirlbench checkout, when known."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5
        )
    except (OSError, subprocess.SubprocessError):
        return None
    if out.returncode != 0:
        return None
    return out.stdout.strip() or None


def provenance() -> dict[str, Any]:
    """Fields every record carries about the software that made it."""
    from hirlbench import __version__
    return {
        "schema_version": RECORD_SCHEMA_VERSION,
        "hirlbench_version": __version__,
        "git_commit": git_commit(),
        "packages": package_versions(),
    }


def session_trace(rows: pd.DataFrame) -> dict[str, Any]:
    """Per-session behaviour used by realism and Fig. 5, from rows in schema v1.

    The same function summarises simulated sessions (rows from the session loop) and recorded
    human sessions, so both sides of every realism comparison are computed alike.
    Progress is ``t_session / session length`` in [0, 1].
    """
    from hirlbench.data.summary import TRACE_DIGITS, make_trace

    n = len(rows)
    if n == 0:
        return make_trace([], [], [])
    t = rows["t_session"].to_numpy(dtype=float)
    length = float(t.max()) if t.max() > 0 else 1.0
    label = rows["label"].to_numpy()
    demo_id = rows["demo_id"].astype("string").fillna("").to_numpy(dtype=object)
    episode = rows["episode"].to_numpy()
    is_demo = label == "demonstration"
    starts = is_demo.copy()  # a demonstration row that does not continue the previous row's
    starts[1:] &= ~((demo_id[1:] == demo_id[:-1]) & (episode[1:] == episode[:-1]) & is_demo[:-1])
    fb = label == "feedback"
    return make_trace(np.round(t[starts] / length, TRACE_DIGITS).tolist(), np.round(t[fb] / length, TRACE_DIGITS).tolist(),
                      np.round(np.diff(t[fb]), TRACE_DIGITS).tolist())


def human_sessions(frame: pd.DataFrame) -> list[dict[str, Any]]:
    """One dict per recorded session: outcomes (as the session loop reports them) plus its trace."""
    from hirlbench.data.summary import session_table

    table = session_table(frame).set_index("session_id")
    out = []
    for sid, rows in frame.groupby("session_id", sort=False):
        row = table.loc[sid]
        out.append(
            {
                "session_id": str(sid),
                "participant_id": str(row["participant_id"]),
                "task": str(row["task"]),
                "metrics": {
                    "outcome": str(row["outcome"]),
                    "success": bool(row["outcome"] == "Done"),
                    "attempts": json_number(row["attempts"]),
                    "time_to_completion": json_number(row["time_to_completion"]),
                    "total_reward": json_number(row["total_reward"]),
                    "demo_steps": int(row["demo_steps"]),
                    "demonstrations": int(row["demonstrations"]),
                    "feedback": int(row["feedback"]),
                    "feedback_positive": int(row["feedback_positive"]),
                    "steps": int(row["steps"]),
                },
                "trace": session_trace(rows),
            }
        )
    return out


def json_number(value: Any, significant: int | None = None) -> float | None:
    """A JSON-ready number: None for missing, NaN or infinite; rounded to ``significant`` digits if given."""
    if value is None or pd.isna(value):
        return None
    x = float(value)
    if not math.isfinite(x):
        return None
    return float(f"{x:.{significant}g}") if significant else x


_LEGACY_PART = re.compile(r"^[0-9a-f]{40}\.json$")  #: one record per file (hirlbench before chunked parts)
_CHUNK_PART = re.compile(r"^([0-9]{10})-[0-9a-f]{40}\.jsonl$")  #: one written chunk: JSON lines sorted by key
#: the names of the files :class:`RecordStore` writes in ``parts/`` (``hirlbench.run.outdir`` recognises them)
PART_NAME = re.compile(f"{_LEGACY_PART.pattern}|{_CHUNK_PART.pattern}")
_BLOCK = 1 << 14  # bytes read at a time from one sorted run while merging


class RecordFileError(HirlbenchError, ValueError):
    """A records file or part that is not a hirlbench record."""


class RecordStore:
    """The records of one run folder.

    Each chunk of finished records (one worker job's sessions, or a single record) is written at
    once as its own file ``parts/<sequence>-<sha1 of its keys>.jsonl``, its records sorted by key
    (temp file + rename, so a kill leaves only whole chunks); :meth:`consolidate` merges them into
    ``records.jsonl`` (sorted by key, written atomically). Reading streams: the files are merged
    in key order as sorted runs (:meth:`iter_records`), so no more than a block of each is held.
    ``--resume`` skips the keys already present in either. Parts of the older layout, one
    ``parts/<sha1 of key>.json`` per record, are read too.
    """

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        self.path = self.folder / RECORDS_FILE
        self.parts = self.folder / "parts"
        self._sequence: int | None = None

    def iter_records(self) -> Iterator[dict[str, Any]]:
        """Every record once, in key order, streamed (an unreadable record is an error naming its file).

        A key held by two different records is a :class:`RecordConflictError` (nothing is
        dropped silently), except that a later record replaces an ``error`` record of its key
        (a failed session run again); the order is ``records.jsonl``, then the parts in the order
        they were written.
        """
        return _merge_runs(self._runs(self._part_files()))

    def read(self) -> list[dict[str, Any]]:
        """All records, sorted by key (:meth:`iter_records`, held in a list)."""
        return list(self.iter_records())

    def _runs(self, parts: list[Path]) -> list[Iterator[tuple]]:
        """The sorted runs to merge, in precedence order: ``records.jsonl``'s (one, unless the file
        was put together by hand), the old layout's one-record parts, then each chunk."""
        runs = [_run_lines(self.path, start, end, line) for start, end, line in _sorted_runs(self.path)]
        legacy = [p for p in parts if _LEGACY_PART.match(p.name)]
        if legacy:
            held = [_loads(p.read_bytes(), str(p)) for p in legacy]
            ordered = sorted(zip(held, legacy), key=lambda t: t[0]["key"])
            runs.append(iter([(r["key"], i, r, str(p)) for i, (r, p) in enumerate(ordered)]))
        runs += [_run_lines(p, 0, None, 1) for p in parts if _CHUNK_PART.match(p.name)]
        return runs

    def _part_files(self) -> list[Path]:
        """The parts this store wrote, in the order they were written (other files in ``parts/`` are left alone)."""
        if not self.parts.is_dir():
            return []
        return sorted((p for p in self.parts.iterdir() if PART_NAME.match(p.name)),
                      key=lambda p: (bool(_CHUNK_PART.match(p.name)), p.name))

    def keys(self) -> set[str]:
        """Keys of the finished records (``error`` records are not finished: a resume runs them again)."""
        return {r["key"] for r in self.iter_records() if r.get("kind") != "error"}

    def add(self, record: dict[str, Any]) -> None:
        """Write one finished record (must have a unique ``key``) atomically."""
        self.add_chunk([record])

    def add_chunk(self, records: Sequence[dict[str, Any]]) -> None:
        """Write finished records (each with a unique ``key``) atomically as one part: all or none of them."""
        if not records:
            return
        ordered = sorted(records, key=lambda r: r["key"])
        digest = hashlib.sha1("\n".join(r["key"] for r in ordered).encode("utf-8")).hexdigest()
        name = f"{self._next_sequence():010d}-{digest}.jsonl"
        atomic_write_text(self.parts / name, "".join(dumps(r) + "\n" for r in ordered))

    def _next_sequence(self) -> int:
        """The written order of parts: one more than the last part in the folder (scanned once)."""
        if self._sequence is None:
            found = [int(m.group(1)) for p in self._part_files() if (m := _CHUNK_PART.match(p.name))]
            self._sequence = max(found, default=-1)
        self._sequence += 1
        return self._sequence

    def consolidate(self, read: Callable[[Iterator[dict[str, Any]]], Any] | None = None) -> Path:
        """Merge every record into ``records.jsonl`` atomically (streamed) and remove the parts.

        ``read``, if given, is handed the records in key order as they are written (what
        :meth:`iter_records` would give afterwards), so a caller reads them in the same pass
        instead of reading the file again; the records it leaves unread are written all the same.
        """
        parts = self._part_files()
        with atomic_open(self.path) as fh:  # buffered: one record at a time is held

            def written() -> Iterator[dict[str, Any]]:
                for rec in _merge_runs(self._runs(parts)):
                    fh.write((dumps(rec) + "\n").encode("utf-8"))
                    yield rec

            records = written()
            if read is not None:
                read(records)
            for _ in records:  # what read left
                pass
        for part in parts:
            part.unlink()
        if self.parts.is_dir() and not any(self.parts.iterdir()):
            self.parts.rmdir()
        return self.path

    def reset(self) -> None:
        """Start the run folder's records afresh (a run without --resume)."""
        if self.path.exists():
            self.path.unlink()
        for part in self._part_files():
            part.unlink()
        self._sequence = None


def _sorted_runs(path: Path) -> list[tuple[int, int, int]]:
    """``(start byte, end byte, first line number)`` of each stretch of ``path`` whose keys ascend.

    A file :meth:`RecordStore.consolidate` wrote is one run; two such files put one after the
    other are two. Only the keys are kept while scanning. No file: no run.
    """
    if not path.exists():
        return []
    runs: list[tuple[int, int, int]] = []
    start, start_line, pos, last = 0, 1, 0, None
    with path.open("rb") as fh:
        for i, line in enumerate(fh, start=1):
            if line.strip():
                key = _loads(line, f"{path}: line {i}")["key"]
                if last is not None and key < last:
                    runs.append((start, pos, start_line))
                    start, start_line = pos, i
                last = key
            pos += len(line)
    if pos > start:
        runs.append((start, pos, start_line))
    return runs


def _run_lines(path: Path, start: int, end: int | None, first_line: int) -> Iterator[tuple]:
    """``(key, line number, record, where)`` of the records of ``path`` from byte ``start`` to ``end``
    (None: the end of the file), which must ascend by key. A block is read at a time and the file
    is closed in between, so thousands of runs can be merged with one file open."""
    pos, rest, number, last = start, b"", first_line, None
    while True:
        with path.open("rb") as fh:
            fh.seek(pos)
            block = fh.read(_BLOCK if end is None else min(_BLOCK, end - pos))
        pos += len(block)
        lines = (rest + block).split(b"\n")
        rest = lines.pop() if block else b""
        for line in lines:
            where = f"{path}: line {number}"
            number += 1
            if not line.strip():
                continue
            rec = _loads(line, where)
            if last is not None and rec["key"] < last:
                raise RecordFileError(f"{where} is out of key order (key {rec['key']!r}); parts are written "
                                      "sorted, so the file was changed after hirlbench wrote it")
            last = rec["key"]
            yield rec["key"], number, rec, where
        if not block:
            return


def _ranked(run: Iterator[tuple], rank: int) -> Iterator[tuple]:
    """``run``'s ``(key, number, record, where)`` with its precedence ``rank`` after the key."""
    for key, number, rec, where in run:
        yield key, rank, number, rec, where


def _merge_runs(runs: list[Iterator[tuple]]) -> Iterator[dict[str, Any]]:
    """The records of sorted ``runs`` (given in precedence order) merged in key order, one per key.

    Records of one key arrive together, in precedence order; each must equal the one before it,
    or the one before must be an ``error`` record, which it replaces.
    """
    current: dict[str, Any] | None = None
    source = ""
    ranked = [_ranked(run, rank) for rank, run in enumerate(runs)]
    for key, _rank, _number, rec, where in heapq.merge(*ranked, key=lambda t: t[:3]):
        if current is not None and key == current["key"]:
            if current != rec and current.get("kind") != "error":
                raise RecordConflictError(
                    f"two different records have the key {key!r} ({source} and {where}); "
                    "nothing was merged — keep the run folders apart or remove one of them"
                )
        elif current is not None:
            yield current
        current, source = rec, where
    if current is not None:
        yield current


def dumps(record: dict[str, Any]) -> str:
    """One record as canonical JSON (sorted keys, one line)."""
    return json.dumps(record, sort_keys=True, default=jsonable)


def _loads(text: str | bytes, where: str) -> dict[str, Any]:
    try:
        rec = json.loads(text)
    except json.JSONDecodeError as exc:
        raise RecordFileError(f"{where} is not a JSON record ({exc.msg})") from None
    except UnicodeDecodeError:
        raise RecordFileError(f"{where} is not a JSON record (not UTF-8 text)") from None
    except (RecursionError, ValueError) as exc:  # nested thousands deep; an integer of > 4,300 digits
        reason = "nested too deeply" if isinstance(exc, RecursionError) else " ".join(str(exc).split())[:120]
        raise RecordFileError(f"{where} is not a record hirlbench wrote ({reason})") from None
    if not isinstance(rec, dict) or not isinstance(rec.get("key"), str):
        raise RecordFileError(f"{where} is not a hirlbench record (no 'key')")
    problem = record_shape_problem(rec)
    if problem:
        raise RecordFileError(f"{where} is not a record as hirlbench writes it: {problem} (docs/records.md)")
    return rec


@contextmanager
def atomic_open(path: str | Path) -> Iterator[BinaryIO]:
    """A binary file to write ``path``'s new content into: a temp file in the same folder, synced
    and moved onto ``path`` with ``os.replace`` when the block ends, removed if it raises. Readers
    never see a half-written file; an interrupted write leaves the old one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; results and datasets are meant to be shared
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (:func:`atomic_open`)."""
    with atomic_open(path) as fh:
        fh.write(data)


def atomic_write_text(path: str | Path, text: str) -> None:
    """Text version of :func:`atomic_write_bytes` (UTF-8)."""
    atomic_write_bytes(path, text.encode("utf-8"))


def json_ready(value: Any) -> Any:
    """A plain JSON copy of ``value`` (NumPy values converted by :func:`jsonable`): what a record stores."""
    return json.loads(json.dumps(value, default=jsonable))


def jsonable(obj: Any) -> Any:
    """``json.dumps`` default for NumPy scalars and arrays, sets and tuples (NaN -> null)."""
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return None if np.isnan(obj) else float(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (set, tuple)):
        return list(obj)
    return str(obj)
