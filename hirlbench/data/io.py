"""Reading and writing dataset tables: Parquet or CSV, atomic and deterministic writes, checksums.

:func:`read_table` turns every way a file can fail to be a table (missing, a directory, empty,
binary junk, not UTF-8, malformed CSV, broken Parquet) into a :class:`DatasetError` whose text
is one sentence naming the file. It does not check the schema: that is
:func:`hirlbench.data.validate.load_dataset`'s job.
"""

from __future__ import annotations

import hashlib
import os
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Literal

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from hirlbench.data.errors import DatasetError
from hirlbench.data.schema import COLUMNS

TableFormat = Literal["parquet", "csv"]

PARQUET_SUFFIXES: tuple[str, ...] = (".parquet", ".pq")
CSV_SUFFIXES: tuple[str, ...] = (".csv",)
PARQUET_MAGIC = b"PAR1"
#: Parquet compression used by :func:`write_table` (fixed, so equal frames give equal bytes)
PARQUET_COMPRESSION = "zstd"
PARQUET_COMPRESSION_LEVEL = 3
#: ``DataFrame.attrs`` key under which :func:`read_table` records the file's format
FORMAT_ATTR = "hirlbench_format"

#: schema columns read from CSV as text, so ids such as "007" or "1" stay strings
_TEXT_COLUMNS = {name: "str" for name, kind in COLUMNS.items() if kind in ("str", "label", "optional-str")}
_SNIFF_BYTES = 64 * 1024
#: how every CSV dataset file is read (whole or in chunks)
CSV_OPTIONS = {"encoding": "utf-8-sig", "dtype": _TEXT_COLUMNS, "keep_default_na": False, "na_values": [""],
               "low_memory": False}


def table_format(path: str | os.PathLike[str]) -> TableFormat:
    """The format of ``path``: by suffix (.parquet/.pq, .csv), else by content (Parquet magic bytes)."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix in PARQUET_SUFFIXES:
        return "parquet"
    if suffix in CSV_SUFFIXES:
        return "csv"
    _check_file(p)
    with p.open("rb") as fh:
        head = fh.read(len(PARQUET_MAGIC))
    return "parquet" if head == PARQUET_MAGIC else "csv"


def read_table(path: str | os.PathLike[str]) -> pd.DataFrame:
    """Read a Parquet or CSV table; any file that is not a readable table raises :class:`DatasetError`.

    CSV must be UTF-8 (a byte-order mark is allowed); only empty fields are missing values, so
    text such as ``NA`` or ``none`` stays text. The frame's ``attrs[FORMAT_ATTR]`` records the
    format, which validation uses to number rows as in the file.
    """
    p = Path(path)
    _check_file(p)
    fmt = table_format(p)
    frame = _read_parquet(p) if fmt == "parquet" else _read_csv(p)
    frame.attrs[FORMAT_ATTR] = fmt
    return frame


def write_table(df: pd.DataFrame, path: str | os.PathLike[str]) -> Path:
    """Write ``df`` to ``path`` (format by suffix) atomically; the same frame gives the same bytes.

    The file is written to a temporary file in the target directory and moved into place with
    ``os.replace``, so readers never see a half-written file. Parquet: fixed compression, no
    pandas index, ``DataFrame.attrs`` left out, one text dtype, no timestamps. CSV: UTF-8,
    ``\\n`` line ends, no index.
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in PARQUET_SUFFIXES + CSV_SUFFIXES:
        raise DatasetError(
            f"Cannot write {p}: the file name must end in .parquet, .pq or .csv to choose the format."
        )
    from hirlbench.run.records import atomic_open

    with atomic_open(p) as fh:
        if suffix in PARQUET_SUFFIXES:
            table = pa.Table.from_pandas(_plain(df), preserve_index=False)
            pq.write_table(table, fh, compression=PARQUET_COMPRESSION, compression_level=PARQUET_COMPRESSION_LEVEL)
        else:
            df.to_csv(fh, index=False, encoding="utf-8", lineterminator="\n")
    return p


def _plain(df: pd.DataFrame) -> pd.DataFrame:
    """``df`` as Parquet should see it: the bytes must follow the data, not how it was built.

    pyarrow stores ``attrs`` and each column's pandas dtype in the file's metadata, so text
    columns are given the one default text dtype (``"string"`` and ``"str"`` hold the same
    values) and ``attrs`` are dropped.
    """
    plain = df.copy(deep=False)
    plain.attrs = {}
    for name in plain.columns[[isinstance(t, pd.StringDtype) for t in plain.dtypes]]:
        plain[name] = plain[name].astype("str")
    return plain


def sha256_file(path: str | os.PathLike[str]) -> str:
    """Hex SHA-256 of a file's bytes (read in chunks)."""
    digest = hashlib.sha256()
    with Path(path).open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _check_file(p: Path) -> None:
    if not p.exists():
        raise DatasetError(f"Dataset file {p} does not exist.")
    if p.is_dir():
        raise DatasetError(f"Dataset path {p} is a directory, not a Parquet or CSV file.")
    try:
        size = p.stat().st_size
    except OSError as exc:
        raise DatasetError(f"Dataset file {p} cannot be read: {exc.strerror or exc}.") from exc
    if size == 0:
        raise DatasetError(f"Dataset file {p} is empty (0 bytes): expected a Parquet or CSV table.")


def _read_parquet(p: Path) -> pd.DataFrame:
    try:
        return pq.read_table(p).to_pandas()
    except (pa.ArrowException, OSError, ValueError) as exc:
        raise DatasetError(f"Dataset file {p} is not a readable Parquet file ({_one_line(exc)}).") from exc


def _read_csv(p: Path) -> pd.DataFrame:
    try:
        with p.open("rb") as fh:
            head = fh.read(_SNIFF_BYTES)
    except OSError as exc:
        raise DatasetError(f"Dataset file {p} cannot be read: {exc.strerror or exc}.") from exc
    refuse_binary(p, head)
    with csv_errors(p):
        return pd.read_csv(p, **CSV_OPTIONS)


def refuse_binary(p: Path, head: bytes) -> None:
    """A file whose first bytes hold a NUL is no CSV text: one sentence naming it."""
    if b"\x00" in head:
        raise DatasetError(
            f"Dataset file {p} is not a table: it holds binary data (NUL bytes), neither Parquet nor UTF-8 CSV."
        )


@contextmanager
def csv_errors(p: Path) -> Iterator[None]:
    """Turn what pandas raises on a bad CSV file into one :class:`DatasetError` sentence naming it."""
    try:
        yield
    except UnicodeDecodeError as exc:
        raise DatasetError(f"Dataset file {p} is not UTF-8 text: {_first_bad_byte(p)}.") from exc
    except pd.errors.EmptyDataError as exc:
        raise DatasetError(f"Dataset file {p} has no header line: expected a CSV table with a header.") from exc
    except (pd.errors.ParserError, ValueError, OSError) as exc:
        raise DatasetError(f"Dataset file {p} is not a well-formed CSV table ({_one_line(exc)}).") from exc


def _first_bad_byte(p: Path) -> str:
    """Where the first byte that is not UTF-8 sits, as 'byte 0xe9 at byte offset 40 (line 3)'."""
    data = p.read_bytes()  # only on the error path
    try:
        data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        return f"byte 0x{data[exc.start]:02x} at byte offset {exc.start} (line {line})"
    return "it could not be decoded"


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text.rstrip(".")
