"""Step-level records: every row of every session, in the dataset schema's row form (docs/records.md).

A run folder's ``steps/`` holds one Parquet file per worker job, ``steps/<sha1 of the job's session
keys>.parquet``: the schema-v1 rows (docs/dataset-schema.md) of its sessions, sorted by session,
with one more column, ``record_key``, the key of the session's record. The run also writes the
people's rows of every task it judges against, ``steps/human-<sha1 of the human record's key>.parquet``
(``record_key`` = the session id). People and simulated teachers are then featurised by one
function (:func:`hirlbench.data.events.event_table`) for the conditional realism test.

Files are written atomically (zstd Parquet, :func:`hirlbench.data.io.write_table`); a job run
again (``--resume`` of failed sessions) writes the same name, so nothing is read twice.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
import pandas as pd

STEPS_DIR = "steps"
KEY = "record_key"
#: sessions of one leaderboard row whose events are read: those with a session index below this
#: (the classifier test's documented subsample; every fold is represented alike)
MAX_EVENT_SESSIONS = 2000


def _digest(text: str) -> str:
    return hashlib.sha1(text.encode("utf-8")).hexdigest()


def job_file(folder: str | Path, keys: Sequence[str]) -> Path:
    """Where the step rows of a job with these session keys go."""
    return Path(folder) / STEPS_DIR / f"{_digest(chr(10).join(sorted(keys)))}.parquet"


def human_file(folder: str | Path, human_key: str) -> Path:
    """Where the people's rows of the ``human`` record ``human_key`` go."""
    return Path(folder) / STEPS_DIR / f"human-{_digest(human_key)}.parquet"


def write_job_steps(folder: str | Path, keys: Sequence[str], frames: Sequence[pd.DataFrame | None]) -> Path | None:
    """Write one job's rows (one frame per session, ``None`` for a failed one) under the sessions' keys."""
    from hirlbench.data.io import write_table

    parts = [f.assign(**{KEY: k}) for k, f in zip(keys, frames) if f is not None and len(f)]
    if not parts:
        return None
    path = job_file(folder, keys)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_table(pd.concat(parts, ignore_index=True), path)
    return path


def write_human_steps(folder: str | Path, human_key: str, rows: pd.DataFrame) -> Path:
    """Write the people's rows of one ``human`` record (``record_key`` = session id)."""
    from hirlbench.data.io import write_table
    from hirlbench.data.schema import REQUIRED_COLUMNS

    path = human_file(folder, human_key)
    path.parent.mkdir(parents=True, exist_ok=True)
    frame = rows[list(REQUIRED_COLUMNS)].copy()
    frame[KEY] = frame["session_id"].astype(str)
    write_table(frame.reset_index(drop=True), path)
    return path


def clear_steps(folder: str | Path) -> None:
    """Remove the step files of an earlier run (a run without ``--resume`` starts afresh)."""
    steps = Path(folder) / STEPS_DIR
    if steps.is_dir():
        for path in steps.glob("*.parquet"):
            path.unlink()


def _optimal(task: str, cache: dict[str, Any]) -> Mapping[str, frozenset[int]] | None:
    if task not in cache:
        from hirlbench.data.judge import optimal_moves
        from hirlbench.plugin.manager import get_registry

        cache[task] = optimal_moves(get_registry(), [task]).get(task)
    return cache[task]


def _events_of(path: Path, wanted: set[str] | None, cache: dict[str, Any]) -> dict[str, np.ndarray]:
    """``{record_key: events array}`` of the sessions of one steps file (only ``wanted`` keys, if given)."""
    from hirlbench.data.events import EVENT_COLUMNS, EVENT_FEATURES, event_table

    frame = pd.read_parquet(path, columns=[KEY, "task", *EVENT_COLUMNS])
    if wanted is not None:
        frame = frame[frame[KEY].isin(wanted)]
    out: dict[str, np.ndarray] = {}
    for task, rows in frame.groupby("task", sort=True):
        ev = event_table(rows, _optimal(str(task), cache), key=KEY)
        keys = ev[KEY].to_numpy()
        values = ev[list(EVENT_FEATURES)].to_numpy(dtype=np.float32)
        cuts = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1], True])
        for a, b in zip(cuts[:-1], cuts[1:]):
            out[str(keys[a])] = values[a:b]
    return out


def _by_key(sessions: Iterable[dict[str, Any]], max_sessions: int | None) -> dict[str, dict]:
    """``{key: session}`` of the sessions whose index (the key's last field) is below ``max_sessions``."""
    out: dict[str, dict] = {}
    for s in sessions:
        key = str(s.get("key", ""))
        tail = key.rsplit("|", 1)[-1]
        if max_sessions is not None and tail.isdigit() and int(tail) >= max_sessions:
            continue
        out[key] = s
    return out


def attach_events(folder: str | Path, sessions: Iterable[dict[str, Any]], humans: Iterable[dict[str, Any]],
                  max_sessions: int | None = None) -> int:
    """Give each session dict (``key`` set) and each human record's sessions their ``events`` from
    the folder's step files; returns how many sessions got events. Sessions whose index (the
    key's last field) is ``max_sessions`` or more are left without (the test's documented cap)."""
    cache: dict[str, Any] = {}
    return _attach(folder, sessions, humans, max_sessions, "events",
                   lambda path, wanted: _events_of(path, wanted, cache))


def _attach(folder: str | Path, sessions: Iterable[dict[str, Any]], humans: Iterable[dict[str, Any]],
            max_sessions: int | None, field: str, read: Any) -> int:
    """Set ``field`` of every session (and every human record's session) to what ``read(path,
    wanted keys or None)`` gives for it from the folder's step files; how many got one."""
    steps = Path(folder) / STEPS_DIR
    if not steps.is_dir():
        return 0
    by_key = _by_key(sessions, max_sessions)
    n = 0
    for path in sorted(steps.glob("*.parquet")):
        if path.name.startswith("human-"):
            continue
        for key, value in read(path, set(by_key)).items():
            if key in by_key:
                by_key[key][field] = value
                n += 1
    for rec in humans:
        path = human_file(folder, str(rec.get("key", "")))
        if not path.exists():
            continue
        found = read(path, None)
        for s in rec.get("sessions") or []:
            value = found.get(str(s.get("session_id")))
            if value is not None:
                s[field] = value
                n += 1
    return n


def attach_steps(folder: str | Path, sessions: Iterable[dict[str, Any]], humans: Iterable[dict[str, Any]],
                 max_sessions: int | None = None) -> int:
    """Give each session dict (``key`` set) and each human record's sessions their ``steps``: their
    rows of the folder's step files as a DataFrame in the dataset row form (``record_key`` dropped),
    which a metric declared ``MetricSpec(inputs="session")`` reads. Returns how many sessions got
    them. As for :func:`attach_events`, sessions whose index is ``max_sessions`` or more are left
    without (their metric value is NaN and left out of the row's mean and interval)."""
    return _attach(folder, sessions, humans, max_sessions, "steps", _rows_of)


def _rows_of(path: Path, wanted: set[str] | None) -> dict[str, pd.DataFrame]:
    """``{record_key: its rows}`` of one steps file (only ``wanted`` keys, if given)."""
    frame = pd.read_parquet(path)
    if wanted is not None:
        frame = frame[frame[KEY].isin(wanted)]
    return {str(k): rows.drop(columns=KEY).reset_index(drop=True) for k, rows in frame.groupby(KEY, sort=False)}
