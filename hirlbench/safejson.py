"""JSON from files a user hands in, read within limits (issue 25, item 3).

Python's ``json`` module raises ``RecursionError`` on arrays nested a few thousand deep and
``ValueError`` on integers of more than 4,300 digits, and ``Path.read_text`` blocks forever on a
FIFO. :func:`read_json_file` and :func:`loads_limited` turn every such input into one sentence
(the caller's error class, so each command keeps its own wording) before anything is built from
it: the path must be a regular file of at most :data:`MAX_BYTES`, the text UTF-8, nesting at most
:data:`MAX_DEPTH` deep and integers at most :data:`MAX_INT_DIGITS` digits long.
"""

from __future__ import annotations

import json
import os
import re
import stat
from pathlib import Path
from typing import Any

MAX_BYTES = 16 * 1024 * 1024  #: a params or tune file is a few hundred bytes; 16 MiB is generous
MAX_DEPTH = 64  #: parameters are flat mappings; 64 levels leave room for nested estimator settings
MAX_INT_DIGITS = 40  #: beyond any seed (numpy's SeedSequence takes 128-bit ints: 39 digits) or size

_STRING = re.compile(rb'"(?:[^"\\]|\\.)*"', re.DOTALL)


class JSONLimitError(ValueError):
    """A JSON text beyond :data:`MAX_DEPTH` or :data:`MAX_INT_DIGITS` (``str()`` is the reason)."""


def nesting_depth(data: bytes) -> int:
    """How deep arrays and objects nest in the JSON text ``data`` (strings skipped); no recursion."""
    text = _STRING.sub(b'""', data)
    depth = deepest = 0
    for m in re.finditer(rb"[\[\]{}]", text):
        if m.group() in (b"[", b"{"):
            depth += 1
            deepest = max(deepest, depth)
        else:
            depth -= 1
    return deepest


def _parse_int(text: str) -> int:
    digits = len(text.lstrip("-"))
    if digits > MAX_INT_DIGITS:
        raise JSONLimitError(f"it holds an integer of {digits} digits (at most {MAX_INT_DIGITS} are read)")
    return int(text)


def loads_limited(data: bytes | str) -> Any:
    """``json.loads(data)`` within the limits; a text beyond them raises :class:`JSONLimitError`,
    malformed JSON ``json.JSONDecodeError``, bytes that are not UTF-8 ``UnicodeDecodeError``."""
    raw = data.encode("utf-8") if isinstance(data, str) else data
    depth = nesting_depth(raw)
    if depth > MAX_DEPTH:
        raise JSONLimitError(f"it nests {depth} levels deep (at most {MAX_DEPTH} are read)")
    text = raw.decode("utf-8") if isinstance(data, bytes) else data
    try:
        return json.loads(text, parse_int=_parse_int)
    except RecursionError:  # pragma: no cover - the depth check comes first
        raise JSONLimitError(f"it nests too deeply (at most {MAX_DEPTH} levels are read)") from None


def read_json_file(path: str | Path, what: str, error: type[Exception], max_bytes: int = MAX_BYTES) -> Any:
    """The JSON value of the regular file ``path``; any problem is ``error("<what> 'path' ...")``.

    ``what`` names the file for the user (``"params file"``). A missing path, a FIFO, a device or
    a folder, a file over ``max_bytes``, unreadable bytes, malformed JSON and JSON beyond the
    limits each get one sentence. The file is opened non-blocking, so a FIFO never hangs.
    """
    path = Path(path)
    name = f"{what} {str(path)!r}"
    try:
        info = os.stat(path)
    except FileNotFoundError:
        raise error(f"{name} does not exist") from None
    except OSError as exc:
        raise error(f"{name} cannot be read ({exc.strerror or type(exc).__name__})") from None
    if not stat.S_ISREG(info.st_mode):
        kind = "a folder" if stat.S_ISDIR(info.st_mode) else "a pipe" if stat.S_ISFIFO(info.st_mode) else "not a regular file"
        raise error(f"{name} is {kind}, not a JSON file")
    if info.st_size > max_bytes:
        raise error(f"{name} is {info.st_size:,} bytes; a JSON file here may be at most {max_bytes:,}")
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        with os.fdopen(fd, "rb") as fh:
            if not stat.S_ISREG(os.fstat(fh.fileno()).st_mode):  # swapped for a pipe after the stat
                raise error(f"{name} is not a regular file, not a JSON file")
            raw = fh.read(max_bytes + 1)
    except OSError as exc:
        raise error(f"{name} cannot be read ({exc.strerror or type(exc).__name__})") from None
    if len(raw) > max_bytes:
        raise error(f"{name} is over {max_bytes:,} bytes; a JSON file here may be at most {max_bytes:,}")
    try:
        return loads_limited(raw)
    except UnicodeDecodeError:
        raise error(f"{name} cannot be read (not UTF-8 text)") from None
    except json.JSONDecodeError as exc:
        raise error(f"{name} is not valid JSON ({exc.msg} at line {exc.lineno})") from None
    except JSONLimitError as exc:
        raise error(f"{name} is not read: {exc}") from None
