"""Learned teachers: scikit-learn-compatible decision models over the paper's six features.

Each spec's factory is a lazy ``"hirlbench_teachers.models:<name>"`` string, so listing the
teachers imports neither scikit-learn nor xgboost. ``params`` are the factory's defaults (the
random state comes from the run's seed); ``search_space(trial)`` proposes factory params for
``hirlbench tune``. See docs/teachers-learned.md.
"""

from __future__ import annotations

from typing import Any

from hirlbench import TeacherSpec

_MODELS = "hirlbench_teachers.models"

#: scikit-learn's forest defaults: the paper's forests (``paper_*`` teachers, the resampling variants)
_FOREST = {"n_estimators": 100, "max_depth": None, "min_samples_leaf": 1, "max_features": "sqrt"}
#: the regularised forest chosen by grouped cross-validation (docs/teachers-learned.md, "Defaults")
_TUNED_FOREST = {"n_estimators": 100, "max_depth": None, "min_samples_leaf": 100, "max_features": "sqrt"}
#: calibrated probabilities and a decision rule tuned on 3 inner participant folds, learned content
_POST = {"calibration": "multinomial", "tune_decision": True, "inner_folds": 3, "content": "model"}
#: the paper's pipeline: no calibration, the plain rule, the recorded-state content lookup
_PAPER_POST = {"calibration": None, "tune_decision": False, "inner_folds": 3, "content": "lookup"}
_BOOSTER = {
    "n_estimators": 200,
    "max_depth": 6,
    "learning_rate": 0.1,
    "subsample": 1.0,
    "colsample_bytree": 1.0,
    "min_child_weight": 1.0,
    "reg_lambda": 1.0,
    "class_weight": None,
}
#: the regularised booster chosen by grouped cross-validation
_TUNED_BOOSTER = {**_BOOSTER, "n_estimators": 200, "max_depth": 3, "learning_rate": 0.05, "min_child_weight": 10.0}


# -- search spaces: trial -> factory params ---------------------------------------------------


def logistic_space(trial: Any) -> dict:
    """Regularisation strength and class weighting."""
    return {
        "C": trial.suggest_float("C", 1e-3, 1e2, log=True),
        "class_weight": trial.suggest_categorical("class_weight", [None, "balanced"]),
    }


def forest_space(trial: Any) -> dict:
    """Size and shape of the forest (shared by both stages of a layered model)."""
    return {
        "n_estimators": trial.suggest_int("n_estimators", 50, 400, step=50),
        "max_depth": trial.suggest_categorical("max_depth", [None, 6, 10, 16, 24]),
        "min_samples_leaf": trial.suggest_int("min_samples_leaf", 1, 32, log=True),
        "max_features": trial.suggest_categorical("max_features", ["sqrt", "log2", None]),
    }


def weighted_forest_space(trial: Any) -> dict:
    """:func:`forest_space` plus the forest's own class weighting."""
    return {
        **forest_space(trial),
        "class_weight": trial.suggest_categorical("class_weight", [None, "balanced", "balanced_subsample"]),
    }


def booster_space(trial: Any) -> dict:
    """The usual xgboost knobs and class weighting."""
    return {
        "n_estimators": trial.suggest_int("n_estimators", 50, 500, step=50),
        "max_depth": trial.suggest_int("max_depth", 2, 10),
        "learning_rate": trial.suggest_float("learning_rate", 0.01, 0.3, log=True),
        "subsample": trial.suggest_float("subsample", 0.5, 1.0),
        "colsample_bytree": trial.suggest_float("colsample_bytree", 0.5, 1.0),
        "min_child_weight": trial.suggest_float("min_child_weight", 1.0, 20.0, log=True),
        "reg_lambda": trial.suggest_float("reg_lambda", 1e-3, 10.0, log=True),
        "class_weight": trial.suggest_categorical("class_weight", [None, "balanced"]),
    }


def smote_forest_space(trial: Any) -> dict:
    """:func:`forest_space` plus SMOTE's neighbourhood size."""
    return {"k_neighbors": trial.suggest_int("k_neighbors", 2, 10), **forest_space(trial)}


def borderline_forest_space(trial: Any) -> dict:
    """:func:`smote_forest_space` plus Borderline-SMOTE's danger neighbourhood and kind."""
    return {
        **smote_forest_space(trial),
        "m_neighbors": trial.suggest_int("m_neighbors", 5, 20),
        "kind": trial.suggest_categorical("kind", ["borderline-1", "borderline-2"]),
    }


def adasyn_forest_space(trial: Any) -> dict:
    """:func:`forest_space` plus ADASYN's neighbourhood size."""
    return {"n_neighbors": trial.suggest_int("n_neighbors", 2, 10), **forest_space(trial)}


def smote_enn_forest_space(trial: Any) -> dict:
    """:func:`smote_forest_space` plus the cleaning rule's neighbourhood size."""
    return {**smote_forest_space(trial), "enn_n_neighbors": trial.suggest_int("enn_n_neighbors", 2, 7)}


#: version 3 (issue 23): regularised, calibrated, tuned rule, learned content
VERSION = 3


def post_space(trial: Any) -> dict:
    """Whether to calibrate and tune the rule (searched with every tuned teacher's own space)."""
    return {"calibration": trial.suggest_categorical("calibration", [None, "multinomial"])}


def tuned_forest_space(trial: Any) -> dict:
    """:func:`weighted_forest_space` plus :func:`post_space`."""
    return {**weighted_forest_space(trial), **post_space(trial)}


def tuned_booster_space(trial: Any) -> dict:
    """:func:`booster_space` plus :func:`post_space`."""
    return {**booster_space(trial), **post_space(trial)}


def tuned_logistic_space(trial: Any) -> dict:
    """:func:`logistic_space` plus :func:`post_space`."""
    return {**logistic_space(trial), **post_space(trial)}


def _learned(name: str, description: str, params: dict, search_space: Any, version: int = VERSION) -> TeacherSpec:
    return TeacherSpec(
        name=name,
        factory=f"{_MODELS}:{name}",
        family="learned",
        description=description,
        version=version,
        params=params,
        search_space=search_space,
    )


#: the paper's Fig. 3: intervene if stage 1 says so, then stage 2 picks the type ("argmax": the composed argmax)
_LAYERED = {"decision": "staged"}
#: the tuned layered teachers: argmax(P * w) on calibrated probabilities, w tuned on inner folds (grouped CV
#: chose it over tuned staged thresholds: macro-F1 0.404 vs 0.396, demonstration recall 0.09 vs 0.03)
_TUNED_LAYERED = {"decision": "argmax"}

LEARNED_TEACHERS: tuple[TeacherSpec, ...] = (
    _learned(
        "logistic",
        "Paper baseline: standardised features + multinomial logistic regression, calibrated, tuned rule.",
        {"C": 1.0, "class_weight": None, "max_iter": 1000, **_POST},
        tuned_logistic_space,
    ),
    _learned(
        "flat_rf",
        "Flat model: one regularised random forest over none / demonstration / feedback, calibrated, tuned rule.",
        {**_TUNED_FOREST, "class_weight": None, **_POST, "n_jobs": 1},
        tuned_forest_space,
    ),
    _learned(
        "layered_rf",
        "Layered model: forest 1 decides whether to intervene, forest 2 demonstration or feedback; regularised, "
        "calibrated, class weights of the rule tuned.",
        {**_TUNED_FOREST, "class_weight": None, **_TUNED_LAYERED, **_POST, "n_jobs": 1},
        tuned_forest_space,
    ),
    _learned(
        "personal_layered_rf",
        "layered_rf with per-person random effects fitted on the training participants; one person drawn per session.",
        {**_TUNED_FOREST, "class_weight": None, **_TUNED_LAYERED, **_POST, "prior_sd": 1.5, "n_jobs": 1},
        tuned_forest_space,
    ),
    _learned(
        "paper_flat_rf",
        "The paper's flat model as published: a 100-tree unpruned random forest, argmax, recorded-state content.",
        {**_FOREST, "class_weight": None, **_PAPER_POST, "n_jobs": 1},
        weighted_forest_space,
    ),
    _learned(
        "paper_layered_rf",
        "The paper's layered model as published: unpruned forests, Fig. 3's staged rule, recorded-state content.",
        {**_FOREST, "class_weight": None, **_LAYERED, **_PAPER_POST, "n_jobs": 1},
        weighted_forest_space,
    ),
    _learned(
        "xgboost",
        "Gradient-boosted trees (xgboost) over the three labels, shallow and calibrated, tuned rule.",
        {**_TUNED_BOOSTER, **_POST, "n_jobs": 1},
        tuned_booster_space,
    ),
    _learned(
        "layered_xgboost",
        "The layered model with xgboost in both stages, calibrated, class weights of the rule tuned.",
        {**_TUNED_BOOSTER, **_TUNED_LAYERED, **_POST, "n_jobs": 1},
        tuned_booster_space,
    ),
    _learned(
        "smote_flat_rf",
        "SMOTE oversampling (fit only), then the flat random forest.",
        {"k_neighbors": 5, **_FOREST, "n_jobs": 1},
        smote_forest_space,
    ),
    _learned(
        "smote_layered_rf",
        "The layered random forest with SMOTE inside each stage.",
        {"k_neighbors": 5, **_FOREST, **_LAYERED, "n_jobs": 1},
        smote_forest_space,
    ),
    _learned(
        "borderline_smote_layered_rf",
        "The layered random forest with Borderline-SMOTE inside each stage.",
        {"k_neighbors": 5, "m_neighbors": 10, "kind": "borderline-1", **_FOREST, **_LAYERED, "n_jobs": 1},
        borderline_forest_space,
    ),
    _learned(
        "adasyn_layered_rf",
        "The layered random forest with ADASYN inside each stage (SMOTE where ADASYN cannot, recorded).",
        {"n_neighbors": 5, **_FOREST, **_LAYERED, "n_jobs": 1},
        adasyn_forest_space,
    ),
    _learned(
        "smote_tomek_layered_rf",
        "The layered random forest with SMOTE + Tomek-link cleaning inside each stage.",
        {"k_neighbors": 5, **_FOREST, **_LAYERED, "n_jobs": 1},
        smote_forest_space,
    ),
    _learned(
        "smote_enn_layered_rf",
        "The layered random forest with SMOTE + edited-nearest-neighbours cleaning inside each stage.",
        {"k_neighbors": 5, "enn_n_neighbors": 3, **_FOREST, **_LAYERED, "n_jobs": 1},
        smote_enn_forest_space,
    ),
    _learned(
        "balanced_rf",
        "imbalanced-learn's balanced random forest: every tree grown on a class-balanced bootstrap.",
        {**_FOREST, "n_jobs": 1},
        forest_space,
    ),
)
