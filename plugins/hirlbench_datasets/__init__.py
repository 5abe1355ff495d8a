"""Built-in datasets: the bundled synthetic teaching datasets ``hirl-synth-v2`` (default) and ``hirl-synth-v1``.

Each lives in a folder of the repository's top-level ``datasets/`` (data file, datacard,
checksum), reached through this package's symlink ``bundled -> ../../datasets`` and shipped
inside the wheel as this package's data (``pyproject.toml``), found through
:mod:`importlib.resources`, so a regular install finds them as an editable one does.
"""

from importlib.resources import files
from pathlib import Path

from hirlbench import DatasetSpec, hookimpl

#: the folder of the bundled datasets (``datasets/`` of the repository), one folder per dataset
DATASETS_DIR = (Path(str(files(__name__))) / "bundled").resolve()


def _bundled(name: str, version: int, description: str, **extra) -> DatasetSpec:
    """The spec of the dataset in this package's folder ``name`` (its ``sessions.parquet``)."""
    return DatasetSpec(name=name, path=str(DATASETS_DIR / name / "sessions.parquet"), description=description,
                       version=version, **extra)


BUNDLED = (
    _bundled("hirl-synth-v2", 2,
             "Synthetic (default): 30 persona-v2 teachers x 3 tasks, calibrated to published human statistics; `hirlbench dataset generate --seed 0`.",
             default=True, generator="persona"),
    _bundled("hirl-synth-v1", 1,
             "Synthetic, superseded: 30 persona-v1 teachers x 3 tasks; `hirlbench dataset generate --teacher persona_v1 --seed 0`."),
)


@hookimpl
def register_datasets(register):
    for spec in BUNDLED:
        if Path(spec.path).exists():
            register(spec)
