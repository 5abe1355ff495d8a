"""A run without ``--resume`` is written beside the previous one and swapped in when it finishes.

Issue 25, item 1: a mistaken or interrupted command must never cost the user their last results.
A fresh run (no ``--resume``) writes its parts, ``records.jsonl`` and leaderboard into
``<out>/.hirlbench-staging/``; the previous ``records.jsonl``, parts and tables stay untouched
until :meth:`Staging.commit`, which runs only once the new records are merged and the leaderboard
is written. Until then an interrupt, a fault (disk full) or a refused run leaves the folder's
results byte-identical, and ``--resume`` continues the interrupted run in the staging folder.

The swap is a few renames; it is made all-or-nothing by a journal: :data:`SWAP_JOURNAL` is
written (atomically) first, naming what moves, and :func:`recover` — called by
:func:`hirlbench.run.outdir.claim` under the folder's lock — finishes a swap that a kill interrupted.
Every step is idempotent, so a swap interrupted any number of times ends the same.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

STAGING_NAME = ".hirlbench-staging"
SWAP_JOURNAL = ".hirlbench-swap.json"
STEPS = "steps"  #: hirlbench.run.steps' folder of session rows (moved as a whole)
#: what a run writes that the swap replaces, in the order it is moved (the records first)
OUTPUTS = ("records.jsonl", "leaderboard.json", "leaderboard.csv", "leaderboard.md", "leaderboard.html",
           "fig4.png", "fig5.png")


class Staging:
    """The staging folder of one run folder ``out`` (use with the folder's lock held)."""

    def __init__(self, out: str | Path):
        self.out = Path(out)
        self.folder = self.out / STAGING_NAME

    def pending(self) -> bool:
        """Whether a run without ``--resume`` was started here and not swapped in (interrupted, or
        failed before its first record was written): ``--resume`` continues that run."""
        return self.folder.is_dir()

    def start(self) -> Path:
        """An empty staging folder for a fresh run (an interrupted fresh run's leftovers are dropped)."""
        if self.folder.exists():
            shutil.rmtree(self.folder)
        self.folder.mkdir(parents=True)
        return self.folder

    def commit(self, records: Path, board: dict[str, Any] | None = None) -> tuple[Path, dict[str, Any] | None]:
        """Swap the finished run in: its outputs replace the folder's, the old parts are dropped.

        ``records`` and ``board`` (the leaderboard's result: name -> path) name files in the
        staging folder; returns them as they are named after the swap, in the run folder.
        """
        from hirlbench.run.records import atomic_write_text

        names = [n for n in OUTPUTS if (self.folder / n).is_file()]
        if (self.folder / STEPS).is_dir():
            names.append(STEPS)
        if "records.jsonl" not in names:
            raise RuntimeError(f"{self.folder}: a staged run is committed only after its records are merged")
        atomic_write_text(self.out / SWAP_JOURNAL, json.dumps({"move": names}) + "\n")
        _finish_swap(self.out)

        def moved(value: Any) -> Any:
            return self.out / value.name if isinstance(value, Path) and value.parent == self.folder else value

        return moved(Path(records)), None if board is None else {k: moved(v) for k, v in board.items()}


def recover(out: str | Path) -> str | None:
    """Finish a swap a kill interrupted (call with the lock held); what was done, in words, or None."""
    out = Path(out)
    journal = out / SWAP_JOURNAL
    if not journal.is_file():
        return None
    _finish_swap(out)
    return "finished swapping in the previous run, which was stopped while its results were moved into place"


def _finish_swap(out: Path) -> None:
    staging = out / STAGING_NAME
    journal = out / SWAP_JOURNAL
    try:
        names = json.loads(journal.read_text(encoding="utf-8"))["move"]
    except (OSError, ValueError, KeyError, TypeError):
        names = [n for n in OUTPUTS if (staging / n).is_file()] + ([STEPS] if (staging / STEPS).is_dir() else [])
    from hirlbench.run.records import PART_NAME, TEMP_RE

    parts = out / "parts"
    if parts.is_dir():  # parts of an interrupted --resume of the old records: superseded (other files stay)
        for part in parts.iterdir():
            if part.is_file() and (PART_NAME.match(part.name) or TEMP_RE.match(part.name)):
                part.unlink()
        if not any(parts.iterdir()):
            parts.rmdir()
    for name in names:
        src = staging / name
        if src.is_file():
            os.replace(src, out / name)
    if STEPS in names:  # the session rows of the staged run replace the old run's
        if (staging / STEPS).is_dir():
            if (out / STEPS).exists():
                shutil.rmtree(out / STEPS)
            os.replace(staging / STEPS, out / STEPS)
    elif (out / STEPS).is_dir():  # the new run wrote none: the old run's rows are not its
        shutil.rmtree(out / STEPS)
    for name in OUTPUTS:  # the old run's tables the new run did not write are not the new run's
        if name not in names and (out / name).is_file():
            (out / name).unlink()
    _sync_dir(out)
    if staging.exists():
        shutil.rmtree(staging)
    journal.unlink(missing_ok=True)
    _sync_dir(out)


def _sync_dir(folder: Path) -> None:
    """Make the renames in ``folder`` durable (best effort: not every filesystem syncs folders)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
