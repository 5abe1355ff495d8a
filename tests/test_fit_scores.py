"""hirlbench.fit.scores: the per-decision NLL and Brier score."""

import math

import numpy as np
import pytest

from hirlbench.fit.scores import brier, decision_nll, label_shares


def test_decision_nll_is_the_mean_log_loss_of_the_observed_labels():
    P = np.array([[0.7, 0.1, 0.2], [0.2, 0.5, 0.3], [0.1, 0.1, 0.8]])
    y = np.array([0, 1, 2])
    assert decision_nll(P, y) == pytest.approx(-(math.log(0.7) + math.log(0.5) + math.log(0.8)) / 3)


def test_decision_nll_matches_scikit_learn_log_loss():
    from sklearn.metrics import log_loss

    rng = np.random.default_rng(0)
    P = rng.dirichlet([1, 1, 1], size=200)
    y = rng.integers(0, 3, size=200)
    assert decision_nll(P, y) == pytest.approx(log_loss(y, P, labels=[0, 1, 2]), rel=1e-12)


def test_a_zero_probability_on_the_observed_label_is_finite():
    assert math.isfinite(decision_nll(np.array([[0.0, 1.0, 0.0]]), np.array([0])))


def test_constant_label_shares_score_their_entropy():
    y = np.array([0] * 8 + [1] + [2])
    p = label_shares(y)
    assert p.tolist() == [0.8, 0.1, 0.1]
    entropy = -sum(v * math.log(v) for v in p)
    assert decision_nll(np.tile(p, (len(y), 1)), y) == pytest.approx(entropy)


def test_brier_is_zero_when_certain_and_right_and_two_when_certain_and_wrong():
    eye = np.eye(3)
    assert brier(eye, np.array([0, 1, 2])) == 0.0
    assert brier(eye, np.array([1, 2, 0])) == 2.0


@pytest.mark.parametrize(
    "P, y",
    [(np.ones((2, 2)) / 2, np.array([0, 1])), (np.ones((2, 3)) / 3, np.array([0, 3])),
     (np.ones((2, 3)) / 3, np.array([0]))],
)
def test_bad_shapes_and_labels_are_errors(P, y):
    with pytest.raises(ValueError):
        decision_nll(P, y)
    with pytest.raises(ValueError):
        brier(P, y)


def test_no_decisions_score_nan():
    assert math.isnan(decision_nll(np.ones((0, 3)), np.array([], dtype=int)))
    assert math.isnan(brier(np.ones((0, 3)), np.array([], dtype=int)))
