"""Built-in datasets: the bundled synthetic teaching datasets ``hirl-synth-v2`` (default) and ``hirl-synth-v1``."""

from pathlib import Path

from hirlbench import DatasetSpec, hookimpl

#: the repository's datasets/ folder (the package is installed in editable mode from the repo)
DATASETS_DIR = Path(__file__).resolve().parents[2] / "datasets"

BUNDLED = (
    DatasetSpec(
        name="hirl-synth-v2",
        path=str(DATASETS_DIR / "hirl-synth-v2" / "sessions.parquet"),
        description="Synthetic (default): 30 persona-v2 teachers x 3 tasks, calibrated to published human statistics; `hirlbench dataset generate --seed 0`.",
        version=2,
        default=True,
        generator="persona",
    ),
    DatasetSpec(
        name="hirl-synth-v1",
        path=str(DATASETS_DIR / "hirl-synth-v1" / "sessions.parquet"),
        description="Synthetic, superseded: 30 persona-v1 teachers x 3 tasks; `hirlbench dataset generate --teacher persona_v1 --seed 0`.",
        version=1,
        default=False,
    ),
)


@hookimpl
def register_datasets(register):
    for spec in BUNDLED:
        if Path(spec.path).exists():
            register(spec)
