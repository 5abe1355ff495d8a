"""Resolve ``--dataset NAME|PATH`` to a validated table with its provenance."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import pandas as pd

from hirlbench.plugin.registry import UnknownNameError, unknown_message


@dataclass(frozen=True)
class Dataset:
    """A loaded, validated dataset: its name, file, sha256 and rows."""

    name: str
    path: str
    sha256: str
    frame: pd.DataFrame

    def provenance(self) -> dict:
        return {"name": self.name, "path": self.path, "sha256": self.sha256}


def resolve_dataset(name_or_path: str | None) -> tuple[str, Path]:
    """(name, file) for a registered dataset name, a file path, or None for the default dataset."""
    from hirlbench.plugin.manager import get_registry

    reg = get_registry()
    if name_or_path is None:
        spec = reg.default_dataset()
        return spec.name, Path(spec.path)
    if name_or_path in reg.names("datasets"):
        spec = reg.dataset(name_or_path)
        return spec.name, Path(spec.path)
    path = Path(name_or_path)
    if path.is_dir():
        found = sorted([*path.glob("*.parquet"), *path.glob("*.csv")])
        if len(found) != 1:
            raise UnknownNameError(
                f"dataset folder {str(path)!r} must hold exactly one .parquet or .csv data file, "
                f"found {len(found)}"
            )
        return path.name, found[0]
    if path.exists() or path.suffix in (".parquet", ".csv") or "/" in name_or_path:
        return path.stem, path
    raise UnknownNameError(unknown_message("dataset", name_or_path, reg.names("datasets")))


def open_dataset(name_or_path: str | None = None) -> Dataset:
    """Load and validate a dataset (registered name, path, or the default)."""
    from hirlbench.plugin.manager import get_registry

    name, path = resolve_dataset(name_or_path)
    known_tasks = get_registry().names("tasks")
    return _load(name, str(path.resolve()) if path.exists() else str(path), tuple(known_tasks))


@lru_cache(maxsize=4)
def _load(name: str, path: str, known_tasks: tuple[str, ...]) -> Dataset:
    from hirlbench.data.io import sha256_file
    from hirlbench.data.validate import load_dataset

    frame = load_dataset(path, known_tasks=known_tasks)
    return Dataset(name=name, path=path, sha256=sha256_file(path), frame=frame)
