"""Run records: JSON lines, written atomically, resumable (docs/records.md).

A run folder holds ``records.jsonl``: one ``session`` record per (teacher, task, session index),
one ``predictive`` record per (teacher, protocol) and one ``human`` record per (dataset, task)
with the held-out participants' sessions that realism is judged against. Every record carries
the provenance fields. Appending is atomic per record batch: the file is rewritten to a temp
file and renamed, so an interrupted run never leaves a broken line; ``--resume`` skips records
whose ``key`` is already present.
"""

from __future__ import annotations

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
from typing import Any, BinaryIO, Iterator

import numpy as np
import pandas as pd

from hirlbench.errors import HirlbenchError, RecordConflictError

RECORD_SCHEMA_VERSION = 1
RECORDS_FILE = "records.jsonl"
_PACKAGES = (
    "numpy", "pandas", "scikit-learn", "imbalanced-learn", "xgboost-cpu", "gymnasium", "panda-gym",
    "pybullet", "onnxruntime", "skl2onnx", "optuna", "pluggy",
)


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
    n = len(rows)
    if n == 0:
        return {"demo_progress": [], "feedback_progress": [], "feedback_gaps": [], "demonstrations": 0, "feedback": 0}
    t = rows["t_session"].to_numpy(dtype=float)
    length = float(t.max()) if t.max() > 0 else 1.0
    label = rows["label"].to_numpy()
    demo_id = rows["demo_id"].astype("string").fillna("").to_numpy(dtype=object)
    episode = rows["episode"].to_numpy()
    is_demo = label == "demonstration"
    starts = is_demo.copy()  # a demonstration row that does not continue the previous row's
    starts[1:] &= ~((demo_id[1:] == demo_id[:-1]) & (episode[1:] == episode[:-1]) & is_demo[:-1])
    fb = label == "feedback"
    return {
        "demo_progress": np.round(t[starts] / length, 4).tolist(),
        "feedback_progress": np.round(t[fb] / length, 4).tolist(),
        "feedback_gaps": np.round(np.diff(t[fb]), 4).tolist(),
        "demonstrations": int(starts.sum()),
        "feedback": int(fb.sum()),
    }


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


_PART_NAME = re.compile(r"^[0-9a-f]{40}\.json$")


class RecordFileError(HirlbenchError, ValueError):
    """A records file or part that is not a hirlbench record."""


class RecordStore:
    """The records of one run folder.

    Each finished record is written at once as its own file ``parts/<hash of key>.json``
    (temp file + rename, so a kill leaves only whole records); :meth:`consolidate` merges them
    into ``records.jsonl`` (sorted by key, written atomically). ``--resume`` skips the keys
    already present in either.
    """

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        self.path = self.folder / RECORDS_FILE
        self.parts = self.folder / "parts"

    def _part_path(self, key: str) -> Path:
        import hashlib

        return self.parts / (hashlib.sha1(key.encode("utf-8")).hexdigest() + ".json")

    def read(self) -> list[dict[str, Any]]:
        """All records, sorted by key (an unreadable record is an error naming its file).

        A key held by two different records is a :class:`RecordConflictError` (nothing is
        dropped silently), except that a part replaces an ``error`` record of its key (a
        failed session run again).
        """
        by_key: dict[str, dict] = {}
        where: dict[str, str] = {}

        def put(rec: dict, source: str) -> None:
            key = rec["key"]
            old = by_key.get(key)
            if old is not None and old != rec and old.get("kind") != "error":
                raise RecordConflictError(
                    f"two different records have the key {key!r} ({where[key]} and {source}); "
                    "nothing was merged — keep the run folders apart or remove one of them"
                )
            by_key[key], where[key] = rec, source

        if self.path.exists():
            with self.path.open(encoding="utf-8") as fh:
                for i, line in enumerate(fh, start=1):
                    if line.strip():
                        put(_loads(line, f"{self.path}: line {i}"), f"{self.path}: line {i}")
        for part in self._part_files():
            put(_loads(part.read_text(encoding="utf-8"), str(part)), str(part))
        return [by_key[k] for k in sorted(by_key)]

    def _part_files(self) -> list[Path]:
        """The parts this store wrote (``<sha1>.json``; other files in ``parts/`` are left alone)."""
        if not self.parts.is_dir():
            return []
        return sorted(p for p in self.parts.glob("*.json") if _PART_NAME.match(p.name))

    def keys(self) -> set[str]:
        """Keys of the finished records (``error`` records are not finished: a resume runs them again)."""
        return {r["key"] for r in self.read() if r.get("kind") != "error"}

    def add(self, record: dict[str, Any]) -> None:
        """Write one finished record (must have a unique ``key``) atomically."""
        atomic_write_text(self._part_path(record["key"]), dumps(record))

    def consolidate(self) -> Path:
        """Merge every record into ``records.jsonl`` atomically and remove the parts."""
        records = self.read()
        atomic_write_text(self.path, "".join(dumps(r) + "\n" for r in records))
        for part in self._part_files():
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


def dumps(record: dict[str, Any]) -> str:
    """One record as canonical JSON (sorted keys, one line)."""
    return json.dumps(record, sort_keys=True, default=jsonable)


def _loads(text: str, where: str) -> dict[str, Any]:
    try:
        rec = json.loads(text)
    except json.JSONDecodeError as exc:
        raise RecordFileError(f"{where} is not a JSON record ({exc.msg})") from None
    if not isinstance(rec, dict) or "key" not in rec:
        raise RecordFileError(f"{where} is not a hirlbench record (no 'key')")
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
