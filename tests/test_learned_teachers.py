"""Every registered learned teacher is a well-behaved three-label scikit-learn classifier."""

from __future__ import annotations

import inspect
import subprocess
import sys

import numpy as np
import pytest
from predictive_data import make_frame
from sklearn.base import clone
from sklearn.ensemble import RandomForestClassifier

from hirlbench.data.features import compute_features
from hirlbench.fit.calibration import staged_labels, weighted_labels
from hirlbench.fit.evaluate import fit_with_groups, label_codes
from hirlbench.fit.modelio import UntrustedModelError, load_model, save_model
from hirlbench.plugin.manager import get_registry
from hirlbench.plugin.registry import resolve

LEARNED = [s for s in get_registry().items("teachers") if s.family == "learned"]
LEARNED_IDS = [s.name for s in LEARNED]


@pytest.fixture(scope="module")
def data():
    frame = make_frame(n_participants=4, sessions_per_participant=1, episodes_per_session=6, seed=3)
    return compute_features(frame), label_codes(frame), frame["participant_id"].astype(str).to_numpy()


def fit(model, X, y, groups):
    """``model`` fitted as hirlbench fits it: with the participant of every row where ``fit`` takes them."""
    return fit_with_groups(model, X, y, groups)


def small(spec, **extra):
    """The teacher with few trees, so that the common checks stay fast."""
    accepted = inspect.signature(resolve(spec.factory)).parameters
    fast = {"n_estimators": 10} if "n_estimators" in accepted else {}
    return spec.build(**fast, **extra)


def test_the_paper_models_and_the_imbalance_variants_are_registered():
    assert {
        "logistic", "flat_rf", "layered_rf", "xgboost", "layered_xgboost", "smote_flat_rf", "smote_layered_rf",
        "borderline_smote_layered_rf", "adasyn_layered_rf", "smote_tomek_layered_rf", "smote_enn_layered_rf",
        "balanced_rf", "personal_layered_rf", "paper_flat_rf", "paper_layered_rf",
    } <= set(LEARNED_IDS)


@pytest.mark.parametrize("spec", LEARNED, ids=LEARNED_IDS)
def test_spec_params_are_the_factory_defaults(spec):
    signature = inspect.signature(resolve(spec.factory))
    defaults = {k: p.default for k, p in signature.parameters.items()}
    # ``features`` (the feature set, default "paper") and ``demo_content`` (default "lookup") are factory
    # arguments left out of the declared params, so the default teachers' records and keys stay as they were
    assert set(spec.params) == set(defaults) - {"random_state", "features", "demo_content"}
    assert defaults["features"] == "paper" and defaults["demo_content"] == "lookup"
    assert all(spec.params[k] == defaults[k] for k in spec.params)
    assert spec.version >= 1 and spec.description and callable(resolve(spec.search_space))


@pytest.mark.parametrize("spec", LEARNED, ids=LEARNED_IDS)
def test_learned_teacher_common_checks(spec, data, tmp_path):
    X, y, groups = data
    model = fit(small(spec, random_state=7), X, y, groups)
    proba = model.predict_proba(X)
    assert proba.shape == (len(X), 3)
    np.testing.assert_allclose(proba.sum(axis=1), 1.0)
    assert (proba >= 0).all()
    assert model.classes_.tolist() == [0, 1, 2]
    pred = model.predict(X)
    assert set(np.unique(pred)) <= {0, 1, 2}
    rule = model.decision_rule() if hasattr(model, "decision_rule") else None
    if rule is not None:  # a tuned rule on the (calibrated) probabilities
        kind, values = rule
        np.testing.assert_array_equal(pred, (staged_labels if kind == "staged" else weighted_labels)(proba, values))
    elif getattr(model, "decision", "argmax") == "staged":  # the paper's Fig. 3 rule on the same probabilities
        rule = np.where(1 - proba[:, 0] >= 0.5, np.where(proba[:, 1] >= proba[:, 2], 1, 2), 0)
        np.testing.assert_array_equal(pred, rule)
    else:
        np.testing.assert_array_equal(pred, model.classes_[np.argmax(proba, axis=1)])

    again = fit(small(spec, random_state=7), X, y, groups)
    np.testing.assert_array_equal(again.predict_proba(X), proba)

    unfitted = clone(model)
    assert unfitted.get_params()["random_state"] == 7
    assert not hasattr(unfitted, "classes_")
    np.testing.assert_array_equal(fit(unfitted, X, y, groups).predict_proba(X), proba)

    path = save_model(model, tmp_path / f"{spec.name}.skops")
    loaded = load_model(path)
    np.testing.assert_array_equal(loaded.predict_proba(X), proba)
    np.testing.assert_array_equal(loaded.predict(X), pred)


@pytest.mark.parametrize("spec", LEARNED, ids=LEARNED_IDS)
def test_a_label_missing_from_training_gets_probability_zero(spec, data):
    X, y, groups = data
    keep = y != 2
    model = fit(small(spec, random_state=0), X[keep], y[keep], groups[keep])
    proba = model.predict_proba(X)
    assert proba.shape == (len(X), 3)
    assert (proba[:, 2] == 0).all()
    np.testing.assert_allclose(proba.sum(axis=1), 1.0)


def test_layered_probabilities_compose_the_two_stages_fitted_by_hand(data):
    X, y, _ = data
    model = get_registry().teacher("paper_layered_rf").build(n_estimators=20, random_state=5).fit(X, y)
    stage1 = RandomForestClassifier(n_estimators=20, n_jobs=1, random_state=5).fit(X, (y != 0).astype(int))
    rows = y != 0
    stage2 = RandomForestClassifier(n_estimators=20, n_jobs=1, random_state=5).fit(X[rows], (y[rows] == 1).astype(int))
    p1, p2 = stage1.predict_proba(X)[:, 1], stage2.predict_proba(X)[:, 1]
    np.testing.assert_allclose(model.predict_proba(X), np.column_stack([1 - p1, p1 * p2, p1 * (1 - p2)]))
    np.testing.assert_allclose(model.stage1_feature_importances_, stage1.feature_importances_)
    np.testing.assert_allclose(model.stage2_feature_importances_, stage2.feature_importances_)


def test_staged_decision_intervenes_where_argmax_does_not():
    from hirlbench_teachers.models import LayeredClassifier

    from sklearn.dummy import DummyClassifier

    # identical rows, so each stage learns its base rate: p1 = 0.6, p2 = 0.5
    X = np.zeros((10, 6))
    y = np.array([0, 0, 0, 0, 1, 1, 1, 2, 2, 2])

    argmax = LayeredClassifier(DummyClassifier(strategy="prior"), DummyClassifier(strategy="prior")).fit(X, y)
    staged = clone(argmax).set_params(decision="staged").fit(X, y)
    np.testing.assert_allclose(argmax.predict_proba(X[:1]), [[0.4, 0.3, 0.3]])
    assert argmax.predict(X[:1]).tolist() == [0]
    assert staged.predict(X[:1]).tolist() == [1]


def test_flat_models_expose_feature_importances_per_feature(data):
    X, y, _ = data
    reg = get_registry()
    assert reg.teacher("flat_rf").build(n_estimators=5).fit(X, y).feature_importances_.shape == (6,)
    importances = reg.teacher("logistic").build().fit(X, y).feature_importances_
    assert importances.shape == (6,) and importances.sum() == pytest.approx(1.0)


def test_adasyn_falls_back_to_smote_and_says_so():
    from hirlbench_teachers.models import SamplerFallbackWarning

    rng = np.random.default_rng(0)
    X = rng.normal(size=(200, 6))
    # stage 2 is 51 vs 49: ADASYN spreads 2 new samples over 49 rows, rounds each to 0, and raises
    y = np.array([0] * 100 + [1] * 51 + [2] * 49)
    model = get_registry().teacher("adasyn_layered_rf").build(n_estimators=5, random_state=0)
    with pytest.warns(SamplerFallbackWarning, match="ADASYN"):
        model.fit(X, y)
    assert len(model.sampler_fallback_) == 1 and model.sampler_fallback_[0].startswith("stage2: ADASYN")


def test_class_weight_cannot_be_combined_with_a_resampling_pipeline(data):
    from hirlbench_teachers.models import FlatClassifier, smote_flat_rf

    X, y, _ = data
    model = FlatClassifier(smote_flat_rf(n_estimators=5).estimator, class_weight="balanced")
    with pytest.raises(ValueError, match="class_weight"):
        model.fit(X, y)


def test_labels_other_than_the_three_codes_are_refused(data):
    X, y, _ = data
    model = get_registry().teacher("flat_rf").build(n_estimators=5)
    with pytest.raises(ValueError, match="0 none, 1 demonstration, 2 feedback"):
        model.fit(X, np.where(y == 2, 3, y))


def test_a_model_file_with_foreign_types_is_not_loaded(tmp_path):
    import os

    from sklearn.preprocessing import FunctionTransformer

    path = save_model(FunctionTransformer(func=os.system), tmp_path / "bad.skops")
    with pytest.raises(UntrustedModelError, match="system"):
        load_model(path)


def test_listing_teachers_imports_no_model_library():
    code = (
        "import sys; import hirlbench_teachers.learned as l; "
        "print(len(l.LEARNED_TEACHERS), [m for m in ('sklearn', 'xgboost', 'imblearn') if m in sys.modules])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split(" ", 1)[1].strip() == "[]"
