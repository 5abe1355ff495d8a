"""Validate a dataset file in bounded memory: blocks of whole sessions (``hirlbench dataset validate``).

The file is read in chunks (Parquet record batches, CSV chunks of :data:`CHUNK_ROWS` rows). The
rows of the last session of a chunk are carried over to the next one, so every block that is
validated holds whole sessions, and the rules of schema v1 (all of which look at one row or at
the rows of one session) give the same verdict as on the whole file. Memory is bounded by one
chunk plus one session, and the ids of finished sessions.

The first block that breaks a rule is reported (row numbers as in the file; the message says
how many rows had been read). A file whose sessions are not contiguous (a session id that comes
back after other sessions) cannot be split this way; it is validated whole, in memory, instead.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

import pandas as pd

from hirlbench.data.errors import DatasetError
from hirlbench.data.io import _SNIFF_BYTES, CSV_OPTIONS, _check_file, _one_line, csv_errors, refuse_binary, table_format

CHUNK_ROWS = 100_000
SESSION = "session_id"


def _parquet_chunks(path: Path, rows: int, progress: Callable[[int, int], None]) -> Iterator[pd.DataFrame]:
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        pf = pq.ParquetFile(path)
        total = pf.metadata.num_rows
        done = 0
        for batch in pf.iter_batches(batch_size=rows):
            frame = pa.Table.from_batches([batch]).to_pandas()
            done += len(frame)
            progress(done, total)
            yield frame
    except (pa.ArrowException, OSError, ValueError) as exc:
        raise DatasetError(f"Dataset file {path} is not a readable Parquet file ({_one_line(exc)}).") from exc


def _csv_chunks(path: Path, rows: int, progress: Callable[[int, int], None]) -> Iterator[pd.DataFrame]:
    total = path.stat().st_size
    with path.open("rb") as fh:
        refuse_binary(path, fh.read(_SNIFF_BYTES))
        fh.seek(0)
        with csv_errors(path):
            for frame in pd.read_csv(fh, chunksize=rows, **CSV_OPTIONS):
                progress(min(fh.tell(), total), total)
                yield frame


class _NotContiguous(Exception):
    pass


def validate_file(
    path: str | Path,
    known_tasks: Iterable[str] | None = None,
    *,
    chunk_rows: int = CHUNK_ROWS,
    on_progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Validate ``path`` block by block; returns ``rows``, ``participants``, ``sessions``, ``tasks``, ``blocks``.

    ``on_progress(done, total)``: rows (Parquet) or bytes (CSV) read so far. Raises
    :class:`DatasetError` like :func:`hirlbench.data.validate.load_dataset`.
    """
    from hirlbench.data.validate import load_dataset, validate_block

    p = Path(path)
    _check_file(p)
    fmt = table_format(p)
    progress = on_progress or (lambda done, total: None)
    chunks = _parquet_chunks(p, chunk_rows, progress) if fmt == "parquet" else _csv_chunks(p, chunk_rows, progress)
    numbering = "csv" if fmt == "csv" else "row"
    known = tuple(known_tasks) if known_tasks is not None else None
    stats: dict[str, Any] = {"rows": 0, "participants": set(), "sessions": set(), "tasks": set(), "blocks": 0}
    finished: set[str] = set()
    carry: pd.DataFrame | None = None
    base = 0  # file row of the block's first row

    def check(block: pd.DataFrame) -> None:
        nonlocal base
        if numbering == "csv":
            span = f"rows of lines {base + 2:,}-{base + len(block) + 1:,}"
        else:
            span = f"rows of rows {base:,}-{base + len(block) - 1:,}"
        if SESSION not in block.columns:  # the schema check names the missing column (issue 25: was a KeyError)
            validate_block(block, str(p), known, numbering=numbering, offset=base, span=span)
        ids = block[SESSION].astype("str")
        if finished.intersection(ids.unique()):
            raise _NotContiguous()
        typed = validate_block(block, str(p), known, numbering=numbering, offset=base, span=span)
        stats["rows"] += len(typed)
        stats["blocks"] += 1
        stats["participants"].update(typed["participant_id"].unique().tolist())
        stats["tasks"].update(typed["task"].unique().tolist())
        new = set(typed[SESSION].unique().tolist())
        stats["sessions"].update(new)
        finished.update(new)
        base += len(block)

    try:
        for chunk in chunks:
            block = chunk if carry is None else pd.concat([carry, chunk], ignore_index=True)
            if SESSION not in block.columns or len(block) == 0:
                carry = block
                continue
            last = block[SESSION].iloc[-1]
            tail = (block[SESSION] == last).to_numpy()
            start = len(block) - int(tail[::-1].argmin()) if not tail.all() else 0
            if start == 0:  # one session so far: keep reading
                carry = block
                continue
            check(block.iloc[:start].reset_index(drop=True))
            carry = block.iloc[start:].reset_index(drop=True)
        if carry is not None:
            check(carry)
        elif stats["rows"] == 0:
            load_dataset(p, known_tasks=known)  # an empty table: the in-memory message
    except _NotContiguous:
        frame = load_dataset(p, known_tasks=known)
        return {
            "rows": len(frame), "participants": frame["participant_id"].nunique(),
            "sessions": frame[SESSION].nunique(), "tasks": sorted(frame["task"].unique()),
            "blocks": 1, "in_memory": True,
        }
    return {
        "rows": stats["rows"], "participants": len(stats["participants"]), "sessions": len(stats["sessions"]),
        "tasks": sorted(stats["tasks"]), "blocks": stats["blocks"], "in_memory": False,
    }
