"""Safe persistence of fitted decision models (skops, never pickle).

``save_model`` writes a skops file atomically. ``load_model`` lists the file's types that skops
does not trust by default and loads only when every one of them is in :data:`ALLOWED_TYPES` —
an explicit list of estimator, sampler and tree classes named by their *defining* module — or
is named in ``trusted``. A name is accepted only if it is exactly where its class is defined
(``cls.__module__ + "." + cls.__qualname__``), so a class re-exported by a trusted module
(``sklearn.datasets._covtype.GzipFile``) or any function is refused without executing the
file's content. XGBoost models round-trip through skops as their own serialised booster bytes.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any, Iterable

from hirlbench.errors import HirlbenchError

#: the classes (beyond skops' own trusted ones) a model file may hold, by defining module
ALLOWED_TYPES: frozenset[str] = frozenset({
    # hirlbench's built-in learned teachers
    "hirlbench_teachers.models.FallbackSampler",
    "hirlbench_teachers.models.FlatClassifier",
    "hirlbench_teachers.models.LayeredClassifier",
    "hirlbench_teachers.models.PersonalLayeredClassifier",
    "hirlbench.fit.calibration.ProbabilityCalibrator",
    # imbalanced-learn samplers, ensembles and its pipeline
    "imblearn.pipeline.Pipeline",
    "imblearn.combine._smote_enn.SMOTEENN",
    "imblearn.combine._smote_tomek.SMOTETomek",
    "imblearn.ensemble._forest.BalancedRandomForestClassifier",
    "imblearn.over_sampling._adasyn.ADASYN",
    "imblearn.over_sampling._random_over_sampler.RandomOverSampler",
    "imblearn.over_sampling._smote.base.SMOTE",
    "imblearn.over_sampling._smote.filter.BorderlineSMOTE",
    "imblearn.over_sampling._smote.filter.SVMSMOTE",
    "imblearn.under_sampling._prototype_selection._edited_nearest_neighbours.EditedNearestNeighbours",
    "imblearn.under_sampling._prototype_selection._random_under_sampler.RandomUnderSampler",
    "imblearn.under_sampling._prototype_selection._tomek_links.TomekLinks",
    # scikit-learn internals of fitted trees and neighbour searches
    "sklearn.tree._tree.Tree",
    "sklearn.neighbors._kd_tree.KDTree",
    "sklearn.neighbors._ball_tree.BallTree",
    "sklearn.metrics._dist_metrics.EuclideanDistance64",
    # xgboost
    "xgboost.core.Booster",
    "xgboost.sklearn.XGBClassifier",
})


class UntrustedModelError(HirlbenchError):
    """A model file holds types outside the allow-list; it was not loaded."""


def save_model(model: Any, path: str | Path) -> Path:
    """Write ``model`` to ``path`` in the skops format (temp file + rename: never half-written)."""
    import skops.io as sio

    from hirlbench.run.records import atomic_open

    path = Path(path)
    with atomic_open(path) as fh:
        sio.dump(model, fh)
    return path


def _is_allowed_class(type_name: str, trusted: frozenset[str] | set[str] = frozenset()) -> bool:
    """Whether ``type_name`` is allow-listed and names a class exactly where it is defined."""
    if type_name not in ALLOWED_TYPES and type_name not in trusted:
        return False
    module_name, _, attr = type_name.rpartition(".")
    try:
        obj = importlib.import_module(module_name)
        for part in attr.split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError):
        return False
    return isinstance(obj, type) and f"{obj.__module__}.{obj.__qualname__}" == type_name


def _refused(data: bytes, trusted: set[str]) -> list[str]:
    import skops.io as sio

    return [t for t in sio.get_untrusted_types(data=data) if not _is_allowed_class(t, trusted)]


#: what a model file may inflate to, in all (a fitted layered_rf is ~0.1 GB) — ``load_model(max_bytes=)``
MAX_MODEL_BYTES = 2 * 1024**3
#: an entry that inflates more than this many times over is a zip bomb (deflate's limit is ~1032x) once it is large
MAX_RATIO = 200
_RATIO_FROM_BYTES = 16 * 1024**2
#: how deep the file's schema may nest (skops walks it recursively; real models nest a few dozen levels)
MAX_SCHEMA_DEPTH = 200


def check_archive(data: bytes, where: str, max_bytes: int = MAX_MODEL_BYTES) -> None:
    """Refuse, from the zip's directory alone (nothing is inflated), a model file that is not a zip,
    that would inflate beyond ``max_bytes``, holds an entry compressed beyond :data:`MAX_RATIO`
    (a zip bomb), or whose schema nests deeper than :data:`MAX_SCHEMA_DEPTH`."""
    import io
    import zipfile

    from hirlbench.safejson import nesting_depth

    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
        infos = archive.infolist()
    except (zipfile.BadZipFile, ValueError, OSError) as exc:
        raise UntrustedModelError(f"model file {where} is not a skops model file ({exc}); it was not loaded") from None
    total = sum(i.file_size for i in infos)
    if total > max_bytes:
        raise UntrustedModelError(f"model file {where} would inflate to {total:,} bytes, over the limit of "
                                  f"{max_bytes:,}; it was not loaded")
    for info in infos:
        if info.file_size > _RATIO_FROM_BYTES and info.file_size > MAX_RATIO * max(info.compress_size, 1):
            raise UntrustedModelError(
                f"model file {where}: {info.filename!r} inflates {info.file_size / max(info.compress_size, 1):,.0f} times "
                f"over ({info.file_size:,} bytes), a zip bomb; it was not loaded")
    try:
        schema = archive.read("schema.json")  # small: its size was checked above
    except KeyError:
        raise UntrustedModelError(f"model file {where} has no schema.json: not a skops model file; it was not loaded") from None
    except (zipfile.BadZipFile, OSError, RuntimeError) as exc:
        raise UntrustedModelError(f"model file {where} cannot be read ({exc}); it was not loaded") from None
    depth = nesting_depth(schema)
    if depth > MAX_SCHEMA_DEPTH:
        raise UntrustedModelError(f"model file {where}: its schema nests {depth} levels deep (at most "
                                  f"{MAX_SCHEMA_DEPTH}); it was not loaded")


def load_model(path: str | Path, trusted: Iterable[str] = (), max_bytes: int = MAX_MODEL_BYTES) -> Any:
    """Load a model written by :func:`save_model`; refuse files with types outside the allow-list.

    trusted: extra fully qualified type names to accept (e.g. a plugin's own estimator class).
    max_bytes: what the file may inflate to in all (:func:`check_archive`: zip bombs and schemas
    nested too deeply are refused before skops reads anything).
    The file is read once, so what was checked is what is loaded.
    """
    import skops.io as sio

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no model file at {str(path)!r}")
    data = path.read_bytes()
    check_archive(data, repr(str(path)), max_bytes)
    try:
        refused = _refused(data, set(trusted))
    except RecursionError:  # pragma: no cover - the depth check comes first
        raise UntrustedModelError(f"model file {str(path)!r}: its schema nests too deeply; it was not loaded") from None
    if refused:
        raise UntrustedModelError(
            f"model file {str(path)!r} holds types outside the allow-list and was not loaded: "
            + ", ".join(refused[:5])
        )
    return sio.loads(data, trusted=sio.get_untrusted_types(data=data))
