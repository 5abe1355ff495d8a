"""The scripted teacher family: contracts for every registered one, and each one's defining behaviour.

Unit tests run on a small fake grid env of their own (no pybullet, no task plugin); a few
integration tests go through the real tasks' ``kinematic`` backend and are skipped when the task
plugin cannot be imported.
"""

from __future__ import annotations


import numpy as np
import pytest

from hirlbench import Demonstration, Feedback
from hirlbench.data.features import FEATURES, compute_features
from hirlbench_learners.advise import AdviseQLearner, LearnerParams
from hirlbench.plugin.manager import get_registry
from hirlbench.sim.session import SessionConfig, run_session
from hirlbench.sim.teaching import SessionContext, StepContext
from hirlbench_teachers.bpref import BPrefTeacher
from hirlbench_teachers.expert import A_REF, expert_advantages, expert_importance, learner_importance, move_improvements, successor_outcomes
from hirlbench_teachers.huang import HuangTeacher
from hirlbench_teachers.oracles import EarlyAdvisingOracle, ImportanceAdvisingOracle, MistakeCorrectingOracle

MOVES = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]])


class FakeGridEnv:
    """A 3-D grid with the hirlbench task API and no obstacle: -1 per move, goal ends the episode.

    It has no ``mdp``, so the teachers use their fallback successor model (optimal_actions()).
    """

    task_name = "fake"
    seconds_per_step = 1.0
    session_time_limit = 300.0
    max_episode_steps = 60

    def __init__(self, shape=(5, 5, 5), start=(0, 0, 0), goal=(3, 2, 1)):
        self.shape = np.array(shape)
        self.start = np.array(start)
        self.goal = np.array(goal)
        self.cell = self.start.copy()
        self.steps = 0

    def reset(self, *, seed=None, options=None):
        self.cell = self.start.copy()
        self.steps = 0
        return self.cell.astype(np.float32), {}

    def set_cell(self, cell):
        self.cell = np.array(cell)

    def _dest(self, a):
        d = self.cell + MOVES[a]
        return d if np.all((d >= 0) & (d < self.shape)) else self.cell

    def step(self, a):
        self.steps += 1
        self.cell = self._dest(int(a))
        terminated = bool(np.all(self.cell == self.goal))
        truncated = not terminated and self.steps >= self.max_episode_steps
        return self.cell.astype(np.float32), -1.0, terminated, truncated, {}

    @property
    def state_key(self):
        return ",".join(str(int(x)) for x in self.cell)

    def distance_to_goal(self):
        return float(0.05 * np.linalg.norm(self.cell - self.goal))

    def shortest_path_length(self):
        return int(np.abs(self.cell - self.goal).sum())

    def optimal_path_length(self):
        return int(np.abs(self.start - self.goal).sum())

    def optimal_actions(self):
        here = self.shortest_path_length()
        return [a for a in range(6) if np.abs(self._dest(a) - self.goal).sum() == here - 1]

    def expert_action(self):
        acts = self.optimal_actions()
        return acts[0] if acts else None

    def expert_path(self, max_len=None):
        saved, path = self.cell.copy(), []
        limit = self.shortest_path_length() if max_len is None else max_len
        while len(path) < limit and self.expert_action() is not None:
            a = self.expert_action()
            path.append(a)
            self.cell = self._dest(a)
        self.cell = saved
        return path


def session_context(env, learner=None, seed=0, demo_budget=150, feedback_budget=75):
    return SessionContext(
        task_name="fake",
        env=env,
        learner=learner or AdviseQLearner(),
        demo_budget=demo_budget,
        feedback_budget=feedback_budget,
        seconds_per_step=1.0,
        rng=np.random.default_rng(seed),
    )


def step_context(env, learner, action, session_step, episode=1, demo_left=150, feedback_left=75):
    feats = compute_features(
        {
            "cum_demo_steps": 150 - demo_left,
            "demo_budget": 150,
            "cum_feedback": 75 - feedback_left,
            "feedback_budget": 75,
            "t_episode": float(session_step - 1),
            "t_session": float(session_step - 1),
            "distance_to_goal": env.distance_to_goal(),
            "cum_reward": -float(session_step - 1),
        }
    )[0]
    return StepContext(
        features=feats,
        feature_values=dict(zip(FEATURES, feats.tolist())),
        state_key=env.state_key,
        learner_action=int(action),
        last_action=-1,
        episode=episode,
        step=session_step,
        session_step=session_step,
        demo_budget_left=demo_left,
        feedback_budget_left=feedback_left,
        learner=learner,
        env=env,
        distance_to_goal=env.distance_to_goal(),
        cum_reward=-float(session_step - 1),
    )


def random_walk(env, learner, n, seed=1, **kw):
    """``n`` step contexts along a random walk of the env (the env is left where each one was made).

    Yields (context, correct label) and moves the env after the caller has used the context.
    """
    rng = np.random.default_rng(seed)
    env.reset()
    for t in range(1, n + 1):
        a = int(rng.integers(6))
        correct = 1 if a in env.optimal_actions() else -1
        yield step_context(env, learner, a, t, **kw), correct
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()


class Recorder:
    """Wraps a teacher; records what it saw (budgets, expert facts) and what it answered."""

    def __init__(self, teacher):
        self.teacher = teacher
        self.log: list[dict] = []

    def reset(self, ctx):
        self.teacher.reset(ctx)

    def decide(self, ctx):
        seen = {
            "state": ctx.state_key,
            "action": ctx.learner_action,
            "optimal": ctx.learner_action in ctx.env.optimal_actions(),
            "demo_left": ctx.demo_budget_left,
            "feedback_left": ctx.feedback_budget_left,
            "learner_importance": learner_importance(ctx),
            "expert_importance": expert_importance(ctx.env, 0.9),
        }
        answer = self.teacher.decide(ctx)
        self.log.append({**seen, "answer": answer})
        return answer


def answers(log):
    return [(e["state"], e["action"], e["answer"]) for e in log]


def run_recorded(teacher, seed=0, demo_budget=12, feedback_budget=10, time_limit=300.0, env=None, learner=None):
    rec = Recorder(teacher)
    cfg = SessionConfig(
        demo_budget=demo_budget,
        feedback_budget=feedback_budget,
        time_limit_s=time_limit,
        eval_episodes=1,
        learner_params=learner or {},
    )
    result = run_session(env or FakeGridEnv(), rec, seed=seed, config=cfg, record_rows=False)
    return rec.log, result.outcome


# ---------------------------------------------------------------------------------------------
# Every registered scripted teacher
# ---------------------------------------------------------------------------------------------

SCRIPTED = sorted(s.name for s in get_registry().items("teachers") if s.family == "scripted")


def _build_or_skip(name):
    spec = get_registry().teacher(name)
    try:
        teacher = spec.build()
        teacher.reset(session_context(FakeGridEnv()))
    except Exception as exc:  # e.g. human_rate: needs the run's dataset (content policy)
        if "dataset" in str(exc).lower():
            pytest.skip(f"teacher {name!r} needs a dataset: {exc}")
        raise
    return spec


@pytest.mark.parametrize("name", SCRIPTED)
def test_every_scripted_teacher_answers_within_budgets_and_is_deterministic(name):
    spec = _build_or_skip(name)
    logs = []
    # the default learner, and one with q_init = 0 whose Q-values (hence importance) spread at once
    for seed, learner in [(3, None), (3, None), (3, {"q_init": 0.0}), (4, None)]:
        steps = 0
        run_logs = []
        for k in range(40):  # sessions until at least 100 decisions (good teachers end them fast)
            if steps >= 100:
                break
            log, outcome = run_recorded(spec.build(), seed=seed * 10 + k, learner=learner)
            run_logs.append(answers(log))
            steps += len(log)
            assert outcome["demo_steps"] <= 12 and outcome["feedback"] <= 10
            assert outcome["ignored_over_budget"] == {"demonstration": 0, "feedback": 0}
            for e in log:
                a = e["answer"]
                assert a is None or isinstance(a, (Feedback, Demonstration)), a
                if isinstance(a, Feedback):
                    assert e["feedback_left"] > 0
                if isinstance(a, Demonstration):
                    assert e["demo_left"] > 0 and len(a.actions) <= e["demo_left"]
        logs.append(run_logs)
        assert steps >= 100
    assert logs[0] == logs[1], "same seed, different answers"


def test_none_is_silent_and_the_oracle_family_is_registered():
    reg = get_registry()
    for name in ("none", "oracle", "oracle_importance", "oracle_mistake", "huang",
                 "bpref_stoc", "bpref_mistake", "bpref_skip", "bpref_myopic", "persona"):
        spec = reg.teacher(name)
        assert spec.family == "scripted" and spec.version >= 1 and spec.description
    log, _ = run_recorded(reg.teacher("none").build())
    assert all(e["answer"] is None for e in log)


# ---------------------------------------------------------------------------------------------
# The expert's view
# ---------------------------------------------------------------------------------------------


def test_fallback_successor_model_on_an_env_without_grid_tables():
    env = FakeGridEnv()
    env.set_cell((1, 1, 1))  # goal (3,2,1): L = 3; optimal: +x, +y
    rewards, lengths = successor_outcomes(env)
    assert rewards == [-1.0] * 6
    assert lengths == [2, 3, 2, 3, 3, 3]
    np.testing.assert_array_equal(expert_advantages(env), [0, -1, 0, -1, -1, -1])
    np.testing.assert_array_equal(move_improvements(env), [1, 0, 1, 0, 0, 0])
    # I*(s) = gamma * (V*(L-1) - V*(L)) = gamma**L
    assert expert_importance(env, 0.9) == pytest.approx(0.9**3)


# ---------------------------------------------------------------------------------------------
# Oracles
# ---------------------------------------------------------------------------------------------


def test_early_advising_oracle_keeps_its_behaviour():
    env, learner = FakeGridEnv(), AdviseQLearner()
    t = EarlyAdvisingOracle()
    t.reset(session_context(env, learner))
    for ctx, correct in random_walk(env, learner, 200):
        a = t.decide(ctx)
        if correct > 0:
            assert a == Feedback(1)
        else:
            assert isinstance(a, Demonstration) and list(a.actions) == env.expert_path(3)
    env.set_cell((0, 0, 0))  # -x (1) is not optimal here
    assert t.decide(step_context(env, learner, 1, 1, demo_left=2)) == Demonstration(env.expert_path(2))
    assert t.decide(step_context(env, learner, 1, 1, demo_left=0)) == Feedback(-1)
    assert t.decide(step_context(env, learner, 1, 1, demo_left=0, feedback_left=0)) is None
    assert t.decide(step_context(env, learner, 0, 1, feedback_left=0)) is None  # optimal, no feedback left


def _set_importance(learner, state, spread):
    q = learner.q_values(state)
    q[:] = -10.0
    q[0] = -10.0 + spread


def test_oracle_importance_advises_only_above_the_threshold():
    env, learner = FakeGridEnv(), AdviseQLearner()
    t = ImportanceAdvisingOracle(threshold=0.25, q_source="learner")
    t.reset(session_context(env, learner))
    rng = np.random.default_rng(0)
    seen_above = 0
    for ctx, correct in random_walk(env, learner, 300):
        spread = float(rng.choice([0.0, 0.1, 0.25, 0.2500001, 1.0, 4.5]))
        _set_importance(learner, ctx.state_key, spread)
        a = t.decide(ctx)
        if learner_importance(ctx) <= 0.25:
            assert a is None
        else:
            seen_above += 1
            if correct > 0:
                assert a == Feedback(1)
            else:
                assert a == Demonstration(env.expert_path(1))
    assert seen_above > 100


def test_oracle_mistake_never_advises_an_optimal_move():
    env, learner = FakeGridEnv(), AdviseQLearner()
    t = MistakeCorrectingOracle(threshold=0.25, q_source="learner")
    t.reset(session_context(env, learner))
    rng = np.random.default_rng(1)
    advised = 0
    for ctx, correct in random_walk(env, learner, 300, seed=2):
        _set_importance(learner, ctx.state_key, float(rng.choice([0.0, 1.0])))
        a = t.decide(ctx)
        if correct > 0 or learner_importance(ctx) <= 0.25:
            assert a is None
        else:
            advised += 1
            assert isinstance(a, Demonstration) and list(a.actions) == env.expert_path(1)
    assert advised > 20
    # out of demonstrations: "bad"; out of both: nothing
    env.set_cell((0, 0, 0))
    _set_importance(learner, env.state_key, 1.0)
    assert t.decide(step_context(env, learner, 1, 1, demo_left=0)) == Feedback(-1)
    assert t.decide(step_context(env, learner, 1, 1, demo_left=0, feedback_left=0)) is None


@pytest.mark.parametrize("cls", [ImportanceAdvisingOracle, MistakeCorrectingOracle])
@pytest.mark.parametrize("q_source", ["learner", "expert"])
def test_importance_oracles_in_sessions(cls, q_source):
    key = f"{q_source}_importance"
    total = 0
    for seed in range(4):
        log, _ = run_recorded(cls(threshold=0.25, q_source=q_source), seed=seed, demo_budget=40, feedback_budget=30)
        for e in log:
            if e["answer"] is not None:
                total += 1
                assert e[key] > 0.25
                if cls is MistakeCorrectingOracle:
                    assert not e["optimal"]
    if q_source == "expert":
        assert total > 0


def test_learner_importance_is_zero_until_the_learner_has_seen_a_reward_difference():
    # q_init = -1/(1-gamma) is the fixed point of a -1 step: exploring alone changes nothing
    learner = AdviseQLearner()
    learner.observe("a", 2, -1.0, "b", False)
    assert np.ptp(learner.q_values("a")) == 0.0
    learner.observe("b", 0, -1.0, "goal", True)
    assert np.ptp(learner.q_values("b")) == pytest.approx(4.5)


# ---------------------------------------------------------------------------------------------
# huang
# ---------------------------------------------------------------------------------------------


def _huang_labels(teacher, n=300, seed=5, env=None):
    env, learner = env or FakeGridEnv(), AdviseQLearner()
    teacher.reset(session_context(env, learner, seed=seed))
    out = []
    for ctx, correct in random_walk(env, learner, n, seed=seed):
        out.append((ctx.session_step, correct, teacher.decide(ctx)))
    return out


def test_huang_with_perfect_settings_labels_every_step_correctly():
    out = _huang_labels(HuangTeacher(frequency=1.0, delay=0, strictness=1.0, bias=0.0, accuracy=1.0))
    assert all(a == Feedback(c) for _, c, a in out)
    assert {c for _, c, _ in out} == {1, -1}


def test_huang_only_good_with_bias_one_and_never_with_frequency_zero():
    for acc in (1.0, 0.6, 0.0):
        out = _huang_labels(HuangTeacher(frequency=1.0, delay=0, bias=1.0, accuracy=acc))
        assert {a for _, _, a in out} == {Feedback(1)}
    out = _huang_labels(HuangTeacher(frequency=0.0, delay=0, bias=0.0, accuracy=1.0))
    assert all(a is None for _, _, a in out)


@pytest.mark.parametrize("delay", [1, 2, 5])
def test_huang_delay_lands_the_label_for_step_t_at_step_t_plus_delay(delay):
    out = _huang_labels(HuangTeacher(frequency=1.0, delay=delay, bias=0.0, accuracy=1.0))
    assert all(a is None for _, _, a in out[:delay])
    for (t, correct, _), (t2, _, a) in zip(out, out[delay:]):
        assert t2 == t + delay and a == Feedback(correct)


def test_huang_accuracy_and_frequency_rates():
    out = _huang_labels(HuangTeacher(frequency=1.0, delay=0, bias=0.0, accuracy=0.7), n=3000)
    right = np.mean([a.value == c for _, c, a in out])
    assert 0.65 < right < 0.75
    out = _huang_labels(HuangTeacher(frequency=0.3, delay=0, bias=0.0, accuracy=1.0), n=3000)
    given = [(c, a) for _, c, a in out if a is not None]
    assert 0.26 < len(given) / len(out) < 0.34 and all(a.value == c for c, a in given)


def test_huang_strictness():
    # on the fake env every non-optimal move is non-improving (Δ = 0): strictness 0 calls it good
    out = _huang_labels(HuangTeacher(frequency=1.0, delay=0, strictness=0.0, bias=0.0, accuracy=1.0))
    assert {a for _, _, a in out} == {Feedback(1)}
    out = _huang_labels(HuangTeacher(frequency=1.0, delay=0, strictness=2.0, bias=0.0, accuracy=1.0))
    assert {a for _, _, a in out} == {Feedback(-1)}


def test_huang_respects_the_feedback_budget():
    env, learner = FakeGridEnv(), AdviseQLearner()
    t = HuangTeacher(frequency=1.0, delay=3, bias=0.0, accuracy=1.0)
    t.reset(session_context(env, learner))
    for ctx, _ in random_walk(env, learner, 50, feedback_left=0):
        assert t.decide(ctx) is None


# ---------------------------------------------------------------------------------------------
# B-Pref critics
# ---------------------------------------------------------------------------------------------


def _critic_labels(teacher, n=400, seed=7, env=None):
    env, learner = env or FakeGridEnv(), AdviseQLearner()
    teacher.reset(session_context(env, learner, seed=seed))
    return [(ctx, c, teacher.decide(ctx)) for ctx, c in random_walk(env, learner, n, seed=seed)]


def test_bpref_perfect_critic_and_mistake_extremes():
    perfect = _critic_labels(BPrefTeacher())
    assert all(a == Feedback(c) for _, c, a in perfect)
    eps0 = _critic_labels(BPrefTeacher(eps_mistake=0.0))
    assert [a for *_, a in eps0] == [a for *_, a in perfect]
    eps1 = _critic_labels(BPrefTeacher(eps_mistake=1.0))
    assert all(a == Feedback(-c) for _, c, a in eps1)
    some = _critic_labels(BPrefTeacher(eps_mistake=0.1), n=3000)
    assert 0.07 < np.mean([a.value != c for _, c, a in some]) < 0.13


def test_bpref_stoc_huge_beta_is_the_perfect_critic_and_beta_one_is_boltzmann():
    perfect = [a for *_, a in _critic_labels(BPrefTeacher())]
    assert [a for *_, a in _critic_labels(BPrefTeacher(beta=1e9))] == perfect
    stoc = _critic_labels(BPrefTeacher(beta=1.0), n=4000)
    good_when_optimal = np.mean([a.value > 0 for _, c, a in stoc if c > 0])
    good_when_wasted = np.mean([a.value > 0 for _, c, a in stoc if c < 0])  # A = -1 on the fake env
    p = 1 / (1 + np.exp(-(0 - A_REF)))
    assert abs(good_when_optimal - p) < 0.04 and abs(good_when_wasted - (1 - p)) < 0.04


def test_bpref_skip_gives_no_label_below_the_threshold():
    t = BPrefTeacher(eps_skip=0.05)  # threshold 0.05 / (1 - 0.9) = 0.5
    t.reset(session_context(FakeGridEnv()))
    assert t.skip_threshold == pytest.approx(0.5)
    labelled = 0
    log = []
    for seed in range(3):
        log += run_recorded(BPrefTeacher(eps_skip=0.05), seed=seed, feedback_budget=75)[0]
    for e in log:
        if e["expert_importance"] <= 0.5:
            assert e["answer"] is None
        elif e["feedback_left"] > 0:
            labelled += 1
            assert e["answer"] == Feedback(1 if e["optimal"] else -1)
    assert labelled > 0


def test_bpref_myopic_weights_recent_advantages_by_gamma():
    env, learner = FakeGridEnv(), AdviseQLearner()
    t = BPrefTeacher(gamma=0.5, segment=3)
    t.reset(session_context(env, learner))
    env.set_cell((0, 0, 0))  # optimal: +x (0), +y (2), +z (4); -x (1) is blocked: A = -1
    seq = [1, 1, 0]  # two wasted moves, then an optimal one
    got = []
    for t_, a in enumerate(seq, start=1):
        got.append(t.decide(step_context(env, learner, a, t_)))
    # m = 1*(0+.5) + .5*(-1+.5) + .25*(-1+.5) = 0.125 >= 0 -> good
    assert got == [Feedback(-1), Feedback(-1), Feedback(1)]
    assert t.margin() == pytest.approx(0.125)
    got = t.decide(step_context(env, learner, 3, 4))  # -y blocked at y=0: A = -1
    # history (segment 3): [-1, 0, -1] -> m = -0.5 + .5*.5 + .25*(-.5) = -0.375
    assert got == Feedback(-1) and t.margin() == pytest.approx(-0.375)
    # a new episode forgets the history
    assert t.decide(step_context(env, learner, 0, 1, episode=2)) == Feedback(1)
    assert t.margin() == pytest.approx(0.5)


def test_bpref_frequency_and_budget():
    out = _critic_labels(BPrefTeacher(frequency=0.0))
    assert all(a is None for *_, a in out)
    env, learner = FakeGridEnv(), AdviseQLearner()
    t = BPrefTeacher()
    t.reset(session_context(env, learner))
    assert all(t.decide(ctx) is None for ctx, _ in random_walk(env, learner, 30, feedback_left=0))


def test_bad_parameters_are_refused():
    for bad in (dict(frequency=1.5), dict(delay=-1), dict(delay=0.5), dict(bias=-0.1), dict(accuracy=2)):
        with pytest.raises(ValueError):
            HuangTeacher(**bad)
    for bad in (dict(beta=0), dict(eps_mistake=1.1), dict(eps_skip=-1), dict(gamma=0), dict(segment=0)):
        with pytest.raises(ValueError):
            BPrefTeacher(**bad)
    with pytest.raises(ValueError):
        ImportanceAdvisingOracle(q_source="teacher")
    with pytest.raises(ValueError):
        EarlyAdvisingOracle(demo_length=0)


# ---------------------------------------------------------------------------------------------
# Integration: the real tasks (kinematic backend)
# ---------------------------------------------------------------------------------------------


def _task(name):
    pytest.importorskip("hirlbench_panda", reason="the task plugin hirlbench_panda is not importable yet")
    return get_registry().task(name).make(backend="kinematic")


def _replay(env, prefix):
    env.reset(seed=0)
    for a in prefix:
        env.step(a)


@pytest.mark.parametrize("task", ["reach", "reach_obstacle", "sequential"])
def test_successor_model_matches_stepping_the_real_task(task):
    env = _task(task)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    path = env.expert_path(None)
    prefixes = [[], path[:-1], path[:4]]
    for i, a in enumerate(path):  # one move before each intermediate target
        if env.step(a)[-1]["subgoal_reached"] and i < len(path) - 1:
            prefixes.append(path[:i])
    prefixes += [list(rng.integers(6, size=k)) for k in (3, 8, 15, 25, 40)]
    seen = set()
    for prefix in prefixes:
        _replay(env, prefix)
        here = env.shortest_path_length()
        rewards, lengths = successor_outcomes(env)
        adv = expert_advantages(env)
        for a in range(6):
            _replay(env, prefix)
            _, r, term, _, _ = env.step(a)
            after = 0 if term else env.shortest_path_length()
            assert (rewards[a], lengths[a]) == (r, after), (task, prefix, a)
            assert adv[a] == r + here - after
            seen.add(adv[a])
    assert {0.0, -1.0} <= seen and seen <= {0.0, -1.0, -2.0}


def test_expert_advantages_cover_the_obstacle_penalty():
    env = _task("reach_obstacle")
    env.reset(seed=0)
    # walk -x along the table until the wall blocks: that move is then blocked and penalised
    for _ in range(10):
        _, r, *_ = env.step(1)
        if r < -1:
            break
    assert r == -2.0
    assert expert_advantages(env)[1] == -2.0
    assert expert_importance(env, 0.9) >= 1.0  # next to the wall the stake is large


def test_new_teachers_run_full_sessions_on_the_kinematic_tasks():
    reg = get_registry()
    for task in ("reach", "reach_obstacle"):
        env = _task(task)
        for name in ("oracle_importance", "oracle_mistake", "huang", "bpref_stoc", "bpref_mistake",
                     "bpref_skip", "bpref_myopic"):
            res = run_session(env, reg.teacher(name).build(), seed=11, task_name=task, record_rows=False)
            o = res.outcome
            assert o["outcome"] in ("Done", "Time") and o["demo_steps"] <= 150 and o["feedback"] <= 75
            assert o["ignored_over_budget"] == {"demonstration": 0, "feedback": 0}
        expert = ImportanceAdvisingOracle(q_source="expert")
        assert run_session(env, expert, seed=11, record_rows=False).outcome["success"]
