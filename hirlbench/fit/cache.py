"""Fitted teacher models kept between runs, keyed by everything a fit depends on.

A fold's model is a pure function of its training rows, its labels and participants, the
teacher's factory and resolved parameters (the seed among them), the code that fits it and the
versions of the libraries it uses. :func:`fit_key` digests all of those; a run, ``hirlbench
evaluate`` or a test that fits the same teacher on the same rows again loads the model instead
of refitting it (docs/benchmark.md, "Caches"). The numbers are the same either way: a fit
loaded from the cache is the object the fit made, pickled.

Where: ``$HIRLBENCH_CACHE/fits`` (default ``~/.cache/hirlbench/fits``, or under
``$XDG_CACHE_HOME``); ``HIRLBENCH_CACHE=off`` turns every hirlbench cache off. The code digest
covers every ``.py`` file of ``hirlbench`` and of the package that defines the teacher's model,
so editing either invalidates the entries. A model is loaded with pickle, as numba and pip
load their caches: the folder is the user's own and should stay writable by them only.

A cache entry that cannot be read is refitted (same numbers) and rewritten; a folder that
cannot be written only means the next run fits again. Entries above :data:`MAX_ENTRY_BYTES`
are not kept (the paper's unpruned forests), and the oldest entries go once the folder holds
more than :data:`MAX_TOTAL_BYTES`.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import pickle
import sys
import tempfile
from pathlib import Path
from typing import Any, Mapping

import numpy as np

#: bump when what an entry holds changes: entries of another version are not read
FIT_CACHE_VERSION = 1
MAX_ENTRY_BYTES = 64 * 2**20
MAX_TOTAL_BYTES = 2 * 2**30
_LIBRARIES = ("numpy", "scikit-learn", "imbalanced-learn", "xgboost", "xgboost-cpu", "scipy")


def cache_root() -> Path | None:
    """The root of hirlbench's caches: ``$HIRLBENCH_CACHE``, else ``$XDG_CACHE_HOME/hirlbench``,
    else ``~/.cache/hirlbench``; None when ``HIRLBENCH_CACHE`` is ``off``."""
    root = os.environ.get("HIRLBENCH_CACHE")
    if root == "off":
        return None
    if root:
        return Path(root)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "hirlbench"


@functools.lru_cache(maxsize=None)
def _package_digest(package: str) -> str:
    """sha256 of every ``.py`` file of an imported top-level package (path and bytes), or of a plain
    module's own file; '' when there is no source to read."""
    module = sys.modules.get(package)
    if module is None:
        try:
            module = __import__(package)
        except Exception:
            return ""
    h = hashlib.sha256()
    if not getattr(module, "__path__", None):  # a plain module (a test's, a script's): its own file
        try:
            h.update(Path(module.__file__).read_bytes())
        except (OSError, TypeError, AttributeError):
            return ""
        return h.hexdigest()
    for base in map(Path, module.__path__):
        for file in sorted(base.rglob("*.py")):
            h.update(str(file.relative_to(base)).encode())
            try:
                h.update(file.read_bytes())
            except OSError:
                h.update(b"?")
    return h.hexdigest()


@functools.lru_cache(maxsize=None)
def _library_versions() -> tuple:
    from importlib import metadata

    out = []
    for name in _LIBRARIES:
        try:
            out.append((name, metadata.version(name)))
        except metadata.PackageNotFoundError:
            continue
    return tuple(out)


def fit_key(spec: Any, model: Any, resolved: Mapping[str, Any], X: np.ndarray, y: np.ndarray,
            groups: np.ndarray) -> str:
    """The digest of one fold's fit (see the module doc)."""
    from hirlbench.run.records import json_ready

    owner = type(model).__module__.split(".")[0]
    h = hashlib.sha256(repr((
        FIT_CACHE_VERSION, spec.name, spec.version, spec.plugin, str(spec.factory),
        type(model).__module__, type(model).__qualname__,
        json.dumps(json_ready(dict(resolved)), sort_keys=True, default=repr),
        _package_digest("hirlbench"), owner, _package_digest(owner), _library_versions(),
    )).encode())
    update_with_arrays(h, np.asarray(X, dtype=np.float64), np.asarray(y, dtype=np.int64))
    h.update("\x1f".join(map(str, groups)).encode())
    return h.hexdigest()


def load(key: str) -> tuple[Any, float] | None:
    """``(model, fit_seconds)`` stored under ``key``, or None (not cached, caches off, unreadable)."""
    entry = load_entry("fits", key, FIT_CACHE_VERSION)
    if entry is None or "model" not in entry:
        return None
    return entry["model"], float(entry.get("fit_seconds", 0.0))


def store(key: str, model: Any, fit_seconds: float) -> bool:
    """Keep ``model`` under ``key`` (atomic; silently not kept when the folder cannot be written or
    the entry is larger than :data:`MAX_ENTRY_BYTES`: the next run fits again, same numbers).
    Whether it was kept."""
    return store_entry("fits", key, FIT_CACHE_VERSION, {"model": model, "fit_seconds": float(fit_seconds)})


#: bump when what an outputs entry holds changes (:func:`store_outputs`)
OUTPUTS_CACHE_VERSION = 1


def outputs_key(fit: str, X_test: np.ndarray, compile_check: bool) -> str:
    """The digest of a fold's outputs (:class:`~hirlbench.fit.evaluate.FoldOutputs`): its fit's key,
    its test rows and whether it is compiled (then checked on the fit's own training rows)."""
    h = hashlib.sha256(repr((OUTPUTS_CACHE_VERSION, fit, bool(compile_check))).encode())
    update_with_arrays(h, np.asarray(X_test, dtype=np.float64))
    return h.hexdigest()


def load_outputs(key: str, model: Any) -> Any | None:
    """The fold outputs kept under ``key`` for the fitted ``model`` (loaded from the fit cache), or
    None. An exact compiled model is pickled without its fitted reference (``CompiledModel.__getstate__``):
    it gets ``model`` back, as the compile that made it had."""
    entry = load_entry("outputs", key, OUTPUTS_CACHE_VERSION)
    if entry is None or "outputs" not in entry:
        return None
    out = entry["outputs"]
    compiled = getattr(out, "compiled", None)
    if compiled is not None and getattr(compiled, "reference", "") is None:
        compiled.reference = model
    return out


def store_outputs(key: str, outputs: Any) -> None:
    """Keep a fold's outputs (its test rows' labels and probabilities, its compiled model or the
    error compiling it) under ``key``: a run that loads the fit loads them too, instead of
    predicting, compiling and checking again (same values; silently not kept, as :func:`store`)."""
    store_entry("outputs", key, OUTPUTS_CACHE_VERSION, {"outputs": outputs})


def load_entry(kind: str, key: str, version: int) -> dict | None:
    """The entry (a dict) kept under ``kind/key`` with this ``version``, or None (not cached, caches
    off, unreadable, another version: the caller computes it again, the same numbers)."""
    root = cache_root()
    if root is None:
        return None
    path = root / kind / f"{key}.pkl"
    try:
        with open(path, "rb") as fh:
            entry = pickle.load(fh)
    except Exception:  # not cached, or a damaged or foreign entry: computed again and overwritten
        return None
    if not (isinstance(entry, dict) and entry.get("version") == version):
        return None
    try:
        os.utime(path)  # most recently used: pruned last
    except OSError:
        pass
    return entry


def store_entry(kind: str, key: str, version: int, entry: dict) -> bool:
    """Keep ``entry`` under ``kind/key`` (see :func:`store`: atomic, at most :data:`MAX_ENTRY_BYTES`,
    the folder pruned to :data:`MAX_TOTAL_BYTES`; silently not kept when it cannot be). Whether it was kept."""
    root = cache_root()
    if root is None:
        return False
    try:
        data = pickle.dumps({**entry, "version": version}, protocol=pickle.HIGHEST_PROTOCOL)
    except Exception:  # a plugin's model that does not pickle is simply not cached
        return False
    if len(data) > MAX_ENTRY_BYTES:
        return False
    if not write_entry(root / kind, f"{key}.pkl", data):
        return False
    _prune(root / kind)
    return True


def code_digest(*packages: str) -> str:
    """A digest of the code and library versions a cached result depends on: every ``.py`` file of
    ``hirlbench`` (and of each of ``packages``, e.g. the plugin computing it) and the versions of
    numpy, scikit-learn and the others."""
    parts = (_package_digest("hirlbench"), _library_versions(), *(_package_digest(p) for p in packages))
    return hashlib.sha256(repr(parts).encode()).hexdigest()


def update_with_arrays(h: Any, *arrays: np.ndarray) -> None:
    """Feed each array's shape and bytes (C order) to the hash ``h``: the part of a cache key that
    digests data (callers fix the dtypes)."""
    for part in arrays:
        part = np.ascontiguousarray(part)
        h.update(repr(part.shape).encode())
        h.update(part.tobytes())


def write_entry(folder: Path, name: str, data: bytes) -> bool:
    """Write a cache entry atomically (a temporary file, then ``os.replace``); False when the folder
    cannot be written, which only means the work is done again next time (the numbers are the same).

    Not :func:`hirlbench.run.records.atomic_write_text`: that is the writer of a run's results, whose
    faults end the run with exit 1 (and which the fault-injection tests count); a cache write that
    fails must not."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-", suffix=Path(name).suffix)
    except OSError:
        return False
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, folder / name)
    except OSError:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        return False
    return True


def _prune(folder: Path) -> None:
    """Delete the least recently used entries while the folder holds more than :data:`MAX_TOTAL_BYTES`."""
    try:
        entries = [(p.stat().st_mtime, p.stat().st_size, p) for p in folder.glob("*.pkl")]
    except OSError:
        return
    total = sum(size for _, size, _ in entries)
    for _, size, path in sorted(entries):
        if total <= MAX_TOTAL_BYTES:
            break
        try:
            path.unlink()
            total -= size
        except OSError:
            continue
