"""Persona v2: each human-like behaviour the docs name, checked so that removing it fails a test."""

from __future__ import annotations

import numpy as np
import pytest

from hirlbench.data.generate import with_generator_columns
from hirlbench.data.judge import optimal_moves
from hirlbench_learners.advise import AdviseQLearner
from hirlbench.plugin.manager import get_registry
from hirlbench.sim.session import run_session
from hirlbench.sim.teaching import SessionContext, StepContext
from hirlbench_teachers.persona import PersonaTeacher, reaction_rates, sample_persona

REG = get_registry()
OPTIMAL = optimal_moves(REG, ["reach", "reach_obstacle", "sequential"])


def _session(task="reach", seed=1, **persona):
    env = REG.task(task).make(backend="kinematic")
    teacher = PersonaTeacher(participant_seed=persona.pop("participant_seed", 3), **persona)
    result = run_session(env, teacher, seed=seed, task_name=task, session_id="s", participant_id="p")
    return with_generator_columns(result.rows, teacher.trace), teacher


def _ready(teacher: PersonaTeacher, task="reach"):
    """A persona reset on a fresh env, and a step context at the env's start state."""
    env = REG.task(task).make(backend="kinematic")
    env.reset(seed=0)
    learner = AdviseQLearner()
    teacher.reset(SessionContext(task_name=task, env=env, learner=learner, demo_budget=150, feedback_budget=75,
                                 seconds_per_step=1.0, rng=np.random.default_rng(0)))
    teacher._new_episode(_ctx(env, learner, action=0, t=0.0))
    return env, learner


def _ctx(env, learner, action, t=300.0, episode=1, fb_left=75, demo_left=150):
    feats = np.array([0.0, 0.0, 0.0, t, env.distance_to_goal(), 0.0])
    names = ("demo_followed", "feedback_followed", "t_episode", "t_session", "distance_to_goal", "cum_reward")
    return StepContext(features=feats, feature_values=dict(zip(names, feats)), state_key=env.state_key,
                       learner_action=action, last_action=-1, episode=episode, step=1, session_step=int(t) + 1,
                       demo_budget_left=demo_left, feedback_budget_left=fb_left, learner=learner, env=env,
                       distance_to_goal=env.distance_to_goal(), cum_reward=0.0)


def _good_and_bad(env):
    good = set(env.optimal_actions())
    return min(good), min(set(range(6)) - good)


def test_feedback_judges_the_move_on_its_own_row_even_with_long_delays():
    """A perfectly accurate slow person: every feedback value matches whether the move logged
    on the same row was a shortest-path move (v1 logged it on a later move)."""
    rows, _ = _session("reach_obstacle", accuracy=1.0, delay_median_s=2.2, feedback_rate=0.5)
    fb = rows[rows["label"] == "feedback"]
    assert len(fb) > 20
    good = np.array([a in OPTIMAL["reach_obstacle"][k] for k, a in zip(fb["state_key"], fb["action"])])
    assert ((fb["feedback_value"] > 0).to_numpy() == good).all()
    assert (fb["reaction_delay_s"] > 0).all() and rows.loc[rows["label"] != "feedback", "reaction_delay_s"].isna().all()


def test_a_slow_reaction_blocks_the_next_moves():
    """While a reaction of d seconds is under way the person cannot judge the next floor(d) moves."""
    rows, _ = _session("reach", feedback_rate=0.9, delay_median_s=2.4, budget_awareness=0.0)
    fb = np.flatnonzero((rows["label"] == "feedback").to_numpy())
    delays = rows["reaction_delay_s"].to_numpy()[fb]
    gaps = np.diff(fb)
    assert (gaps >= 1 + np.floor(delays[:-1])).all()
    assert (gaps[delays[:-1] >= 2.0] >= 3).all() and (delays >= 2.0).any()


@pytest.mark.parametrize("share", [0.3, 0.9])
def test_positive_share_follows_the_persons_aim(share):
    rows, _ = _session("reach", participant_seed=4, positive_share=share, value_drift=0.0, feedback_rate=0.3)
    values = rows.loc[rows["label"] == "feedback", "feedback_value"].astype(int)
    assert len(values) > 30
    measured = float((values > 0).mean())
    assert abs(measured - share) < 0.2


def test_reaction_rates_have_mean_one_and_the_calibrated_ratio():
    from hirlbench_teachers.persona import Q_REF

    r_good, r_bad = reaction_rates(0.66)
    assert r_good + r_bad == pytest.approx(2.0)
    assert Q_REF * r_good / (Q_REF * r_good + (1 - Q_REF) * r_bad) == pytest.approx(0.66)


def test_feedback_thins_out_as_the_learners_recent_moves_improve():
    teacher = PersonaTeacher(participant_seed=2, thinning=0.8, budget_awareness=0.0)
    env, learner = _ready(teacher)
    good, _ = _good_and_bad(env)
    teacher.recent_good = 0.1
    _, poor_learner = teacher.probabilities(_ctx(env, learner, good), good=True, salient=False)
    teacher.recent_good = 0.9
    _, good_learner = teacher.probabilities(_ctx(env, learner, good), good=True, salient=False)
    assert good_learner == pytest.approx(poor_learner * (1 - 0.8 * 0.9) / (1 - 0.8 * 0.1))


def test_demonstrations_follow_stagnation_and_repeated_failure():
    teacher = PersonaTeacher(participant_seed=2, stuck_gain=1.0, fail_gain=0.5, budget_awareness=0.0)
    env, learner = _ready(teacher)
    good, _ = _good_and_bad(env)
    teacher.since_progress = 0
    fresh, _ = teacher.probabilities(_ctx(env, learner, good), good=True, salient=False)
    teacher.since_progress = 20
    stuck, _ = teacher.probabilities(_ctx(env, learner, good), good=True, salient=False)
    lost, _ = teacher.probabilities(_ctx(env, learner, good, episode=5), good=True, salient=False)
    assert stuck == pytest.approx(fresh * 5.0)
    assert lost == pytest.approx(stuck * 3.0)


def test_feedback_comes_in_bursts_and_after_salient_moves():
    teacher = PersonaTeacher(participant_seed=2, salience_gain=2.5, burst_gain=4.0, budget_awareness=0.0)
    env, learner = _ready(teacher)
    _, bad = _good_and_bad(env)
    teacher.recent_good = 0.5
    _, calm = teacher.probabilities(_ctx(env, learner, bad), good=False, salient=False)
    _, salient = teacher.probabilities(_ctx(env, learner, bad), good=False, salient=True)
    teacher.burst = 3.0
    _, burst = teacher.probabilities(_ctx(env, learner, bad), good=False, salient=False)
    assert salient == pytest.approx(calm * 2.5) and burst == pytest.approx(calm * 4.0)


def test_the_plain_task_warms_up_longer_than_structured_ones():
    teacher = PersonaTeacher(participant_seed=2)
    _ready(teacher, "reach")
    plain = teacher.warmup_s
    _ready(teacher, "reach_obstacle")
    assert plain == teacher.persona.warmup_plain_s > teacher.warmup_s == teacher.persona.warmup_structured_s


def test_budget_pacing_scales_rates_with_the_budget_left():
    teacher = PersonaTeacher(participant_seed=2, budget_awareness=2.0)
    env, learner = _ready(teacher)
    good, _ = _good_and_bad(env)
    demo_full, fb_full = teacher.probabilities(_ctx(env, learner, good), good=True, salient=False)
    demo_half, fb_half = teacher.probabilities(_ctx(env, learner, good, fb_left=37.5, demo_left=75), good=True, salient=False)
    assert fb_half == pytest.approx(fb_full / 4) and demo_half == pytest.approx(demo_full / 4)
    _, none_left = teacher.probabilities(_ctx(env, learner, good, fb_left=0), good=True, salient=False)
    assert none_left == 0.0


def test_generator_probabilities_are_kept_per_row():
    rows, teacher = _session("sequential")
    p = rows[["p_none", "p_demonstration", "p_feedback"]].to_numpy()
    assert np.allclose(p.sum(axis=1), 1.0, atol=1e-5) and (p >= 0).all()
    inside = (rows["label"] == "demonstration").to_numpy() & ~np.isin(np.arange(len(rows)) + 1, list(teacher.trace))
    assert inside.any() and (p[inside, 1] == 1.0).all()


def test_no_participant_seed_draws_a_new_person_per_session():
    teacher = PersonaTeacher()
    drawn = set()
    for seed in range(4):
        env = REG.task("reach").make(backend="kinematic")
        teacher.reset(SessionContext(task_name="reach", env=env, learner=AdviseQLearner(), demo_budget=150,
                                     feedback_budget=75, seconds_per_step=1.0, rng=np.random.default_rng(seed)))
        drawn.add(teacher.persona)
    assert len(drawn) == 4
    one = PersonaTeacher(participant_seed=7)
    assert one.persona == sample_persona(7)


def test_population_delays_and_positive_shares_match_the_published_spread():
    people = [sample_persona(s) for s in range(400)]
    medians = np.array([p.delay_median_s for p in people])
    shares = np.array([p.positive_share for p in people])
    assert 0.55 <= medians.min() and medians.max() <= 2.4 and 0.85 <= np.median(medians) <= 1.15
    q1, q3 = np.percentile(shares, [25, 75])
    assert q3 - q1 >= 0.10 and 0.55 <= np.median(shares) <= 0.8
