"""The study folder: one schema v1 CSV that grows a row per move, and a JSON-lines session log.

``sessions.csv`` is the only data file in the folder, so the folder itself is a dataset that
``hirlbench dataset info|validate``, ``evaluate --dataset`` and ``run --dataset`` accept. Each row
is appended with one ``write`` on an ``O_APPEND`` descriptor and flushed to disk, so a killed
server leaves whole rows only: at most the move being made is lost, and the rows of an unfinished
session are a valid prefix of it. Rows of sessions running side by side may interleave, which
schema v1 allows. ``sessions.jsonl`` records each session's start and end (settings, seed,
outcome, validation).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import threading
from pathlib import Path
from typing import Any, Iterable

import pandas as pd

from hirlbench.data.errors import DatasetError
from hirlbench.data.schema import REQUIRED_COLUMNS
from hirlbench.data.validate import load_dataset

DATA_FILE = "sessions.csv"
LOG_FILE = "sessions.jsonl"
#: extra columns (schema v1 keeps them as they are): on feedback rows, seconds from showing the
#: judged move to the key press (the schema's optional ``reaction_delay_s``, empty elsewhere), and
#: the wall-clock time of every move (Unix s)
EXTRA_COLUMNS: tuple[str, ...] = ("reaction_delay_s", "wall_time")
COLUMNS: tuple[str, ...] = (*REQUIRED_COLUMNS, *EXTRA_COLUMNS)


class StudyFolderError(Exception):
    """The output folder cannot hold this study (one sentence)."""


def _cell(value: Any) -> Any:
    if value is None:
        return ""
    if isinstance(value, float):
        if math.isnan(value):
            return ""
        return repr(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    return value


class Recorder:
    """Appends rows to ``DIR/sessions.csv`` and events to ``DIR/sessions.jsonl`` (thread-safe)."""

    def __init__(self, out: str | os.PathLike[str], known_tasks: Iterable[str]) -> None:
        self.out = Path(out)
        self.known_tasks = tuple(known_tasks)
        if self.out.exists() and not self.out.is_dir():
            raise StudyFolderError(f"--out {str(self.out)!r} is a file, not a folder")
        self.out.mkdir(parents=True, exist_ok=True)
        self.path = self.out / DATA_FILE
        self.log_path = self.out / LOG_FILE
        others = sorted(p.name for p in [*self.out.glob("*.parquet"), *self.out.glob("*.csv")] if p != self.path)
        if others:
            raise StudyFolderError(
                f"--out {str(self.out)!r} already holds another data file ({', '.join(others)}); "
                f"a study folder has exactly one, {DATA_FILE}: choose a new folder"
            )
        self._lock = threading.Lock()
        self.participants: set[str] = set()
        self.session_ids: set[str] = set()
        if self.path.exists() and self.path.stat().st_size > 0:
            with self.path.open(encoding="utf-8") as fh:
                header = fh.readline().rstrip("\n").split(",")
                has_rows = bool(fh.readline())
            if tuple(header) != COLUMNS:
                raise StudyFolderError(
                    f"{self.path} was not written by hirlbench teach (its columns differ); choose a new folder"
                )
            if not has_rows:
                return
            try:
                frame = load_dataset(self.path, known_tasks=self.known_tasks)
            except DatasetError as exc:
                raise StudyFolderError(f"cannot continue the study in {str(self.out)!r}: {exc}") from None
            self.participants = set(frame["participant_id"])
            self.session_ids = set(frame["session_id"])
        else:
            self._write(",".join(COLUMNS) + "\n")

    def _write(self, text: str) -> None:
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, text.encode("utf-8"))  # one write per row: never half a row on disk
            os.fsync(fd)
        finally:
            os.close(fd)

    def append(self, row: dict[str, Any]) -> None:
        """Write one row (schema columns plus :data:`EXTRA_COLUMNS`, missing extras empty)."""
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerow([_cell(row.get(c)) for c in COLUMNS])
        with self._lock:
            self._write(buf.getvalue())
            self.participants.add(str(row["participant_id"]))
            self.session_ids.add(str(row["session_id"]))

    def log(self, event: dict[str, Any]) -> None:
        """Append one JSON line to the session log."""
        line = json.dumps(event, default=str, sort_keys=True) + "\n"
        with self._lock:
            with self.log_path.open("a", encoding="utf-8") as fh:
                fh.write(line)
                fh.flush()
                os.fsync(fh.fileno())

    def session_rows(self, session_id: str) -> pd.DataFrame:
        """Validate the whole data file with the dataset validator; return ``session_id``'s rows.

        Raises :class:`~hirlbench.data.errors.DatasetError` if the file breaks a schema v1 rule.
        """
        with self._lock:
            frame = load_dataset(self.path, known_tasks=self.known_tasks)
        return frame[frame["session_id"] == session_id].reset_index(drop=True)


def stopped_sessions(data_path: str | os.PathLike[str]) -> dict[str, str] | None:
    """Sessions of a ``hirlbench teach`` folder that did not run to their end: session id -> why.

    Read from the folder's session log (:data:`LOG_FILE`, next to ``data_path``): a session that
    was stopped (server stopped, page closed) or failed has a ``session_ended`` event saying so;
    one that started and never ended (a killed server) is ``"unfinished"``. None when the folder
    has no session log (not a teach folder).
    """
    log = Path(data_path).parent / LOG_FILE if not Path(data_path).is_dir() else Path(data_path) / LOG_FILE
    if not log.is_file():
        return None
    started: dict[str, None] = {}
    ended: dict[str, str] = {}
    with log.open(encoding="utf-8", errors="replace") as fh:
        for line in fh:
            try:
                event = json.loads(line)
            except ValueError:
                continue  # a line cut by a crash: the session it would end counts as unfinished
            sid = event.get("session_id") if isinstance(event, dict) else None
            if not isinstance(sid, str):
                continue
            if event.get("event") == "session_started":
                started[sid] = None
            elif event.get("event") == "session_ended":
                ended[sid] = str(event.get("ended"))
    return {sid: ("unfinished" if sid not in ended else ended[sid]) for sid in started
            if ended.get(sid) != "finished"}


def count_stopped(stats: dict[str, Any], frame: pd.DataFrame, data_path: str | os.PathLike[str]) -> dict[str, Any]:
    """``dataset info``'s summary with a teach folder's stopped sessions counted apart from Time.

    Adds ``sessions_stopped`` (and ``outcomes["Stopped"]``, ``per_task[task]["stopped"]``); a
    stopped session's rows end at the stop, so its derived outcome (Time) is taken off
    ``outcomes["Time"]`` and off its task's ``time``. Unchanged elsewhere.
    """
    stopped = stopped_sessions(data_path)
    if stopped is None:
        return stats
    from hirlbench.data.summary import session_table

    table = session_table(frame) if len(frame) else None
    ids = set() if table is None else {sid for sid, out in zip(table["session_id"], table["outcome"])
                                       if sid in stopped and out == "Time"}
    stats = dict(stats)
    outcomes = dict(stats.get("outcomes", {}))
    outcomes["Time"] = outcomes.get("Time", 0) - len(ids)
    outcomes["Stopped"] = len(ids)
    stats["outcomes"] = outcomes
    stats["sessions_stopped"] = len(ids)
    if table is not None and "per_task" in stats:  # each task's Time count without its stopped sessions
        per_task = {}
        for task, entry in stats["per_task"].items():
            n = sum(1 for sid, t in zip(table["session_id"], table["task"]) if sid in ids and str(t) == task)
            per_task[task] = {**entry, "time": entry["time"] - n, "stopped": n}
        stats["per_task"] = per_task
    stats["stopped_sessions"] = {sid: stopped[sid] for sid in sorted(ids)}
    return stats
