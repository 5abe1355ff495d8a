"""Learners as plugins: the contract, the built-ins against hand-computed values, the engine's adapter."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from hirlbench import LearnerSpec
from hirlbench.sim.learner import LearnerView, params_dict
from hirlbench.plugin.manager import get_registry
from hirlbench.sim.session import SessionConfig, run_session, run_sessions
from hirlbench_learners.advise import AdviseQLearner, LearnerParams
from hirlbench_learners.human_reward import HumanRewardParams
from hirlbench_panda.envs import GridEnv

REG = get_registry()
BUILTIN = ("advise", "q_learning", "reward_shaping", "action_biasing", "control_sharing")


def _build(name, **params):
    return REG.learner(name).build(rng=np.random.default_rng(0), **params)


# --- the contract, for every registered learner ----------------------------------------------


@pytest.mark.parametrize("name", REG.names("learners"))
def test_every_registered_learner_meets_the_scalar_contract(name):
    learner = _build(name)
    p = learner.action_probabilities("s")
    assert p.shape == (6,) and p.min() >= 0 and p.sum() == pytest.approx(1.0)
    assert 0 <= learner.act("s") < 6 and 0 <= learner.greedy_action("s") < 6
    learner.observe("s", 1, -1.0, "t", False)
    learner.receive_feedback("s", 1, +1)
    assert isinstance(learner.rng, np.random.Generator)
    json.dumps(params_dict(learner.params))  # recorded in every result


def test_the_built_in_learners_are_registered_by_their_plugin():
    assert set(BUILTIN) <= set(REG.names("learners"))
    for name in BUILTIN:
        assert REG.learner(name).plugin == "hirlbench_learners"
    assert REG.learner("advise").batch_factory is not None


def test_advise_records_the_params_it_always_recorded():
    assert SessionConfig().as_dict()["learner"] == LearnerParams().as_dict() == {
        "alpha": 0.5, "gamma": 0.9, "tau": 0.2, "consistency": 0.8, "q_init": -1 / (1 - 0.9)}


def test_a_learner_spec_checks_its_names():
    from hirlbench.plugin.registry import RegistryError

    with pytest.raises(RegistryError, match="snake_case"):
        LearnerSpec(name="Bad", factory=AdviseQLearner, family="x", description="d")
    with pytest.raises(RegistryError, match="family"):
        LearnerSpec(name="ok", factory=AdviseQLearner, family="Not Snake", description="d")


# --- the built-ins against values computed by hand --------------------------------------------


def test_q_learning_ignores_feedback_and_updates_from_the_reward():
    learner = _build("q_learning", q_init=0.0)
    before = learner.action_probabilities("s").copy()
    learner.receive_feedback("s", 2, +1)
    learner.receive_feedback("s", 3, -1)
    np.testing.assert_array_equal(learner.action_probabilities("s"), before)
    np.testing.assert_allclose(before, np.full(6, 1 / 6))
    learner.q_values("t")[0] = 2.0
    learner.observe("s", 1, -1.0, "t", False)
    assert learner.q_values("s")[1] == pytest.approx(0.5 * (-1 + 0.9 * 2.0))  # 0.4


def test_the_human_reward_model_moves_towards_each_label():
    learner = _build("reward_shaping", alpha_h=0.5)
    learner.receive_feedback("s", 2, +1)
    assert learner.human_reward("s")[2] == pytest.approx(0.5)
    learner.receive_feedback("s", 2, -1)
    assert learner.human_reward("s")[2] == pytest.approx(0.5 + 0.5 * (-1 - 0.5))  # -0.25
    with pytest.raises(ValueError):
        learner.receive_feedback("s", 0, 0)


def test_beta_decays_by_its_factor_per_observed_transition():
    learner = _build("reward_shaping", beta=2.0, beta_decay=0.5)
    assert learner.beta_now == 2.0
    for _ in range(3):
        learner.observe("s", 0, -1.0, "t", False)
    assert learner.beta_now == pytest.approx(2.0 * 0.5**3)


def test_reward_shaping_learns_from_r_plus_beta_h():
    learner = _build("reward_shaping", q_init=0.0, beta=1.0, beta_decay=0.5, alpha_h=0.5)
    learner.receive_feedback("s", 1, +1)  # H[s, 1] = 0.5
    learner.observe("s", 1, -1.0, "t", True)  # r' = -1 + 1 * 0.5
    assert learner.q_values("s")[1] == pytest.approx(0.5 * -0.5)
    learner.observe("s", 1, -1.0, "t", True)  # beta is now 0.5: r' = -1 + 0.25
    assert learner.q_values("s")[1] == pytest.approx(-0.25 + 0.5 * (-0.75 + 0.25))
    np.testing.assert_allclose(learner.action_probabilities("u"), np.full(6, 1 / 6))


def test_action_biasing_acts_on_q_plus_beta_h_and_learns_from_r_alone():
    learner = _build("action_biasing", q_init=0.0, beta=1.0, alpha_h=0.5, tau=0.2)
    learner.receive_feedback("s", 0, +1)  # H[s, 0] = 0.5: logits [2.5, 0, 0, 0, 0, 0]
    p = learner.action_probabilities("s")
    assert p[0] == pytest.approx(math.exp(2.5) / (math.exp(2.5) + 5))
    assert learner.greedy_action("s") == 0
    learner.observe("s", 0, -1.0, "t", True)
    assert learner.q_values("s")[0] == pytest.approx(-0.5)  # no H in the update


def test_control_sharing_follows_argmax_h_with_probability_beta():
    learner = _build("control_sharing", q_init=0.0, beta=0.6, alpha_h=0.5)
    np.testing.assert_allclose(learner.action_probabilities("s"), np.full(6, 1 / 6))  # no H yet: its Q policy
    learner.receive_feedback("s", 2, +1)
    learner.receive_feedback("s", 4, -1)
    p = learner.action_probabilities("s")
    assert p[2] == pytest.approx(0.4 / 6 + 0.6) and p[4] == pytest.approx(0.4 / 6)
    capped = _build("control_sharing", q_init=0.0, beta=2.0)
    capped.receive_feedback("s", 5, +1)
    np.testing.assert_allclose(capped.action_probabilities("s"), np.eye(6)[5])


def test_human_reward_params_are_checked():
    for bad in ({"alpha_h": 0}, {"beta": -1}, {"beta_decay": 0}, {"beta_decay": 1.5}):
        with pytest.raises(ValueError):
            HumanRewardParams(**bad)


# --- in sessions ------------------------------------------------------------------------------


def test_q_learning_never_uses_feedback_in_a_session():
    """huang only gives feedback: a learner that ignores it behaves as with no teacher at all."""
    config = SessionConfig(learner="q_learning", time_limit_s=200)
    with_feedback = run_sessions("reach", "huang", range(6), config)
    alone = run_sessions("reach", "none", range(6), config)
    assert sum(r["outcome"]["feedback"] for r in with_feedback) > 0
    for a, b in zip(with_feedback, alone):
        for key in ("steps", "success", "total_reward", "episodes", "greedy_success", "greedy_path_ratio"):
            assert a["outcome"][key] == b["outcome"][key], key
    advised = run_sessions("reach", "huang", range(6), SessionConfig(time_limit_s=200))
    assert [r["outcome"]["steps"] for r in advised] != [r["outcome"]["steps"] for r in alone]


@pytest.mark.parametrize("name", ["q_learning", "control_sharing"])
def test_a_scalar_only_learner_gives_the_same_sessions_batched_and_one_at_a_time(name):
    config = SessionConfig(learner=name, time_limit_s=150)
    batched = run_sessions("reach_obstacle", "oracle_mistake", range(4), config, record_rows=True)
    for seed, b in enumerate(batched):
        one = run_session(GridEnv("reach_obstacle"), REG.teacher("oracle_mistake").build(), seed, config,
                          session_id=f"session-{seed}")
        assert b["outcome"] == one.outcome and b["rows"].equals(one.rows)


def test_the_batched_advise_equals_the_scalar_advise_in_the_engine():
    spec = REG.learner("advise")
    scalar_only = LearnerSpec(name="advise_scalar", factory=spec.factory, family=spec.family,
                              description="d", params=spec.params)
    a = run_sessions("sequential", "huang", range(5), SessionConfig(time_limit_s=150), record_rows=True)
    b = run_sessions("sequential", "huang", range(5), SessionConfig(learner=scalar_only, time_limit_s=150),
                     record_rows=True)
    for x, y in zip(a, b):
        assert x["outcome"] == y["outcome"] and x["rows"].equals(y["rows"])


class DemoSpy(AdviseQLearner):
    """Advise that records what it is told about demonstrations."""

    def __init__(self, rng, **params):
        super().__init__(LearnerParams(**params), rng)
        self.demos: list[tuple[str, int]] = []
        SPIES.append(self)

    def receive_demonstration(self, s, a):
        self.demos.append((s, a))


SPIES: list[DemoSpy] = []


def test_demonstrated_moves_reach_receive_demonstration_in_order():
    SPIES.clear()
    spec = LearnerSpec(name="demo_spy", factory=DemoSpy, family="policy_shaping", description="d")
    res = run_sessions("reach", "oracle", range(2), SessionConfig(learner=spec, time_limit_s=60), record_rows=True)
    for spy, r in zip(SPIES, res):
        rows = r["rows"][r["rows"]["label"] == "demonstration"]
        assert spy.demos == list(zip(rows["state_key"], rows["action"].astype(int)))
        assert len(spy.demos) == r["outcome"]["demo_steps"] > 0


class GreedyAsker:
    """Asks the learner view for its greedy action at every step, then stays silent."""

    def reset(self, ctx):
        self.asked = []

    def decide(self, ctx):
        self.asked.append(ctx.learner.greedy_action(ctx.state_key))


@pytest.mark.parametrize("env", ["reach", GridEnv("reach")])
def test_teachers_see_one_learner_view_with_greedy_action_on_every_backend(env):
    asker = GreedyAsker()
    config = SessionConfig(time_limit_s=40)
    if isinstance(env, str):
        res = run_sessions(env, [asker], [5], config)[0]["outcome"]
    else:
        res = run_session(env, asker, 5, config).outcome
    assert asker.asked and all(0 <= a < 6 for a in asker.asked)
    # asking does not move the learner's random stream
    assert res == run_session(GridEnv("reach"), REG.teacher("none").build(), 5, config).outcome


def test_the_learner_view_is_read_only_and_names_what_is_missing():
    view = LearnerView(_build("q_learning"), HumanRewardParams(), np.random.default_rng(0), "q_learning")
    assert view.params.gamma == 0.9 and view.action_probabilities("s").shape == (6,)
    with pytest.raises(AttributeError, match="q_learning.*feedback_delta"):
        view.feedback_delta("s")
    assert not hasattr(view, "observe")
