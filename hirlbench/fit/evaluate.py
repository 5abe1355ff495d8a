"""Predictive evaluation of learned teachers: protocols, fitting, and the paper's Table I scores.

Protocols (docs/teachers-learned.md):

- ``paper``: random stratified 80/20 split over timesteps, as in the paper. Neighbouring steps
  of one session land on both sides, so it rewards memorising sessions.
- ``grouped``: participants held out, **cross-fitted**: K folds over participants (``folds``,
  default 5, stratified so every fold holds participants of every task); each fold's model is
  fitted on the other folds and predicts its own fold, and the scores pool the out-of-fold
  predictions of every participant (``fold_macro_f1`` gives their spread over folds).
- ``decision``: ``grouped``, keeping only decision points: steps inside an ongoing demonstration
  (whose label is implied by the step before) are left out of train and test.

:func:`split` is the single 80/20 split (the paper's, or one held-out fifth of the participants),
used by ``hirlbench tune``'s nested loops.
"""

from __future__ import annotations

import inspect
import math
import time
from typing import Any, Mapping, NamedTuple, Sequence

import numpy as np
import pandas as pd

from hirlbench.data.catalog import Dataset
from hirlbench.errors import HirlbenchError
from hirlbench.plugin.params import blame_params, check_built, check_params
from hirlbench.data.structure import decision_points  # noqa: F401  (re-exported)
from hirlbench.data.features import DEFAULT_FEATURE_SET, FEATURE_SETS, compute_features
from hirlbench.plugin.registry import TeacherSpec, resolve
from hirlbench.run.records import json_ready
from hirlbench.sim.teaching import LABEL_CODES, LABELS

PROTOCOLS: tuple[str, ...] = ("paper", "grouped", "decision")
TEST_FRACTION = 0.2
DEFAULT_FOLDS = 5


class EvaluationError(HirlbenchError, ValueError):
    """A user-facing problem with an evaluation request (protocol, params, data); one sentence."""


# -- labels and decision points ----------------------------------------------------------------


def label_codes(frame: pd.DataFrame) -> np.ndarray:
    """The ``label`` column as codes 0 none, 1 demonstration, 2 feedback."""
    codes = frame["label"].map(LABEL_CODES)
    if codes.isna().any():
        bad = frame.loc[codes.isna(), "label"].unique()[:3].tolist()
        raise EvaluationError(f"label must be one of {', '.join(LABELS)}; found {bad}")
    return codes.to_numpy(dtype=int)


def check_protocol(protocol: str) -> str:
    """``protocol`` if it is known, else an :class:`EvaluationError` naming the known ones."""
    if protocol not in PROTOCOLS:
        raise EvaluationError(f"unknown protocol {protocol!r}; choose one of {', '.join(PROTOCOLS)}")
    return protocol


def grouped_participants(frame: pd.DataFrame, seed: int) -> tuple[list[str], list[str]]:
    """(train participants, test participants): a seeded 80/20 split of the sorted participant ids."""
    participants = sorted(frame["participant_id"].astype(str).unique())
    if len(participants) < 2:
        raise EvaluationError(
            f"holding out participants needs at least 2 participants, the dataset has {len(participants)}"
        )
    n_test = min(len(participants) - 1, max(1, round(TEST_FRACTION * len(participants))))
    shuffled = np.random.default_rng(seed).permutation(len(participants))
    test = sorted(participants[i] for i in shuffled[:n_test])
    train = sorted(participants[i] for i in shuffled[n_test:])
    return train, test


def split(frame: pd.DataFrame, protocol: str, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(train row positions, test row positions) of ``frame`` under ``protocol``."""
    check_protocol(protocol)
    if protocol == "paper":
        from sklearn.model_selection import train_test_split

        labels = label_codes(frame)
        counts = np.bincount(labels, minlength=len(LABELS))
        if (counts[counts > 0] < 2).any():
            raise EvaluationError("the paper protocol stratifies by label and needs at least 2 rows of each label")
        train, test = train_test_split(
            np.arange(len(frame)), test_size=TEST_FRACTION, stratify=labels, random_state=seed
        )
        return np.sort(train), np.sort(test)
    train_p, test_p = grouped_participants(frame, seed)
    in_test = frame["participant_id"].astype(str).isin(test_p).to_numpy()
    keep = decision_points(frame) if protocol == "decision" else np.ones(len(frame), dtype=bool)
    train, test = np.flatnonzero(keep & ~in_test), np.flatnonzero(keep & in_test)
    overlap = set(frame["participant_id"].iloc[train]) & set(frame["participant_id"].iloc[test])
    assert not overlap, f"participants on both sides of a grouped split: {sorted(overlap)[:3]}"
    return train, test


def participant_folds(frame: pd.DataFrame, folds: int = DEFAULT_FOLDS, seed: int = 0) -> list[list[str]]:
    """``folds`` disjoint lists of participant ids covering every participant.

    Stratified by the set of tasks a participant did: each stratum is shuffled (seeded) and dealt
    round-robin, continuing where the previous stratum stopped, so every fold holds participants
    of every task whenever a task has at least ``folds`` participants. A small study with fewer
    participants than ``folds`` (at least 2) gets one fold per participant: the callers report
    ``len(result)`` folds (a record's ``folds``), so the adaptation is visible.
    """
    tasks_of = frame.groupby(frame["participant_id"].astype(str))["task"].agg(lambda t: tuple(sorted(set(map(str, t)))))
    n = len(tasks_of)
    if folds < 2:
        raise EvaluationError(f"cross-fitting needs at least 2 folds, got {folds}")
    if n < 2:
        raise EvaluationError(f"cross-fitting needs at least 2 participants, the dataset has {n}")
    folds = min(folds, n)  # a small study: one fold per participant
    rng = np.random.default_rng(seed)
    out: list[list[str]] = [[] for _ in range(folds)]
    k = 0
    for _, group in sorted(tasks_of.groupby(tasks_of), key=lambda kv: kv[0]):
        ids = sorted(group.index)
        for i in rng.permutation(len(ids)):
            out[k % folds].append(ids[i])
            k += 1
    return [sorted(f) for f in out]


def fold_splits(
    frame: pd.DataFrame, protocol: str, seed: int, folds: int = DEFAULT_FOLDS
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per fold: (train row positions, test row positions) of the cross-fitted ``protocol``."""
    check_protocol(protocol)
    if protocol == "paper":
        return [split(frame, protocol, seed)]
    keep = decision_points(frame) if protocol == "decision" else np.ones(len(frame), dtype=bool)
    who = frame["participant_id"].astype(str)
    out = []
    for held in participant_folds(frame, folds, seed):
        in_test = who.isin(held).to_numpy()
        out.append((np.flatnonzero(keep & ~in_test), np.flatnonzero(keep & in_test)))
    return out


# -- building and fitting models ---------------------------------------------------------------


def _factory_signature(spec: TeacherSpec) -> inspect.Signature | None:
    try:
        return inspect.signature(resolve(spec.factory))
    except (TypeError, ValueError):
        return None


def resolve_params(spec: TeacherSpec, params: Mapping[str, Any] | None = None, seed: int = 0) -> dict:
    """The factory keyword arguments of a fit: the spec's defaults, ``params``, and the seed.

    ``random_state`` is the seed unless ``params`` sets it. An unknown parameter is an
    :class:`EvaluationError` listing the teacher's parameters.
    """
    if spec.family != "learned":
        raise EvaluationError(
            f"teacher {spec.name!r} is {spec.family}, not learned: only learned teachers have a decision model to fit"
        )
    resolved = {**dict(spec.params), **dict(params or {})}
    signature = _factory_signature(spec)
    if signature is not None:
        accepted = signature.parameters
        takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in accepted.values())
        unknown = [k for k in resolved if k not in accepted] if not takes_any else []
        if unknown:
            known = ", ".join(k for k in accepted if k != "random_state")
            raise EvaluationError(
                f"teacher {spec.name!r} has no parameter {unknown[0]!r}; its parameters are: {known}"
            )
        if "random_state" in accepted or takes_any:
            resolved.setdefault("random_state", seed)
    check_params(spec, params)  # types and finiteness against the declared defaults
    return resolved


def build_model(spec: TeacherSpec, params: Mapping[str, Any] | None = None, seed: int = 0) -> Any:
    """An unfitted decision model of ``spec`` with :func:`resolve_params`."""
    resolved = resolve_params(spec, params, seed)
    with blame_params(spec, params or {}):
        return resolve(spec.factory)(**resolved)


def fit_with_groups(model: Any, X: np.ndarray, y: np.ndarray, groups: np.ndarray) -> Any:
    """``model.fit(X, y, groups=groups)`` when its ``fit`` takes ``groups`` (the participant of each row,
    for inner participant folds), else ``model.fit(X, y)``."""
    try:
        takes = "groups" in inspect.signature(model.fit).parameters
    except (TypeError, ValueError):
        takes = False
    return model.fit(X, y, groups=groups) if takes else model.fit(X, y)


def feature_set_of(resolved: Mapping[str, Any]) -> str:
    """The feature set a fit with these resolved params reads (its ``features`` param; ``paper``
    when the teacher has none), or an :class:`EvaluationError` naming the sets."""
    name = resolved.get("features", DEFAULT_FEATURE_SET)
    if name not in FEATURE_SETS:
        raise EvaluationError(f"features must be one of {', '.join(FEATURE_SETS)}, got {name!r}")
    return name


def feature_matrix(frame: pd.DataFrame, feature_set: str = DEFAULT_FEATURE_SET) -> np.ndarray:
    """The one feature function on a dataset's rows; the ``history`` set judges moves with the
    registered tasks' ``optimal_actions_by_state()`` (:func:`hirlbench.fit.deploy.optimal_tables`)."""
    if feature_set == DEFAULT_FEATURE_SET:
        return compute_features(frame)
    from hirlbench.fit.deploy import optimal_tables

    return compute_features(frame, feature_set, optimal_tables(frame["task"].unique()))


def fit_teacher_model(
    spec: TeacherSpec, frame: pd.DataFrame, params: Mapping[str, Any] | None = None, seed: int = 0
) -> Any:
    """``spec``'s decision model fitted on every row of ``frame`` (features via ``compute_features``);
    loaded from the fit cache (:mod:`hirlbench.fit.cache`) where the same fit was made before."""
    from hirlbench.fit import cache

    model = build_model(spec, params, seed)
    check_built(spec, model, params or {})
    resolved = resolve_params(spec, params, seed)
    X = feature_matrix(frame, feature_set_of(resolved))
    y, groups = label_codes(frame), frame["participant_id"].astype(str).to_numpy()
    key = cache.fit_key(spec, model, resolved, X, y, groups)
    hit = cache.load(key)
    if hit is not None:
        return hit[0]
    start = time.perf_counter()
    with blame_params(spec, params or {}):
        fit_with_groups(model, X, y, groups)
    cache.store(key, model, time.perf_counter() - start)
    return model


# -- scores ------------------------------------------------------------------------------------


def _importance_map(values: Any, names: tuple[str, ...]) -> dict[str, float] | None:
    if values is None:
        return None
    values = np.asarray(values, dtype=float).ravel()
    if values.shape != (len(names),):
        return None
    return {name: float(v) for name, v in zip(names, values)}


def feature_importances(model: Any) -> dict | None:
    """``{feature: value}``, ``{"stage1": {...}, "stage2": {...}}`` for layered models, or None
    (the names of the model's feature set, ``features``)."""
    names = FEATURE_SETS.get(getattr(model, "features", DEFAULT_FEATURE_SET), FEATURE_SETS[DEFAULT_FEATURE_SET])
    stages = {}
    for stage in ("stage1", "stage2"):
        try:
            stages[stage] = _importance_map(getattr(model, f"{stage}_feature_importances_"), names)
        except AttributeError:
            continue
    if stages:
        return stages
    try:
        return _importance_map(model.feature_importances_, names)
    except AttributeError:
        return None


def predictive_metrics(registry: Any = None) -> list[Any]:
    """The registered predictive metrics, in registration order (their names are record fields)."""
    if registry is None:
        from hirlbench.plugin.manager import get_registry

        registry = get_registry()
    return registry.metrics_of("predictive")


def headline_score(y_true: np.ndarray, y_pred: np.ndarray) -> float:
    """The rank-1 registered predictive metric (macro-F1 for the built-ins) of one prediction."""
    from hirlbench.plugin.manager import get_registry

    return get_registry().headline("predictive")(y_true, y_pred)


def scores(y_true: np.ndarray, y_pred: np.ndarray) -> dict:
    """Per-class precision/recall/F1/support, every registered predictive metric, confusion matrix."""
    from sklearn.metrics import confusion_matrix, precision_recall_fscore_support

    codes = list(range(len(LABELS)))
    precision, recall, f1, support = precision_recall_fscore_support(
        y_true, y_pred, labels=codes, zero_division=0
    )
    return {
        "per_class": {
            name: {
                "precision": float(precision[i]),
                "recall": float(recall[i]),
                "f1": float(f1[i]),
                "support": int(support[i]),
            }
            for i, name in enumerate(LABELS)
        },
        **{m.name: m(y_true, y_pred) for m in predictive_metrics()},
        "confusion_matrix": confusion_matrix(y_true, y_pred, labels=codes).tolist(),
    }


def probability_scores(proba: np.ndarray, y: np.ndarray) -> dict:
    """``nll`` (:func:`hirlbench.fit.scores.decision_nll`) and ``brier`` of out-of-fold probabilities."""
    from hirlbench.fit.scores import brier, decision_nll

    return {"nll": round(decision_nll(proba, y), 4), "brier": round(brier(proba, y), 4)}


def model_nodes(model: Any) -> int | None:
    """Tree nodes of a fitted model (every tree of every stage), or None when it has no trees."""
    total, found = 0, False
    for name in ("stage1_", "stage2_", "estimator_"):
        part = getattr(model, name, None)
        while hasattr(part, "steps"):
            part = part.steps[-1][1]
        for tree in getattr(part, "estimators_", None) or ([part] if hasattr(part, "tree_") else []):
            tree = getattr(tree, "tree_", None)
            if tree is not None:
                total, found = total + int(tree.node_count), True
        booster = getattr(part, "get_booster", None)
        if booster is not None:
            frame = booster().trees_to_dataframe()
            total, found = total + int(len(frame)), True
    return total if found else None


def _as_dataset(dataset: Dataset | pd.DataFrame) -> Dataset:
    if isinstance(dataset, Dataset):
        return dataset
    return Dataset(name="frame", path="", sha256="", frame=dataset)


def evaluate_teacher(spec: TeacherSpec, dataset: Dataset | pd.DataFrame, protocol: str, seed: int, **options: Any) -> dict:
    """Fit ``spec`` on the protocol's training rows and score it on its test rows: one record
    (``options``: ``params``, ``folds``, as :func:`fit_and_score`)."""
    return fit_and_score(spec, dataset, protocol, seed, **options)[0]


class FitResult(NamedTuple):
    """What :func:`fit_and_score` returns: the predictive record, one fitted model per fold (one
    for ``paper``), the (train, test) row positions each was fitted and scored on, and (with
    ``compile_check``) each fold's :class:`~hirlbench.fit.compile.CompiledModel`, or the
    :class:`~hirlbench.fit.compile.CompileError` that says why it could not be compiled."""

    record: dict
    models: list[Any]
    splits: list[tuple[np.ndarray, np.ndarray]]
    compiled: list[Any] | None = None


class FoldOutputs(NamedTuple):
    """What a fitted fold gives besides its model: its test rows' labels and probabilities (None: the
    model only predicts labels) and, when asked, its compiled model or the error of compiling it."""

    labels: np.ndarray
    proba: np.ndarray | None
    compiled: Any = None


def fold_outputs(model: Any, X_test: np.ndarray, X_check: np.ndarray | None = None) -> FoldOutputs:
    """A fitted fold's :class:`FoldOutputs`: where its fit ran (a worker, when folds fit in parallel),
    so scoring and compiling the folds run in parallel too. ``X_check``: compile the model and prove
    it equal to the fitted one on these rows (:func:`~hirlbench.fit.compile.compile_model`)."""
    labels = np.asarray(model.predict(X_test)).astype(int)
    proba = np.asarray(model.predict_proba(X_test), dtype=float) if hasattr(model, "predict_proba") else None
    compiled = None
    if X_check is not None:
        from hirlbench.fit.compile import CompileError, compile_model

        try:
            compiled = compile_model(model, X_check=X_check)
        except CompileError as exc:  # e.g. a plugin's own classifier: the caller deploys it as fitted
            compiled = exc
    return FoldOutputs(labels, proba, compiled)


def _fit_one(model: Any, X: np.ndarray, y: np.ndarray, groups: np.ndarray, spec: TeacherSpec,
             params: Mapping[str, Any], X_test: np.ndarray, compile_check: bool) -> tuple[Any, float, FoldOutputs]:
    """Fit one fold's model (with the participant of every row, :func:`fit_with_groups`); the model,
    its fit seconds and its :func:`fold_outputs` (run in a worker when folds fit in parallel)."""
    from hirlbench.run.workers import keep_worker_caches

    keep_worker_caches()  # a worker that fits a fold runs sessions next: loky should not replace it
    start = time.perf_counter()
    with blame_params(spec, params):
        fit_with_groups(model, X, y, groups)
    seconds = time.perf_counter() - start
    return model, seconds, fold_outputs(model, X_test, X if compile_check else None)


def _fit_folds(jobs: list[tuple], spec: TeacherSpec, params: Mapping[str, Any], resolved: Mapping[str, Any],
               n_jobs: int, tests: Sequence[np.ndarray], compile_check: bool) -> list[tuple[Any, float, FoldOutputs]]:
    """``(model, fit seconds, outputs)`` of every fold k (``outputs``: :func:`fold_outputs` on its
    test rows ``tests[k]``, compiled and checked on its training rows with ``compile_check``): from
    the fit cache (:mod:`hirlbench.fit.cache`) where the same fit was made before, the others
    fitted (in ``n_jobs`` processes when > 1, each fold's outputs where it was fitted) and kept."""
    from hirlbench.fit import cache

    keys = [cache.fit_key(spec, m, resolved, Xt, yt, gt) for m, Xt, yt, gt in jobs]
    out_keys = [cache.outputs_key(k, X_test, compile_check) for k, X_test in zip(keys, tests)]
    fitted: list[Any] = [cache.load(k) for k in keys]
    todo = [i for i, hit in enumerate(fitted) if hit is None]
    for i, hit in enumerate(fitted):
        if hit is not None:
            model = hit[0]
            out = cache.load_outputs(out_keys[i], model)
            if out is None:
                out = fold_outputs(model, tests[i], jobs[i][1] if compile_check else None)
                cache.store_outputs(out_keys[i], out)
            fitted[i] = (*hit, out)
    if n_jobs > 1 and len(todo) > 1:
        from joblib import Parallel, delayed

        made = Parallel(n_jobs=min(n_jobs, len(todo)), backend="loky")(
            delayed(_fit_one)(*jobs[i], spec, params, tests[i], compile_check) for i in todo)
    else:
        made = [_fit_one(*jobs[i], spec, params, tests[i], compile_check) for i in todo]
    for i, (model, seconds, out) in zip(todo, made):
        fitted[i] = (model, seconds, out)
        if cache.store(keys[i], model, seconds):  # outputs are kept only beside their fit
            cache.store_outputs(out_keys[i], out)
    return fitted


def fit_and_score(
    spec: TeacherSpec,
    dataset: Dataset | pd.DataFrame,
    protocol: str,
    seed: int,
    params: Mapping[str, Any] | None = None,
    folds: int = DEFAULT_FOLDS,
    *,
    features: np.ndarray | None = None,
    n_jobs: int = 1,
    compile_check: bool = False,
) -> FitResult:
    """:func:`evaluate_teacher`'s record, the fitted models and their splits (:class:`FitResult`).

    Cross-fitted protocols pool the out-of-fold predictions; ``fold_participants`` lists each
    fold's held-out participants, so fold ``k``'s model is deployed only against them.
    ``features``: the dataset's feature matrix of the fit's feature set (the teacher's ``features``
    param, :func:`feature_set_of`) if the caller has computed it already (the one feature
    function's output); ``n_jobs`` > 1 fits the folds in that many processes (each fold's
    model is built with its own parameters and seed, so the models are the same either way), each
    fold scored (and, with ``compile_check``, compiled and checked on its training rows) in the
    process that fitted it (:func:`fold_outputs`).
    """
    data = _as_dataset(dataset)
    frame = data.frame
    resolved = resolve_params(spec, params, seed)
    splits = fold_splits(frame, protocol, seed, folds)
    X = feature_matrix(frame, feature_set_of(resolved)) if features is None else features
    y = label_codes(frame)
    present = sorted({LABELS[int(c)] for c in np.unique(y)})
    if len(present) < 2:  # every model scores the same trivial macro-F1: nothing is measured
        raise EvaluationError(
            f"dataset {data.name!r} has only {', '.join(map(repr, present)) or 'no'} labels; predicting teaching "
            "decisions needs at least two of 'none', 'demonstration' and 'feedback'")
    participants = frame["participant_id"].astype(str)
    groups = participants.to_numpy()
    built = []
    for train, test in splits:
        if len(train) == 0 or len(test) == 0:
            raise EvaluationError(f"the {protocol} split of dataset {data.name!r} left no rows on one side")
        with blame_params(spec, params or {}):
            model = resolve(spec.factory)(**resolved)
        check_built(spec, model, params or {})
        built.append(model)
    jobs = [(model, X[train], y[train], groups[train]) for model, (train, _) in zip(built, splits)]
    fitted = _fit_folds(jobs, spec, params or {}, resolved, n_jobs, [X[test] for _, test in splits], compile_check)
    models, tests, preds, probas, fold_f1 = [], [], [], [], []
    fit_seconds = sum(seconds for _, seconds, _ in fitted)
    for (model, _, out), (_, test) in zip(fitted, splits):
        models.append(model)
        tests.append(test)
        preds.append(out.labels)
        if out.proba is not None:  # a plugin's model may only predict labels: no nll then
            probas.append(out.proba)
        fold_f1.append(headline_score(y[test], out.labels))
    test_all = np.concatenate(tests)
    pred_all = np.concatenate(preds)
    cross = protocol != "paper"
    return FitResult({
        "kind": "predictive",
        "teacher": spec.name,
        "teacher_version": spec.version,
        "plugin": spec.plugin,
        "params": json_ready(resolved),
        "protocol": protocol,
        "seed": seed,
        **_split_sizes(splits, test_all, participants, protocol),
        **scores(y[test_all], pred_all),
        **(probability_scores(np.concatenate(probas), y[test_all]) if len(probas) == len(models)
           else {"nll": None, "brier": None}),
        "nodes": model_nodes(models[0]),
        "fold_macro_f1": [round(f, 4) for f in fold_f1] if cross else None,
        "fold_macro_f1_sd": round(float(np.std(fold_f1)), 4) if cross else None,
        "fold_participants": (
            [sorted(participants.iloc[t].unique().tolist()) for t in tests] if cross else None
        ),
        "feature_importances": feature_importances(models[0]),
        "sampler_fallback": sorted({m for model in models for m in getattr(model, "sampler_fallback_", [])}),
        "fit_seconds": round(fit_seconds, 4),
        "dataset": data.name,
        "dataset_sha256": data.sha256,
    }, models, splits, [out.compiled for _, _, out in fitted] if compile_check else None)


def _split_sizes(splits: list, test: np.ndarray, participants: pd.Series, protocol: str) -> dict:
    """The size fields of a predictive record: folds, mean training rows/participants per fold, test totals."""
    return {
        "folds": len(splits) if protocol != "paper" else None,
        "n_train": int(round(np.mean([len(tr) for tr, _ in splits]))),
        "n_test": int(len(test)),
        "n_train_participants": int(round(np.mean([participants.iloc[tr].nunique() for tr, _ in splits]))),
        "n_test_participants": int(participants.iloc[test].nunique()),
    }


#: the optional per-row columns with the generating process's own decision probabilities
GENERATOR_PROBABILITIES: tuple[str, str, str] = ("p_none", "p_demonstration", "p_feedback")
_WEIGHT_GRID = np.geomspace(1.0, 200.0, 24)


def _ceiling_weights(P: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Class weights ``w`` (none fixed at 1) maximising the headline predictive metric (macro-F1)
    of ``argmax(P * w)`` on ``(P, y)``."""
    from hirlbench.plugin.manager import get_registry

    spec = get_registry().headline("predictive")
    metric, sign = resolve(spec.fn), 1.0 if spec.higher_is_better else -1.0
    best, best_w = -math.inf, np.ones(3)
    for w_demo in _WEIGHT_GRID:
        for w_fb in _WEIGHT_GRID:
            w = np.array([1.0, w_demo, w_fb])
            f1 = sign * metric(y, np.argmax(P * w, axis=1))
            if f1 > best:
                best, best_w = f1, w
    return best_w


def generator_record(
    dataset: Dataset | pd.DataFrame, protocol: str, seed: int, folds: int = DEFAULT_FOLDS
) -> dict | None:
    """The predictive ceiling under ``protocol``: scores of a predictor that knows the generator's
    true decision probabilities (synthetic data only; ``None`` when the file has no such columns).

    It predicts ``argmax_k P_k * w_k``, the class weights ``w`` chosen on the protocol's training
    rows to maximise macro-F1 (the rule a model with perfect probabilities would be tuned to),
    and is scored on the same test rows as every model.
    """
    data = _as_dataset(dataset)
    frame = data.frame
    if not all(c in frame.columns for c in GENERATOR_PROBABILITIES):
        return None
    splits = fold_splits(frame, protocol, seed, folds)
    P = frame[list(GENERATOR_PROBABILITIES)].to_numpy(dtype=float)
    y = label_codes(frame)
    tests, preds = [], []
    for train, test in splits:
        weights = _ceiling_weights(P[train], y[train])
        tests.append(test)
        preds.append(np.argmax(P[test] * weights, axis=1))
    test = np.concatenate(tests)
    # rows inside a demonstration carry p_demonstration 1 (the teacher is not asked there)
    P_test = P[test] / P[test].sum(axis=1, keepdims=True)
    participants = frame["participant_id"].astype(str)
    return _reference_record(
        "generator", "generator ceiling (synthetic data only)",
        {"rule": "argmax(p * w), w per fold", "w": [round(float(v), 4) for v in weights]},
        data, protocol, seed, splits, test, participants, y[test], np.concatenate(preds), P_test)


def constant_rate_record(dataset: Dataset | pd.DataFrame, protocol: str, seed: int, folds: int = DEFAULT_FOLDS) -> dict:
    """The ``constant_rate`` baseline under ``protocol``: every test row gets its fold's training
    label shares as probabilities (``nll`` = their cross-entropy) and the majority label as
    prediction. The row a decision model's ``nll`` must beat to have learned anything about *when*."""
    from hirlbench.fit.scores import label_shares

    data = _as_dataset(dataset)
    frame = data.frame
    splits = fold_splits(frame, protocol, seed, folds)
    y = label_codes(frame)
    tests, preds, probas, shares = [], [], [], []
    for train, test in splits:
        p = label_shares(y[train])
        shares.append(p)
        tests.append(test)
        probas.append(np.tile(p, (len(test), 1)))
        preds.append(np.full(len(test), int(np.argmax(p))))
    test = np.concatenate(tests)
    participants = frame["participant_id"].astype(str)
    return _reference_record(
        "constant_rate", "constant rate baseline (training folds' label shares)",
        {"rule": "P = training label shares, per fold", "shares": [[round(float(v), 4) for v in p] for p in shares]},
        data, protocol, seed, splits, test, participants, y[test], np.concatenate(preds), np.concatenate(probas))


def _reference_record(name: str, reference: str, params: dict, data: Dataset, protocol: str, seed: int, splits: list,
                      test: np.ndarray, participants: pd.Series, y_test: np.ndarray, y_pred: np.ndarray,
                      proba: np.ndarray) -> dict:
    """A reference row's predictive record (the generator, the constant rate): scored like a model's."""
    return {
        "kind": "predictive",
        "teacher": name,
        "reference": reference,
        "teacher_version": None,
        "plugin": None,
        "params": params,
        "protocol": protocol,
        "seed": seed,
        **_split_sizes(splits, test, participants, protocol),
        **scores(y_test, y_pred),
        **probability_scores(proba, y_test),
        "feature_importances": None,
        "sampler_fallback": [],
        "fit_seconds": 0.0,
        "dataset": data.name,
        "dataset_sha256": data.sha256,
    }


def content_valence_agreement(model: Any, dataset: Dataset | pd.DataFrame, seed: int, folds: int = DEFAULT_FOLDS) -> dict:
    """Cross-fitted agreement of a learned teacher's deployed feedback sign with held-out people's
    (:func:`hirlbench.fit.deploy.valence_agreement` with the model's ``content`` option, default
    ``"model"``), over the participant folds a run deploys with."""
    from hirlbench.fit.deploy import valence_agreement

    frame = _as_dataset(dataset).frame
    mode = getattr(model, "content", "model")
    return {"content": mode, **valence_agreement(frame, participant_folds(frame, folds, seed), mode)}


def content_demo_move_accuracy(dataset: Dataset | pd.DataFrame, seed: int, folds: int = DEFAULT_FOLDS) -> dict:
    """Cross-fitted accuracy of demonstrated moves (:func:`hirlbench.fit.deploy.demo_move_accuracy`:
    the learned move model, the recorded-state lookup, the optimal-move baseline) over the
    participant folds a run deploys with."""
    from hirlbench.fit.deploy import demo_move_accuracy

    frame = _as_dataset(dataset).frame
    return demo_move_accuracy(frame, participant_folds(frame, folds, seed))
