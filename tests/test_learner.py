"""The Q-learning + Advise learner against values computed by hand."""

from __future__ import annotations

import numpy as np
import pytest

from hirlbench_learners.advise import AdviseQLearner, LearnerParams, advise_probabilities, shaped_policy


def test_advise_formula_matches_hand_computation():
    # C = 0.8, delta = 2: 0.64 / (0.64 + 0.04) = 0.941176...
    assert advise_probabilities(np.array([2.0]), 0.8)[0] == pytest.approx(0.64 / 0.68)
    # delta = -1: 0.2 / (0.2 + 0.8) = 0.2 ... C**-1 / (C**-1 + (1-C)**-1) = 1.25 / (1.25 + 5)
    assert advise_probabilities(np.array([-1.0]), 0.8)[0] == pytest.approx(1.25 / 6.25)
    assert advise_probabilities(np.array([0.0]), 0.7)[0] == pytest.approx(0.5)


def test_advise_is_finite_for_large_delta():
    p = advise_probabilities(np.array([500.0, -500.0]), 0.8)
    assert np.all(np.isfinite(p)) and p[0] == pytest.approx(1.0) and p[1] == pytest.approx(0.0)


def test_shaped_policy_is_boltzmann_times_feedback_normalised():
    q = np.array([-1.0, -2.0, -1.5, -3.0, -1.0, -2.5])
    delta = np.array([1, 0, -2, 0, 0, 3], dtype=float)
    tau, c = 0.5, 0.7
    boltz = np.exp(q / tau) / np.exp(q / tau).sum()
    pf = c**delta / (c**delta + (1 - c) ** delta)
    expected = boltz * pf / (boltz * pf).sum()
    np.testing.assert_allclose(shaped_policy(q, delta, tau, c), expected, rtol=1e-12)


def test_q_update_is_one_step_q_learning():
    learner = AdviseQLearner(LearnerParams(alpha=0.5, gamma=0.9, q_init=0.0))
    learner.q_values("s2")[3] = 2.0
    learner.observe("s1", 1, -1.0, "s2", False)
    # 0 + 0.5 * (-1 + 0.9 * 2 - 0) = 0.4
    assert learner.q_values("s1")[1] == pytest.approx(0.4)
    learner.observe("s1", 1, -1.0, "s2", True)  # terminal: no bootstrap
    assert learner.q_values("s1")[1] == pytest.approx(0.4 + 0.5 * (-1.0 - 0.4))


def test_default_q_init_is_the_value_of_never_arriving():
    params = LearnerParams()
    assert params.initial_q == pytest.approx(-1 / (1 - params.gamma))
    np.testing.assert_allclose(AdviseQLearner(params).q_values("new"), params.initial_q)


def test_feedback_shifts_the_policy_towards_good_actions():
    learner = AdviseQLearner(rng=np.random.default_rng(0))
    before = learner.action_probabilities("s")[2]
    learner.receive_feedback("s", 2, +1)
    learner.receive_feedback("s", 4, -1)
    after = learner.action_probabilities("s")
    assert after[2] > before and after[4] < before
    np.testing.assert_allclose(learner.feedback_delta("s"), [0, 0, 1, 0, -1, 0])
    with pytest.raises(ValueError):
        learner.receive_feedback("s", 0, 0)


def test_greedy_action_follows_the_shaped_policy():
    learner = AdviseQLearner(rng=np.random.default_rng(0))
    learner.q_values("s")[5] += 1.0
    assert learner.greedy_action("s") == 5
    # "good" can at most double an action's weight (P_F -> 1 vs 0.5 without feedback), and a
    # Q lead of 1 at tau 0.2 is a factor e**5: praise alone does not overturn it ...
    for _ in range(5):
        learner.receive_feedback("s", 0, +1)
    assert learner.greedy_action("s") == 5
    # ... but "bad" drives P_F to 0: five give 1 / (1 + 4**5) ~ 0.001 < 1/148, so the praised
    # action takes over
    for _ in range(5):
        learner.receive_feedback("s", 5, -1)
    assert learner.greedy_action("s") == 0


@pytest.mark.parametrize("bad", [{"alpha": 0}, {"gamma": 1.0}, {"tau": 0}, {"consistency": 0.5}])
def test_bad_learner_params_are_rejected(bad):
    with pytest.raises(ValueError):
        LearnerParams(**bad)
