"""The output folder of a run: checked before anything is written, then locked while in use.

:func:`check_output_folder` changes nothing on disk: it refuses a path that is a file, a folder
that cannot be written (permissions, read-only filesystem), a folder that another run holds,
and a folder with files hirlbench did not write (unless ``force``). A folder is hirlbench's when
it holds the marker file :data:`MARKER` (written on first use), or when it is empty, or when it
holds only hirlbench's own file names and its ``records.jsonl`` starts with a hirlbench record
(a run folder from before the marker existed).

:class:`FolderLock` is one lock per folder: ``fcntl.flock`` on :data:`LOCK_NAME`, which the OS
releases when the holder dies (a ``kill -9`` leaves no stale lock). The lock file records the
holder (pid, host, start time, command) so a refused run can name it. The file is never
deleted: deleting a lock file lets two processes lock two different files.
"""

from __future__ import annotations

import json
import os
import re
import socket
import sys
import time
from pathlib import Path
from typing import Any

from hirlbench.errors import OutputFolderError
from hirlbench.run.records import TEMP_RE

MARKER = ".hirlbench-folder.json"
LOCK_NAME = ".hirlbench.lock"
#: what hirlbench writes into a run folder (a folder with only these is hirlbench's)
OWN_NAMES = frozenset({
    "records.jsonl", "parts", "steps", "leaderboard.md", "leaderboard.csv", "leaderboard.json",
    "leaderboard.html", "fig4.png", "fig5.png", MARKER, LOCK_NAME,
    ".hirlbench-staging", ".hirlbench-swap.json",  # hirlbench.staging: a run not yet swapped in
})

#: the parts ``results.RecordStore`` writes (``results.PART_NAME``; kept here so the CLI starts without pandas)
_PART_RE = re.compile(r"^[0-9a-f]{40}\.json$|^([0-9]{10})-[0-9a-f]{40}\.jsonl$")


def _holder() -> dict[str, Any]:
    return {
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "started": time.strftime("%Y-%m-%d %H:%M:%S", time.localtime()),
        "command": " ".join(["hirlbench", *sys.argv[1:]])[:300],
    }


def describe_holder(text: str) -> str:
    """The lock file's holder as words: 'pid 123 on host h since 2026-01-01 10:00:00 (`hirlbench run ...`)'."""
    try:
        h = json.loads(text)
        return f"pid {h['pid']} on host {h['host']} since {h['started']} (`{h['command']}`)"
    except (ValueError, KeyError, TypeError):
        return "another process"


def _existing_ancestor(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _writable(folder: Path) -> str | None:
    """Why ``folder`` (an existing directory) cannot be written into, or None."""
    try:
        if os.statvfs(folder).f_flag & os.ST_RDONLY:
            return "is on a read-only filesystem"
    except (OSError, AttributeError):
        pass
    if not os.access(folder, os.W_OK | os.X_OK):
        return "is not writable by this user"
    return None


def foreign_entries(folder: Path) -> list[str]:
    """Names in ``folder`` that hirlbench did not write ([] when it holds the marker)."""
    if not folder.is_dir() or (folder / MARKER).is_file():
        return []
    names = sorted(p.name for p in folder.iterdir())
    foreign = [n for n in names if n not in OWN_NAMES and not TEMP_RE.match(n)]
    parts = folder / "parts"
    if parts.is_dir():
        foreign += [f"parts/{p.name}" for p in sorted(parts.iterdir())
                    if not (_PART_RE.match(p.name) or TEMP_RE.match(p.name))]
    elif parts.exists():
        foreign.append("parts")
    if not foreign and (folder / "records.jsonl").is_file() and not _looks_like_records(folder / "records.jsonl"):
        foreign.append("records.jsonl")
    if not foreign and names and not (folder / "records.jsonl").is_file() and not parts.is_dir():
        foreign = [n for n in names if n not in (LOCK_NAME,) and not TEMP_RE.match(n)]  # tables with no records
    return foreign


def _looks_like_records(path: Path) -> bool:
    try:
        with path.open("rb") as fh:
            first = fh.readline(1 << 20)
    except OSError:
        return False
    if not first.strip():
        return path.stat().st_size == 0 or not first
    try:
        rec = json.loads(first)
    except (ValueError, RecursionError):
        return False
    return isinstance(rec, dict) and "key" in rec and "schema_version" in rec


def check_output_folder(out: str | Path, *, force: bool = False, what: str = "--out") -> Path:
    """Refuse an unusable output folder with one sentence; writes nothing. Returns the path."""
    out = Path(out)
    if out.is_symlink() and not out.exists():
        raise OutputFolderError(f"{what} {str(out)!r} is a symbolic link to {os.readlink(out)!r}, which does not exist; "
                                "create the folder it points to, or choose another folder")
    if out.exists() and not out.is_dir():
        raise OutputFolderError(f"{what} {str(out)!r} is a file, not a folder; choose a folder for the results")
    base = _existing_ancestor(out)
    if not base.is_dir():
        raise OutputFolderError(f"{what} {str(out)!r} cannot be created: {str(base)!r} is not a folder")
    why = _writable(base)
    if why:
        where = "" if base == out.absolute() else f" (its existing parent {str(base)!r})"
        raise OutputFolderError(f"{what} {str(out)!r}{where} {why}; choose another folder")
    if out.is_dir():
        foreign = foreign_entries(out)
        if foreign and not force:
            shown = ", ".join(foreign[:3]) + (f" and {len(foreign) - 3} more" if len(foreign) > 3 else "")
            raise OutputFolderError(
                f"{what} {str(out)!r} holds files hirlbench did not write ({shown}); "
                "choose an empty or new folder, or pass --force to write into it anyway"
            )
        holder = FolderLock(out).holder()
        if holder is not None:
            raise OutputFolderError(f"{what} {str(out)!r} is in use by another hirlbench run: {holder}")
    return out


class FolderLock:
    """An exclusive, non-blocking lock on one output folder (context manager)."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        self.path = self.folder / LOCK_NAME
        self._fd: int | None = None

    def holder(self) -> str | None:
        """Who holds the lock now (words), or None when it is free. Writes nothing."""
        import fcntl

        try:
            fd = os.open(self.path, os.O_RDONLY)
        except OSError:
            return None
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
            except OSError:
                return describe_holder(self.path.read_text(encoding="utf-8", errors="replace"))
            fcntl.flock(fd, fcntl.LOCK_UN)
            return None
        finally:
            os.close(fd)

    def acquire(self) -> "FolderLock":
        import fcntl

        self.folder.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            text = self.path.read_text(encoding="utf-8", errors="replace")
            raise OutputFolderError(
                f"output folder {str(self.folder)!r} is in use by another hirlbench run: {describe_holder(text)}"
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, json.dumps(_holder()).encode())
        self._fd = fd
        return self

    def release(self) -> None:
        import fcntl

        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> "FolderLock":
        return self.acquire()

    def __exit__(self, *exc: Any) -> None:
        self.release()


def claim(folder: str | Path) -> None:
    """Mark ``folder`` as hirlbench's (call with the lock held) and remove temp files of killed runs."""
    folder = Path(folder)
    marker = folder / MARKER
    if not marker.is_file():
        from hirlbench.run.records import atomic_write_text

        atomic_write_text(marker, json.dumps({"written_by": "hirlbench", "what": "a hirlbench output folder"}) + "\n")
    from hirlbench.run.staging import STAGING_NAME, recover

    recover(folder)
    clean_temp_files(folder)
    clean_temp_files(folder / STAGING_NAME)


def clean_temp_files(folder: str | Path) -> list[Path]:
    """Delete ``.<name>.<random>.tmp`` files left by a killed run (call with the lock held)."""
    folder = Path(folder)
    removed = []
    for where in (folder, folder / "parts", folder / "steps"):
        if where.is_dir():
            for p in where.iterdir():
                if p.is_file() and TEMP_RE.match(p.name):
                    p.unlink(missing_ok=True)
                    removed.append(p)
    return removed
