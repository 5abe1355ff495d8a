"""Decision models of the learned teachers: scikit-learn classifiers over the paper's 6 features.

Every model here answers with the three teaching labels ``0`` none, ``1`` demonstration,
``2`` feedback: ``classes_`` is always ``[0, 1, 2]`` and ``predict_proba`` always has three
columns, even when a label is missing from the training rows (its probability is then 0).

Two meta-estimators carry all of them:

- :class:`FlatClassifier` wraps one estimator that predicts the three labels directly.
- :class:`LayeredClassifier` is the paper's layered model (Fig. 3): stage 1 decides *whether*
  to intervene (none vs any), stage 2, fitted on intervention rows only, decides *how*
  (demonstration vs feedback).

The module-level factory functions (``logistic``, ``flat_rf``, ``layered_rf``, ...) are what the
teacher specs in :mod:`hirlbench_teachers.learned` point to; each returns an unfitted model.
Samplers of imbalanced-learn always sit inside an :class:`imblearn.pipeline.Pipeline`, so they
run during ``fit`` only.
"""

from __future__ import annotations

import functools
import inspect
import warnings
from typing import Any, Callable

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin, clone
from sklearn.utils.class_weight import compute_sample_weight
from sklearn.utils.validation import check_is_fitted, validate_data

from hirlbench.data.features import FEATURE_SETS, check_feature_set
from hirlbench.fit import calibration as cal
from hirlbench.sim.teaching import DEMONSTRATION, FEEDBACK, NONE

CLASSES = np.array([NONE, DEMONSTRATION, FEEDBACK])


class SamplerFallbackWarning(UserWarning):
    """A sampler could not resample the training rows and its fallback was used instead."""


# -- fitting one stage -------------------------------------------------------------------------


def _seed_everything(estimator: Any, random_state: Any) -> Any:
    """``estimator`` with every nested ``random_state`` parameter set to ``random_state``."""
    if random_state is None:
        return estimator
    params = estimator.get_params(deep=True)
    names = [k for k in params if k == "random_state" or k.endswith("__random_state")]
    if names:
        estimator.set_params(**{k: random_state for k in names})
    return estimator


def _has_sampler(estimator: Any) -> bool:
    steps = getattr(estimator, "steps", None) or []
    return any(hasattr(step, "fit_resample") for _, step in steps)


def _fit_stage(
    template: Any, X: np.ndarray, y: np.ndarray, n_classes: int, class_weight: Any, random_state: Any
) -> tuple[Any, np.ndarray]:
    """Fit a clone of ``template`` on the labels present in ``y`` (codes ``0..n_classes-1``).

    Returns ``(fitted, present)``: ``present`` are the label codes seen; the clone is fitted on
    their positions ``0..len(present)-1`` (xgboost needs contiguous labels). With fewer than two
    labels present there is nothing to learn and ``fitted`` is None (a constant answer).
    """
    present = np.unique(y)
    if len(present) < 2:
        return None, present
    estimator = _seed_everything(clone(template), random_state)
    encoded = np.searchsorted(present, y)
    fit_params = {}
    if class_weight is not None:
        if _has_sampler(estimator):
            raise ValueError(
                "class_weight re-weights training rows and cannot be combined with a resampling "
                "pipeline; weight the final estimator itself or drop the sampler"
            )
        # a plain pipeline hands the weights to its final step
        key = f"{estimator.steps[-1][0]}__sample_weight" if hasattr(estimator, "steps") else "sample_weight"
        fit_params[key] = compute_sample_weight(class_weight, encoded)
    estimator.fit(X, encoded, **fit_params)
    return estimator, present


def _stage_proba(fitted: Any, present: np.ndarray, X: np.ndarray, n_classes: int) -> np.ndarray:
    """Probabilities over all ``n_classes`` codes (0 for codes missing from training)."""
    out = np.zeros((X.shape[0], n_classes))
    if fitted is None:
        if len(present) == 1:
            out[:, present[0]] = 1.0
        else:  # no training rows at all: no preference
            out[:] = 1.0 / n_classes
        return out
    out[:, present] = fitted.predict_proba(X)
    return out


def _final_step(estimator: Any) -> Any:
    while hasattr(estimator, "steps"):
        estimator = estimator.steps[-1][1]
    return estimator


def stage_importances(fitted: Any) -> np.ndarray | None:
    """Feature importances of one fitted stage, or None when the model has none.

    Trees and boosted trees report their own ``feature_importances_``. A linear model reports
    the mean absolute coefficient per feature (on standardised features in the ``logistic``
    pipeline), normalised to sum to 1.
    """
    if fitted is None:
        return None
    final = _final_step(fitted)
    values = getattr(final, "feature_importances_", None)
    if values is None and hasattr(final, "coef_"):
        values = np.abs(np.atleast_2d(final.coef_)).mean(axis=0)
        total = values.sum()
        values = values / total if total > 0 else values
    return None if values is None else np.asarray(values, dtype=float)


def _fallbacks(stage_name: str, fitted: Any) -> list[str]:
    found = []
    for _, step in getattr(fitted, "steps", None) or []:
        if getattr(step, "fallback_used_", False):
            found.append(f"{stage_name}: {step.fallback_reason_}")
    return found


def _check_labels(y: np.ndarray) -> np.ndarray:
    y = np.asarray(y)
    if y.dtype.kind not in "iu":
        if y.dtype.kind == "f" and np.all(np.mod(y, 1) == 0):
            y = y.astype(int)
        else:
            raise ValueError(f"labels must be the integer codes 0, 1, 2; got dtype {y.dtype}")
    bad = np.setdiff1d(np.unique(y), CLASSES)
    if bad.size:
        raise ValueError(f"labels must be 0 none, 1 demonstration, 2 feedback; got {bad.tolist()}")
    return y


CALIBRATIONS = (None, "multinomial")
CONTENT = ("model", "lookup")
DEMO_CONTENT = ("lookup", "model")


class _TeachingClassifier(ClassifierMixin, BaseEstimator):
    """Shared three-label interface: ``classes_``, ``predict`` from ``predict_proba``, and the
    post-processing fitted on inner participant folds (calibration, a tuned decision rule).

    Subclasses implement ``_fit_raw(X, y) -> state`` (the model proper) and
    ``_raw_proba(state, X) -> (n, 3)``; :meth:`_fit_post` fits the model on inner folds of the
    training rows, then the calibrator and the rule on the out-of-fold probabilities.
    """

    def _check_post(self) -> None:
        if self.calibration not in CALIBRATIONS:
            raise ValueError(f"calibration must be None or 'multinomial', got {self.calibration!r}")
        if self.content not in CONTENT:
            raise ValueError(f"content must be 'model' or 'lookup', got {self.content!r}")
        check_feature_set(getattr(self, "features", "paper"))
        if getattr(self, "demo_content", "lookup") not in DEMO_CONTENT:
            raise ValueError(f"demo_content must be 'lookup' or 'model', got {self.demo_content!r}")
        if isinstance(self.inner_folds, bool) or not isinstance(self.inner_folds, int) or self.inner_folds < 2:
            raise ValueError(f"inner_folds must be a whole number >= 2, got {self.inner_folds!r}")

    def _rule_kind(self) -> str:
        return "weighted"

    def _fit_post(self, X: np.ndarray, y: np.ndarray, groups: Any) -> np.ndarray | None:
        """Fit the calibrator and the decision rule on out-of-fold probabilities of inner folds.

        Returns those out-of-fold probabilities (calibrated), or None when there is nothing to
        fit (``calibration=None`` and ``tune_decision=False``: the model's plain rule).
        """
        self.calibrator_ = None
        self.decision_weights_ = np.ones(3)
        self.thresholds_ = np.array([0.5, 0.5])
        if self.calibration is None and not self.tune_decision:
            return None
        seed = self.random_state if isinstance(self.random_state, (int, np.integer)) else None
        oof = np.zeros((len(y), 3))
        for held in cal.inner_folds(groups, len(y), self.inner_folds, seed):
            state = self._fit_raw(X[~held], y[~held])
            oof[held] = self._raw_proba(state, X[held])
        if self.calibration is not None:
            self.calibrator_ = cal.ProbabilityCalibrator().fit(oof, y)
            oof = self.calibrator_.transform(oof)
        if self.tune_decision:
            if self._rule_kind() == "staged":
                self.thresholds_ = cal.tune_thresholds(oof, y)
            else:
                self.decision_weights_ = cal.tune_weights(oof, y)
        return oof

    def decision_rule(self) -> tuple[str, np.ndarray] | None:
        """``("staged", (t1, t2))`` or ``("weighted", w)`` when the labels come from a fitted rule on
        the (calibrated) probabilities; None for the model's plain rule (argmax, or the stages' 0.5)."""
        if getattr(self, "calibrator_", None) is None and not getattr(self, "tune_decision", False):
            return None
        if self._rule_kind() == "staged":
            return "staged", np.asarray(self.thresholds_)
        return "weighted", np.asarray(self.decision_weights_)

    def _finish(self, P: np.ndarray) -> np.ndarray:
        calibrator = getattr(self, "calibrator_", None)
        return P if calibrator is None else calibrator.transform(P)

    def _rule_labels(self, P: np.ndarray) -> np.ndarray:
        kind, values = self.decision_rule()
        labels = cal.staged_labels(P, values) if kind == "staged" else cal.weighted_labels(P, values)
        return self.classes_[labels]

    def _validate_fit(self, X: Any, y: Any) -> tuple[np.ndarray, np.ndarray]:
        X, y = validate_data(self, X, y, dtype=np.float64)
        names = FEATURE_SETS[check_feature_set(getattr(self, "features", "paper"))]
        if X.shape[1] != len(names):
            raise ValueError(f"features={self.features!r} means {len(names)} columns ({', '.join(names)}), "
                             f"the rows given have {X.shape[1]}")
        y = _check_labels(y)
        self.classes_ = CLASSES.copy()
        return X, y

    def _validate_predict(self, X: Any) -> np.ndarray:
        check_is_fitted(self, "classes_")
        return validate_data(self, X, reset=False, dtype=np.float64)

    def predict(self, X: Any) -> np.ndarray:
        """The label code with the highest probability, or the fitted rule's label (:meth:`decision_rule`)."""
        P = self.predict_proba(X)
        if self.decision_rule() is not None:
            return self._rule_labels(P)
        return self.classes_[np.argmax(P, axis=1)]


class FlatClassifier(_TeachingClassifier):
    """One estimator predicting none / demonstration / feedback directly.

    estimator: any scikit-learn classifier (or an imbalanced-learn pipeline ending in one).
    class_weight: None, "balanced" or a mapping; applied as ``sample_weight`` to
        ``estimator.fit`` (for estimators without their own ``class_weight``, e.g. xgboost).
    calibration: None, or ``"multinomial"``: the probabilities are recalibrated by a
        :class:`hirlbench.fit.calibration.ProbabilityCalibrator` fitted on out-of-fold
        probabilities of ``inner_folds`` inner participant folds of the training rows.
    tune_decision: False (``predict`` is the argmax), or True: ``predict`` is
        ``argmax(P * w)`` with class weights ``w`` chosen on the same out-of-fold probabilities
        to maximise macro-F1 (``decision_weights_``).
    inner_folds: how many inner folds (by the participants ``fit`` is given as ``groups``;
        without groups, contiguous blocks of rows).
    content: what the deployed teacher says when it intervenes: ``"model"`` (the learned
        content model of :mod:`hirlbench.deploy`) or ``"lookup"`` (the recorded-state lookup).
    features: the feature set the model reads (:data:`hirlbench.data.features.FEATURE_SETS`):
        ``"paper"`` (the six) or ``"history"`` (twelve); ``fit`` checks the rows' width.
    demo_content: what the deployed teacher demonstrates: ``"lookup"`` (the recorded-state replay)
        or ``"model"`` (the learned demonstration-move model of :mod:`hirlbench.fit.deploy`).
    random_state: set on every nested ``random_state`` of ``estimator`` at fit time (None:
        leave them as they are); also seeds the inner folds.

    Fitted attributes: ``estimator_``, ``trained_classes_`` (the label codes seen in training),
    ``calibrator_``, ``decision_weights_``, ``feature_importances_`` (where the estimator has
    them), ``sampler_fallback_``.
    """

    def __init__(self, estimator: Any, class_weight: Any = None, calibration: str | None = None,
                 tune_decision: bool = False, inner_folds: int = 3, content: str = "model", random_state: Any = None,
                 features: str = "paper", demo_content: str = "lookup"):
        self.estimator = estimator
        self.class_weight = class_weight
        self.calibration = calibration
        self.tune_decision = tune_decision
        self.inner_folds = inner_folds
        self.content = content
        self.random_state = random_state
        self.features = features
        self.demo_content = demo_content

    def _fit_raw(self, X: np.ndarray, y: np.ndarray) -> tuple[Any, np.ndarray]:
        return _fit_stage(self.estimator, X, y, len(CLASSES), self.class_weight, self.random_state)

    def _raw_proba(self, state: tuple[Any, np.ndarray], X: np.ndarray) -> np.ndarray:
        return _stage_proba(state[0], state[1], X, len(CLASSES))

    def fit(self, X: Any, y: Any, groups: Any = None) -> "FlatClassifier":
        """Fit on feature rows ``X`` and label codes ``y``; ``groups``: the participant of each row
        (for the inner folds of calibration and the decision rule)."""
        self._check_post()
        X, y = self._validate_fit(X, y)
        self._fit_post(X, y, groups)
        self.estimator_, self.trained_classes_ = self._fit_raw(X, y)
        self.sampler_fallback_ = _fallbacks("model", self.estimator_)
        return self

    def predict_proba(self, X: Any) -> np.ndarray:
        """Probabilities of none, demonstration, feedback (three columns; calibrated where fitted so)."""
        X = self._validate_predict(X)
        return self._finish(_stage_proba(self.estimator_, self.trained_classes_, X, len(CLASSES)))

    @property
    def feature_importances_(self) -> np.ndarray:
        check_is_fitted(self, "estimator_")
        values = stage_importances(self.estimator_)
        if values is None:
            raise AttributeError(f"{type(_final_step(self.estimator)).__name__} has no feature importances")
        return values


class LayeredClassifier(_TeachingClassifier):
    """The paper's layered model: stage 1 "intervene?", stage 2 "demonstration or feedback?".

    stage1: a binary classifier fitted on all rows, target ``label != none``.
    stage2: a binary classifier fitted on intervention rows only, target ``label == demonstration``.
    class_weight: as in :class:`FlatClassifier`, applied within each stage to that stage's target.
    decision: how ``predict`` turns the stages into one label:
        ``"argmax"`` (default): the label with the highest composed probability, so ``predict``
        is the argmax of ``predict_proba`` as for every other model (deployment decides from
        the probabilities);
        ``"staged"``: the paper's Fig. 3 read literally: intervene when ``p1 >= 0.5``, then
        demonstration when ``p2 >= 0.5``, else feedback.
        They are not the same rule: where ``0.5 <= p1 < 1 / (1 + max(p2, 1 - p2))`` (e.g.
        ``p1 = 0.6, p2 = 0.5``: probabilities 0.4 / 0.3 / 0.3) ``staged`` intervenes and
        ``argmax`` does not. Both are functions of the composed probabilities
        (``p1 = 1 - P[none]``, ``p2 = P[demonstration] / p1``).
    calibration, inner_folds, content: as in :class:`FlatClassifier` (the calibrator acts on the
        composed three-label probabilities).
    tune_decision: True: the rule's parameters are chosen on the inner folds' out-of-fold
        (calibrated) probabilities to maximise macro-F1: the thresholds ``(t1, t2)`` of the staged
        rule (``thresholds_``: intervene iff ``1 - P[none] >= t1``, demonstration iff
        ``P[demo] / (P[demo] + P[feedback]) >= t2``), or the class weights of ``argmax(P * w)``.
    random_state: set on every nested ``random_state`` of both stages at fit time.

    ``predict_proba`` composes the stages: ``[1 - p1, p1 * p2, p1 * (1 - p2)]`` with
    ``p1 = P(intervene)`` and ``p2 = P(demonstration | intervene)`` (then calibrated, if fitted so).

    Fitted attributes: ``stage1_``, ``stage2_`` (None when a stage had a single class, which is
    then its constant answer), ``stage1_classes_``, ``stage2_classes_``, ``calibrator_``,
    ``thresholds_``, ``decision_weights_``, ``stage1_feature_importances_``,
    ``stage2_feature_importances_``, ``sampler_fallback_``.
    """

    def __init__(
        self,
        stage1: Any,
        stage2: Any,
        class_weight: Any = None,
        decision: str = "argmax",
        calibration: str | None = None,
        tune_decision: bool = False,
        inner_folds: int = 3,
        content: str = "model",
        random_state: Any = None,
        features: str = "paper", demo_content: str = "lookup",
    ):
        self.stage1 = stage1
        self.stage2 = stage2
        self.class_weight = class_weight
        self.decision = decision
        self.calibration = calibration
        self.tune_decision = tune_decision
        self.inner_folds = inner_folds
        self.content = content
        self.random_state = random_state
        self.features = features
        self.demo_content = demo_content

    def _rule_kind(self) -> str:
        return "staged" if self.decision == "staged" else "weighted"

    def _fit_raw(self, X: np.ndarray, y: np.ndarray) -> tuple:
        intervene = y != NONE
        s1, c1 = _fit_stage(self.stage1, X, intervene.astype(int), 2, self.class_weight, self.random_state)
        s2, c2 = _fit_stage(
            self.stage2, X[intervene], (y[intervene] == DEMONSTRATION).astype(int), 2, self.class_weight, self.random_state
        )
        return s1, c1, s2, c2

    @staticmethod
    def _compose(state: tuple, X: np.ndarray) -> np.ndarray:
        p1 = _stage_proba(state[0], state[1], X, 2)[:, 1]
        p2 = _stage_proba(state[2], state[3], X, 2)[:, 1]
        return np.column_stack([1.0 - p1, p1 * p2, p1 * (1.0 - p2)])

    def _raw_proba(self, state: tuple, X: np.ndarray) -> np.ndarray:
        return self._compose(state, X)

    def fit(self, X: Any, y: Any, groups: Any = None) -> "LayeredClassifier":
        """Fit both stages on feature rows ``X`` and label codes ``y``; ``groups``: the participant
        of each row (for the inner folds of calibration and the decision rule)."""
        if self.decision not in ("staged", "argmax"):
            raise ValueError(f"decision must be 'staged' or 'argmax', got {self.decision!r}")
        self._check_post()
        X, y = self._validate_fit(X, y)
        self.oof_proba_ = self._fit_post(X, y, groups)
        self.stage1_, self.stage1_classes_, self.stage2_, self.stage2_classes_ = self._fit_raw(X, y)
        self.sampler_fallback_ = _fallbacks("stage1", self.stage1_) + _fallbacks("stage2", self.stage2_)
        self._after_fit(X, y, groups)
        del self.oof_proba_
        return self

    def _after_fit(self, X: np.ndarray, y: np.ndarray, groups: Any) -> None:
        """A subclass's own fitting after the stages (the inner folds' probabilities in ``oof_proba_``)."""

    def stage_probabilities(self, X: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(p1, p2)``: the stages' own P(intervene) and P(demonstration | intervene), one value per
        row (before calibration)."""
        X = self._validate_predict(X)
        p1 = _stage_proba(self.stage1_, self.stage1_classes_, X, 2)[:, 1]
        p2 = _stage_proba(self.stage2_, self.stage2_classes_, X, 2)[:, 1]
        return p1, p2

    def population_proba(self, X: Any) -> np.ndarray:
        """Probabilities of none, demonstration, feedback: ``[1 - p1, p1 p2, p1 (1 - p2)]``, calibrated
        where fitted so."""
        p1, p2 = self.stage_probabilities(X)
        return self._finish(np.column_stack([1.0 - p1, p1 * p2, p1 * (1.0 - p2)]))

    def predict_proba(self, X: Any) -> np.ndarray:
        """Probabilities of none, demonstration, feedback (:meth:`population_proba`)."""
        return self.population_proba(X)

    def predict(self, X: Any) -> np.ndarray:
        """The label: the fitted rule, the composed argmax, or stage 1 then stage 2 (``decision="staged"``)."""
        if self.decision_rule() is not None or self.decision == "argmax":
            return super().predict(X)
        p1, p2 = self.stage_probabilities(X)
        return np.where(p1 >= 0.5, np.where(p2 >= 0.5, DEMONSTRATION, FEEDBACK), NONE)

    def _stage_importances(self, which: str) -> np.ndarray:
        check_is_fitted(self, "stage1_classes_")
        values = stage_importances(getattr(self, f"{which}_"))
        if values is None:
            raise AttributeError(f"{which} has no feature importances (not fitted on two classes?)")
        return values

    @property
    def stage1_feature_importances_(self) -> np.ndarray:
        """Importances of the "intervene?" stage."""
        return self._stage_importances("stage1")

    @property
    def stage2_feature_importances_(self) -> np.ndarray:
        """Importances of the "demonstration or feedback?" stage."""
        return self._stage_importances("stage2")


class PersonalLayeredClassifier(LayeredClassifier):
    """The layered model with per-person random effects, fitted on the training participants.

    Each training participant ``j`` gets two log-odds shifts ``(b1_j, b2_j)``: of "intervene?" and
    of "demonstration | intervene", estimated against the population model's *out-of-fold*
    (inner participant folds, calibrated) probabilities of that person's rows: the MAP of the
    person's Bernoulli likelihood with a ``Normal(0, prior_sd)`` prior on the shift
    (:func:`hirlbench.fit.calibration.person_offset`; a random-intercept logistic model whose
    fixed part is the population forest, fitted in two steps). ``person_effects_`` (people, 2)
    is the estimated population of people.

    ``predict_proba`` of a row of an *unknown* person is the mixture over the estimated people,
    ``mean_j personalise(P, b_j)`` (the predictive probability for a new participant);
    :meth:`population_proba` is the population model alone. A deployed teacher draws one
    person per simulated session and decides with that person's probabilities
    (:mod:`hirlbench.deploy`), so the simulated sessions have the people's spread.

    Needs the participant of every training row: ``fit(X, y, groups=participants)``.
    """

    def __init__(
        self,
        stage1: Any,
        stage2: Any,
        class_weight: Any = None,
        decision: str = "argmax",
        calibration: str | None = "multinomial",
        tune_decision: bool = True,
        inner_folds: int = 3,
        content: str = "model",
        prior_sd: float = 1.5,
        random_state: Any = None,
        features: str = "paper", demo_content: str = "lookup",
    ):
        super().__init__(stage1, stage2, class_weight, decision, calibration, tune_decision, inner_folds, content,
                         random_state, features, demo_content)
        self.prior_sd = prior_sd

    def fit(self, X: Any, y: Any, groups: Any = None) -> "PersonalLayeredClassifier":
        """Fit the population model, then the effects of each participant in ``groups`` (required)."""
        if groups is None:
            raise ValueError("a personalised model needs the participant of every training row: fit(X, y, groups=...)")
        if self.calibration is None and not self.tune_decision:
            raise ValueError("a personalised model estimates people against out-of-fold probabilities: "
                             "set calibration or tune_decision")
        if not (isinstance(self.prior_sd, (int, float)) and self.prior_sd > 0):
            raise ValueError(f"prior_sd must be a number > 0, got {self.prior_sd!r}")
        return super().fit(X, y, groups)

    def _after_fit(self, X: np.ndarray, y: np.ndarray, groups: Any) -> None:
        P = self.oof_proba_
        groups = np.asarray(groups).astype(str)
        ids = sorted(set(groups.tolist()))
        effects = []
        share = P[:, 1] / np.maximum(P[:, 1] + P[:, 2], 1e-300)
        for pid in ids:
            rows = groups == pid
            b1 = cal.person_offset(1.0 - P[rows, 0], (y[rows] != NONE).astype(float), self.prior_sd)
            inter = rows & (y != NONE)
            b2 = cal.person_offset(share[inter], (y[inter] == DEMONSTRATION).astype(float), self.prior_sd)
            effects.append((b1, b2))
        self.person_ids_ = np.array(ids)
        self.person_effects_ = np.asarray(effects, dtype=np.float64)

    def predict_proba(self, X: Any) -> np.ndarray:
        """The mixture over the estimated people of their personalised probabilities (an unknown person)."""
        return cal.person_mixture(self.population_proba(X), self.person_effects_)


class FallbackSampler(BaseEstimator):
    """An imbalanced-learn sampler that falls back to another when it cannot resample.

    ADASYN raises when it finds no neighbours of the other class; then ``fallback`` (SMOTE in
    the built-in teachers) resamples instead, a :class:`SamplerFallbackWarning` is issued and
    ``fallback_used_`` / ``fallback_reason_`` record it (the teacher's ``sampler_fallback_``
    and the evaluation record report it).
    """

    def __init__(self, sampler: Any, fallback: Any):
        self.sampler = sampler
        self.fallback = fallback

    def fit_resample(self, X: Any, y: Any, **params: Any) -> tuple[np.ndarray, np.ndarray]:
        """Resample with ``sampler``, or with ``fallback`` when ``sampler`` raises."""
        self.sampler_ = clone(self.sampler)
        try:
            Xr, yr = self.sampler_.fit_resample(X, y, **params)
            self.fallback_used_, self.fallback_reason_ = False, ""
        except (RuntimeError, ValueError) as exc:
            self.sampler_ = clone(self.fallback)
            Xr, yr = self.sampler_.fit_resample(X, y, **params)
            self.fallback_used_ = True
            self.fallback_reason_ = (
                f"{type(self.sampler).__name__} failed ({exc}); used {type(self.fallback).__name__}"
            )
            warnings.warn(self.fallback_reason_, SamplerFallbackWarning, stacklevel=2)
        return Xr, yr


# -- factories: what the teacher specs build -------------------------------------------------


def _forest(n_estimators, max_depth, min_samples_leaf, max_features, class_weight, n_jobs, balanced=False):
    """A random forest with these settings; ``balanced``: imbalanced-learn's balanced random forest
    instead, each tree on a class-balanced bootstrap (``class_weight`` is then not used)."""
    if balanced:
        from imblearn.ensemble import BalancedRandomForestClassifier as Forest

        extra = {"sampling_strategy": "all", "replacement": True, "bootstrap": False}
    else:
        from sklearn.ensemble import RandomForestClassifier as Forest

        extra = {"class_weight": class_weight}
    return Forest(
        n_estimators=n_estimators,
        max_depth=max_depth,
        min_samples_leaf=min_samples_leaf,
        max_features=max_features,
        n_jobs=n_jobs,
        **extra,
    )


def _booster(n_estimators, max_depth, learning_rate, subsample, colsample_bytree, min_child_weight, reg_lambda, n_jobs):
    from xgboost import XGBClassifier

    return XGBClassifier(
        n_estimators=n_estimators,
        max_depth=max_depth,
        learning_rate=learning_rate,
        subsample=subsample,
        colsample_bytree=colsample_bytree,
        min_child_weight=min_child_weight,
        reg_lambda=reg_lambda,
        tree_method="hist",
        n_jobs=n_jobs,
    )


def _resampled(sampler: Any, estimator: Any) -> Any:
    from imblearn.pipeline import Pipeline

    return Pipeline([("sampler", sampler), ("model", estimator)])




def logistic(C=1.0, class_weight=None, max_iter=1000, calibration="multinomial", tune_decision=True, inner_folds=3,
             content="model", random_state=None, features="paper", demo_content="lookup") -> FlatClassifier:
    """The paper's baseline: standardised features, multinomial logistic regression."""
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import Pipeline
    from sklearn.preprocessing import StandardScaler

    model = Pipeline(
        [
            ("scale", StandardScaler()),
            ("model", LogisticRegression(C=C, class_weight=class_weight, max_iter=max_iter)),
        ]
    )
    return FlatClassifier(model, calibration=calibration, tune_decision=tune_decision, inner_folds=inner_folds,
                          content=content, random_state=random_state, features=features, demo_content=demo_content)


def flat_rf(
    n_estimators=100, max_depth=None, min_samples_leaf=100, max_features="sqrt", class_weight=None,
    calibration="multinomial", tune_decision=True, inner_folds=3, content="model", n_jobs=1, random_state=None,
    features="paper", demo_content="lookup",
) -> FlatClassifier:
    """The flat random forest over the three labels (the paper's with the defaults of ``paper_flat_rf``)."""
    forest = _forest(n_estimators, max_depth, min_samples_leaf, max_features, class_weight, n_jobs)
    return FlatClassifier(forest, calibration=calibration, tune_decision=tune_decision, inner_folds=inner_folds,
                          content=content, random_state=random_state, features=features, demo_content=demo_content)


def layered_rf(
    n_estimators=100, max_depth=None, min_samples_leaf=100, max_features="sqrt", class_weight=None,
    decision="argmax", calibration="multinomial", tune_decision=True, inner_folds=3, content="model", n_jobs=1,
    random_state=None, features="paper", demo_content="lookup",
) -> LayeredClassifier:
    """The layered random forest: the same forest settings in both stages (the paper's with the
    defaults of ``paper_layered_rf``)."""
    args = (n_estimators, max_depth, min_samples_leaf, max_features, class_weight, n_jobs)
    return LayeredClassifier(_forest(*args), _forest(*args), decision=decision, calibration=calibration,
                             tune_decision=tune_decision, inner_folds=inner_folds, content=content,
                             random_state=random_state, features=features, demo_content=demo_content)


def paper_flat_rf(
    n_estimators=100, max_depth=None, min_samples_leaf=1, max_features="sqrt", class_weight=None, calibration=None,
    tune_decision=False, inner_folds=3, content="lookup", n_jobs=1, random_state=None, features="paper",
    demo_content="lookup",
) -> FlatClassifier:
    """The paper's flat forest: scikit-learn's forest defaults, argmax, the recorded-state content."""
    return flat_rf(n_estimators, max_depth, min_samples_leaf, max_features, class_weight, calibration, tune_decision,
                   inner_folds, content, n_jobs, random_state, features, demo_content)


def paper_layered_rf(
    n_estimators=100, max_depth=None, min_samples_leaf=1, max_features="sqrt", class_weight=None,
    decision="staged", calibration=None, tune_decision=False, inner_folds=3, content="lookup", n_jobs=1,
    random_state=None, features="paper", demo_content="lookup",
) -> LayeredClassifier:
    """The paper's layered forest: scikit-learn's forest defaults, Fig. 3's staged rule, the recorded-state content."""
    return layered_rf(n_estimators, max_depth, min_samples_leaf, max_features, class_weight, decision, calibration,
                      tune_decision, inner_folds, content, n_jobs, random_state, features, demo_content)


def personal_layered_rf(
    n_estimators=100, max_depth=None, min_samples_leaf=100, max_features="sqrt", class_weight=None,
    decision="argmax", calibration="multinomial", tune_decision=True, inner_folds=3, content="model",
    prior_sd=1.5, n_jobs=1, random_state=None, features="paper", demo_content="lookup",
) -> PersonalLayeredClassifier:
    """The layered random forest with per-person random effects (:class:`PersonalLayeredClassifier`)."""
    args = (n_estimators, max_depth, min_samples_leaf, max_features, class_weight, n_jobs)
    return PersonalLayeredClassifier(_forest(*args), _forest(*args), decision=decision, calibration=calibration,
                                     tune_decision=tune_decision, inner_folds=inner_folds, content=content,
                                     prior_sd=prior_sd, random_state=random_state, features=features,
                                     demo_content=demo_content)


def xgboost(
    n_estimators=200, max_depth=3, learning_rate=0.05, subsample=1.0, colsample_bytree=1.0, min_child_weight=10.0,
    reg_lambda=1.0, class_weight=None, calibration="multinomial", tune_decision=True, inner_folds=3, content="model",
    n_jobs=1, random_state=None, features="paper", demo_content="lookup",
) -> FlatClassifier:
    """Gradient-boosted trees (xgboost, hist) over the three labels."""
    booster = _booster(n_estimators, max_depth, learning_rate, subsample, colsample_bytree, min_child_weight, reg_lambda, n_jobs)
    return FlatClassifier(booster, class_weight=class_weight, calibration=calibration, tune_decision=tune_decision,
                          inner_folds=inner_folds, content=content, random_state=random_state, features=features,
                          demo_content=demo_content)


def layered_xgboost(
    n_estimators=200, max_depth=3, learning_rate=0.05, subsample=1.0, colsample_bytree=1.0, min_child_weight=10.0,
    reg_lambda=1.0, class_weight=None, decision="argmax", calibration="multinomial", tune_decision=True, inner_folds=3,
    content="model", n_jobs=1, random_state=None, features="paper", demo_content="lookup",
) -> LayeredClassifier:
    """The layered model with xgboost in both stages."""
    args = (n_estimators, max_depth, learning_rate, subsample, colsample_bytree, min_child_weight, reg_lambda, n_jobs)
    return LayeredClassifier(
        _booster(*args), _booster(*args), class_weight=class_weight, decision=decision, calibration=calibration,
        tune_decision=tune_decision, inner_folds=inner_folds, content=content, random_state=random_state,
        features=features, demo_content=demo_content,
    )


def _smote(k_neighbors):
    from imblearn.over_sampling import SMOTE

    return SMOTE(k_neighbors=k_neighbors)


def smote_flat_rf(
    k_neighbors=5, n_estimators=100, max_depth=None, min_samples_leaf=1, max_features="sqrt", n_jobs=1, random_state=None,
    features="paper", demo_content="lookup",
) -> FlatClassifier:
    """SMOTE (minority labels oversampled to the majority count), then the flat forest."""
    forest = _forest(n_estimators, max_depth, min_samples_leaf, max_features, None, n_jobs)
    return FlatClassifier(_resampled(_smote(k_neighbors), forest), random_state=random_state, features=features,
                          demo_content=demo_content)


def _resampled_stages(
    n_estimators=100, max_depth=None, min_samples_leaf=1, max_features="sqrt", decision="staged", n_jobs=1,
    random_state=None, features="paper", demo_content="lookup",
) -> None:
    """The parameters every layered forest with a sampler in its stages takes after its sampler's
    (a signature only: :func:`_layered_resampled_rf` appends it to each such factory's)."""


def _layered_resampled_rf(make_sampler: Callable[..., Any]) -> Callable[..., LayeredClassifier]:
    """The factory of the layered forest (no class weights) with ``make_sampler``'s sampler inside each stage.

    The factory takes ``make_sampler``'s parameters, then :func:`_resampled_stages`'; its signature
    lists them all with their defaults (the parameter checks read it). ``make_sampler`` is called
    with its own parameters (``n_jobs`` too, where it names it), once per stage.
    """
    own = inspect.signature(make_sampler).parameters
    shared = inspect.signature(_resampled_stages).parameters
    signature = inspect.Signature(
        [*(p for name, p in own.items() if name not in shared), *shared.values()], return_annotation=LayeredClassifier
    )

    @functools.wraps(make_sampler)
    def factory(*args: Any, **kwargs: Any) -> LayeredClassifier:
        bound = signature.bind(*args, **kwargs)
        bound.apply_defaults()
        p = bound.arguments
        rf_args = (p["n_estimators"], p["max_depth"], p["min_samples_leaf"], p["max_features"], None, p["n_jobs"])
        stages = [_resampled(make_sampler(**{name: p[name] for name in own}), _forest(*rf_args)) for _ in range(2)]
        return LayeredClassifier(*stages, decision=p["decision"], random_state=p["random_state"], features=p["features"],
                                 demo_content=p["demo_content"])

    factory.__signature__ = signature
    return factory


@_layered_resampled_rf
def smote_layered_rf(k_neighbors=5):
    """The layered forest with SMOTE inside each stage."""
    return _smote(k_neighbors)


@_layered_resampled_rf
def borderline_smote_layered_rf(k_neighbors=5, m_neighbors=10, kind="borderline-1"):
    """The layered forest with Borderline-SMOTE inside each stage."""
    from imblearn.over_sampling import BorderlineSMOTE

    return BorderlineSMOTE(k_neighbors=k_neighbors, m_neighbors=m_neighbors, kind=kind)


@_layered_resampled_rf
def adasyn_layered_rf(n_neighbors=5):
    """The layered forest with ADASYN inside each stage (SMOTE where ADASYN finds no neighbours)."""
    from imblearn.over_sampling import ADASYN

    return FallbackSampler(ADASYN(n_neighbors=n_neighbors), _smote(n_neighbors))


@_layered_resampled_rf
def smote_tomek_layered_rf(k_neighbors=5, n_jobs=1):
    """The layered forest with SMOTE + Tomek-link cleaning inside each stage."""
    from imblearn.combine import SMOTETomek

    return SMOTETomek(smote=_smote(k_neighbors), n_jobs=n_jobs)


@_layered_resampled_rf
def smote_enn_layered_rf(k_neighbors=5, enn_n_neighbors=3, n_jobs=1):
    """The layered forest with SMOTE + edited-nearest-neighbours cleaning inside each stage."""
    from imblearn.combine import SMOTEENN
    from imblearn.under_sampling import EditedNearestNeighbours

    return SMOTEENN(smote=_smote(k_neighbors), enn=EditedNearestNeighbours(n_neighbors=enn_n_neighbors), n_jobs=n_jobs)


def balanced_rf(
    n_estimators=100, max_depth=None, min_samples_leaf=1, max_features="sqrt", n_jobs=1, random_state=None,
    features="paper", demo_content="lookup",
) -> FlatClassifier:
    """imbalanced-learn's balanced random forest: each tree on a class-balanced bootstrap."""
    forest = _forest(n_estimators, max_depth, min_samples_leaf, max_features, None, n_jobs, balanced=True)
    return FlatClassifier(forest, random_state=random_state, features=features, demo_content=demo_content)
