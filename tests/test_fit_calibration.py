"""hirlbench.fit.calibration: the calibrator, the tuned rules, person effects and inner folds."""

import numpy as np
import pytest

from hirlbench.fit import calibration as cal
from hirlbench.fit.scores import decision_nll


def _overconfident(n=4000, seed=0):
    """Labels drawn from P, and a model that reports P sharpened (over-confident)."""
    rng = np.random.default_rng(seed)
    P = rng.dirichlet([6, 1, 1.5], size=n)
    y = np.array([rng.choice(3, p=p) for p in P])
    sharp = P**3 / (P**3).sum(axis=1, keepdims=True)
    return P, sharp, y


def test_calibration_repairs_an_overconfident_model():
    P, sharp, y = _overconfident()
    c = cal.ProbabilityCalibrator().fit(sharp[:2000], y[:2000])
    out = c.transform(sharp[2000:])
    np.testing.assert_allclose(out.sum(axis=1), 1.0)
    assert decision_nll(out, y[2000:]) < decision_nll(sharp[2000:], y[2000:]) - 0.05
    assert decision_nll(out, y[2000:]) == pytest.approx(decision_nll(P[2000:], y[2000:]), abs=0.02)


def test_a_label_missing_when_calibrating_keeps_probability_zero():
    P, sharp, y = _overconfident()
    keep = y != 1
    c = cal.ProbabilityCalibrator().fit(sharp[keep], y[keep])
    out = c.transform(sharp)
    assert (out[:, 1] == 0).all() and np.allclose(out.sum(axis=1), 1.0)
    one = cal.ProbabilityCalibrator().fit(sharp[y == 0], y[y == 0]).transform(sharp[:3])
    assert one.tolist() == [[1.0, 0.0, 0.0]] * 3


def test_tuned_weights_raise_macro_f1_over_the_argmax_on_rare_labels():
    P, _, y = _overconfident()
    w = cal.tune_weights(P, y)
    assert w[0] == 1.0 and (w[1:] > 1).all()
    assert cal._mean_class_f1(y, cal.weighted_labels(P, w)) > cal._mean_class_f1(y, np.argmax(P, axis=1)) + 0.05
    t = cal.tune_thresholds(P, y)
    assert cal._mean_class_f1(y, cal.staged_labels(P, t)) >= cal._mean_class_f1(y, cal.staged_labels(P, [0.5, 0.5]))


def test_macro_f1_is_scikit_learns():
    from sklearn.metrics import f1_score

    rng = np.random.default_rng(1)
    y, pred = rng.integers(0, 3, 300), rng.integers(0, 2, 300)  # label 2 never predicted
    assert cal._mean_class_f1(y, pred) == pytest.approx(f1_score(y, pred, average="macro", labels=[0, 1, 2], zero_division=0))


def test_staged_labels_read_the_two_stages_from_the_three_probabilities():
    P = np.array([[0.7, 0.2, 0.1], [0.7, 0.05, 0.25], [0.9, 0.05, 0.05]])
    assert cal.staged_labels(P, [0.3, 0.5]).tolist() == [1, 2, 0]
    assert cal.staged_labels(P, [0.5, 0.5]).tolist() == [0, 0, 0]


def test_personalise_shifts_the_stages_and_zero_effects_change_nothing():
    P = np.array([[0.8, 0.05, 0.15], [0.5, 0.25, 0.25]])
    np.testing.assert_allclose(cal.personalise(P, np.zeros((2, 2))), P, atol=1e-12)
    active = cal.personalise(P, np.array([[1.0, 0.0]] * 2))
    assert (active[:, 0] < P[:, 0]).all()
    np.testing.assert_allclose(active[:, 1] / active[:, 2], P[:, 1] / P[:, 2])  # the split kept
    mix = cal.person_mixture(P, np.array([[1.0, 0.0], [-1.0, 0.0]]))
    np.testing.assert_allclose(mix.sum(axis=1), 1.0)


def test_person_offset_recovers_a_persons_shift():
    rng = np.random.default_rng(2)
    q = rng.uniform(0.05, 0.3, 5000)
    z = np.log(q / (1 - q)) + 0.8
    hits = rng.random(5000) < 1 / (1 + np.exp(-z))
    assert cal.person_offset(q, hits, prior_sd=10.0) == pytest.approx(0.8, abs=0.1)
    assert abs(cal.person_offset(q[:5], hits[:5], prior_sd=0.1)) < 0.05  # few rows: shrunk to 0
    assert cal.person_offset(q[:0], hits[:0], 1.0) == 0.0


def test_inner_folds_hold_each_participant_out_once():
    groups = np.repeat(["a", "b", "c", "d", "e"], 4)
    folds = cal.inner_folds(groups, len(groups), 3, seed=0)
    assert np.sum(folds, axis=0).tolist() == [1] * len(groups)
    for held in folds:
        assert not set(groups[held]) & set(groups[~held])
    blocks = cal.inner_folds(None, 10, 3, seed=0)
    assert [np.flatnonzero(b).tolist() for b in blocks] == [[0, 1, 2], [3, 4, 5], [6, 7, 8, 9]]
    small = cal.inner_folds(groups[:8], 8, 3, seed=0)  # two people: one inner fold each
    assert len(small) == 2 and np.sum(small, axis=0).tolist() == [1] * 8
    with pytest.raises(ValueError, match="participants"):
        cal.inner_folds(groups[:4], 4, 3, seed=0)


def test_a_rows_calibrated_probabilities_do_not_depend_on_the_rows_beside_it():
    # NumPy's matrix product rounded 2% of rows differently alone than in a batch; calibrate_rows
    # computes each row on its own, so one row, a batch and the compiled kernel agree bit for bit
    rng = np.random.default_rng(4)
    P = rng.dirichlet([0.3, 0.5, 0.5], size=3000)
    y = rng.integers(0, 3, len(P))
    c = cal.ProbabilityCalibrator().fit(P, y)
    batch = c.transform(P)
    one = np.vstack([c.transform(P[i : i + 1]) for i in range(0, len(P), 7)])
    assert one.tobytes() == batch[::7].tobytes()
    np.testing.assert_allclose(batch.sum(axis=1), 1.0, rtol=0, atol=1e-12)


def test_the_rules_are_numpys_argmax_and_the_staged_comparisons_ties_included():
    rng = np.random.default_rng(5)
    P = rng.dirichlet([0.5, 0.5, 0.5], size=2000)
    P[:100] = [0.25, 0.25, 0.5]  # ties after weighting
    P[100:200] = [0.5, 0.25, 0.25]
    w = np.array([1.0, 2.0, 1.0])
    assert cal.weighted_labels(P, w).tolist() == np.argmax(P * w, axis=1).tolist()
    t1, t2 = 0.5, 0.5
    staged = np.where(1.0 - P[:, 0] >= t1, np.where(P[:, 1] >= t2 * (P[:, 1] + P[:, 2]), 1, 2), 0)
    assert cal.staged_labels(P, [t1, t2]).tolist() == staged.tolist()
