"""The engine: BatchGridEnv = GridEnv; n sessions in lock-step = the same sessions one at a time."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from hirlbench import Demonstration, Feedback
from hirlbench.data.catalog import open_dataset
from hirlbench.data.features import compute_features
from hirlbench.fit.deploy import ContentPolicy, DeployedTeacher
from hirlbench.fit.evaluate import decision_points, fit_teacher_model
from hirlbench.plugin.manager import get_registry
from hirlbench.run.records import session_trace
from hirlbench.sim.session import SessionConfig, run_session
from hirlbench.sim.rng import lemire_is_exact as _lemire_is_exact
from hirlbench.fit.deploy import LearnedPlan
from hirlbench.sim.session import run_sessions as run_sessions_vectorised
from hirlbench_panda.batch import BatchGridEnv, compare_with_single_env
from hirlbench_panda.envs import GridEnv

REG = get_registry()
TASKS = REG.names("tasks")
OUTCOME_KEYS = set(run_session(GridEnv("reach"), REG.teacher("none").build(), 0,
                               config=SessionConfig(time_limit_s=3), record_rows=False).outcome)


def _scalar(task, teacher, seed, config=None, session_id="session"):
    return run_session(GridEnv(task), teacher, seed, config, task_name=task, session_id=session_id)


# --- BatchGridEnv ------------------------------------------------------------------------------


@pytest.mark.parametrize("task", TASKS)
def test_batch_env_equals_grid_env_on_the_same_actions(task):
    r = compare_with_single_env(task, "kinematic", n_copies=4, moves=400, seed=1)
    assert r["differences"] == 0
    assert r["goals"] > 0 and r["truncations"] > 0 and r["blocked_by_grid"] > 0  # every branch exercised


def test_batch_env_equals_pybullet_on_the_same_actions():
    r = compare_with_single_env("reach_obstacle", "pybullet", n_copies=2, moves=150, seed=2)
    assert r["differences"] == 0 and r["physically_blocked"] == 0 and r["goals"] > 0


@pytest.mark.parametrize("task", TASKS)
def test_batch_env_accessors_and_views_match_the_single_env(task):
    rng = np.random.default_rng(0)
    batch, single = BatchGridEnv(task, 3), GridEnv(task)
    single.reset()
    for _ in range(60):
        a = int(rng.integers(6))
        actions = np.array([a, (a + 1) % 6, a])
        mask = np.array([True, False, True])
        before = batch.cell.copy()
        rewards, term, trunc, info = batch.step(actions, mask)
        _, r, t, tr, inf = single.step(a)
        assert batch.cell[1] == before[1] and rewards[1] == 0.0  # masked out: not moved
        assert (rewards[0], term[0], trunc[0], bool(info["blocked"][0])) == (r, t, tr, inf["blocked"])
        view = batch.view(0)
        assert view.state_key == single.state_key == batch.state_keys[batch.state_index[0]]
        assert view.distance_to_goal() == single.distance_to_goal() == batch.distance_to_goal()[0]
        assert view.optimal_actions() == single.optimal_actions() == list(np.flatnonzero(batch.optimal_mask()[0]))
        assert view.expert_action() == single.expert_action()
        assert view.expert_path(5) == single.expert_path(5) == batch.expert_path(0, 5)
        assert view.shortest_path_length() == single.shortest_path_length() == batch.shortest_path_length()[0]
        assert np.array_equal(batch.observations()[0], single._obs())
        if t or tr:
            single.reset()
            batch.reset(np.array([True, False, True]))
    assert view.geometry() == single.geometry() and view.max_episode_steps == single.max_episode_steps


# --- sessions: the same as run_session ---------------------------------------------------------


def test_the_tie_replay_is_numpys_own():
    assert _lemire_is_exact()


@pytest.mark.parametrize("task", TASKS)
@pytest.mark.parametrize("teacher", ["none", "oracle", "oracle_importance", "huang", "bpref_myopic", "persona"])
def test_vectorised_sessions_equal_scalar_kinematic_sessions(task, teacher):
    """Same seed, same session: rows, outcome and trace (the arithmetic and the draws are the scalar ones)."""
    seeds = [0, 1, 2]
    config = SessionConfig(time_limit_s=200)
    vec = run_sessions_vectorised(task, teacher, seeds, config, record_rows=True, session_ids=["a", "b", "c"])
    for seed, sid, v in zip(seeds, "abc", vec):
        sc = _scalar(task, REG.teacher(teacher).build(), seed, config, session_id=sid)
        assert set(v["outcome"]) == OUTCOME_KEYS
        assert v["outcome"] == sc.outcome
        assert v["trace"] == session_trace(sc.rows)
        assert v["rows"].equals(sc.rows)


@pytest.mark.parametrize("teacher", ["oracle_mistake", "bpref_stoc", "bpref_mistake", "bpref_skip", "human_rate"])
def test_run_plans_and_run_seeds_give_the_scalar_sessions(teacher):
    """As `hirlbench run` would call it: a TeacherPlan, SeedSequence seeds, the content policy in extra."""
    from hirlbench.run.keys import session_seed
    from hirlbench.run.plan import TeacherPlan

    spec = REG.teacher(teacher)
    plan = TeacherPlan(teacher, 1, "scripted", spec.plugin, dict(spec.params), "scripted")
    extra = {"content_policy": ContentPolicy.from_frame(open_dataset().frame)}
    seeds = [session_seed(0, "reach", i) for i in range(3)]
    config = SessionConfig(time_limit_s=150)
    vec = run_sessions_vectorised("reach", plan, seeds, config, extra=extra, record_rows=True)
    again = run_sessions_vectorised("reach", plan, seeds, config, extra=extra)  # the seeds were not consumed
    assert [r["outcome"] for r in again] == [r["outcome"] for r in vec]
    for i, v in enumerate(vec):
        t = spec.build(**plan.params)
        sc = run_session(GridEnv("reach"), t, session_seed(0, "reach", i), config, task_name="reach",
                         session_id=f"session-{i}", extra=extra)
        assert v["outcome"] == sc.outcome and v["rows"].equals(sc.rows)
        assert v["content_sources"] == dict(getattr(t, "sources", None) or {})


def test_results_do_not_depend_on_how_sessions_are_batched():
    seeds = list(range(10))
    for teacher in ("none", "oracle", "huang"):
        one = run_sessions_vectorised("sequential", teacher, seeds, SessionConfig(time_limit_s=120))
        two = run_sessions_vectorised("sequential", teacher, seeds, SessionConfig(time_limit_s=120), batch_size=5)
        odd = run_sessions_vectorised("sequential", teacher, seeds[3:7], SessionConfig(time_limit_s=120),
                                      session_ids=[f"session-{k}" for k in seeds[3:7]])
        assert [(r["outcome"], r["trace"]) for r in one] == [(r["outcome"], r["trace"]) for r in two]
        assert [(r["outcome"], r["trace"]) for r in one[3:7]] == [(r["outcome"], r["trace"]) for r in odd]


@pytest.mark.parametrize("teacher", ["none", "oracle"])
def test_vectorised_and_scalar_are_the_same_process(teacher):
    """Different seeds on each side (so: different draws): success rate and steps agree statistically."""
    n = 200
    config = SessionConfig(time_limit_s=150 if teacher == "none" else 600)
    vec = run_sessions_vectorised("reach", teacher, range(n), config)
    env = GridEnv("reach")
    sc = [run_session(env, REG.teacher(teacher).build(), 10_000 + k, config, record_rows=False).outcome for k in range(n)]
    v_ok = sum(r["outcome"]["success"] for r in vec)
    s_ok = sum(o["success"] for o in sc)
    if teacher == "none":  # the oracle always succeeds; its sessions differ in length
        assert 0 < v_ok + s_ok < 2 * n
    _, p_success = stats.fisher_exact([[v_ok, n - v_ok], [s_ok, n - s_ok]])
    v_steps = [r["outcome"]["steps"] for r in vec]
    s_steps = [o["steps"] for o in sc]
    assert np.std(v_steps) > 0 and np.std(s_steps) > 0
    p_steps = stats.mannwhitneyu(v_steps, s_steps).pvalue
    v_greedy = [r["outcome"]["greedy_success"] for r in vec]
    p_greedy = stats.mannwhitneyu(v_greedy, [o["greedy_success"] for o in sc]).pvalue
    assert min(p_success, p_steps, p_greedy) > 0.01, (v_ok, s_ok, np.mean(v_steps), np.mean(s_steps))


class Always:
    """Answers every decision point with the same answer (one object per session)."""

    def __init__(self, answer):
        self.answer = answer

    def reset(self, ctx):
        self.seen = 0

    def decide(self, ctx):
        self.seen += 1
        return self.answer


def test_budgets_are_respected_and_over_budget_answers_counted():
    config = SessionConfig(demo_budget=5, feedback_budget=3, time_limit_s=100)
    for answer in (Demonstration([0, 0, 0, 0]), Feedback(+1), Feedback(-1)):
        vec = run_sessions_vectorised("reach", lambda: Always(answer), range(4), config, record_rows=True)
        for seed, v in enumerate(vec):
            out = v["outcome"]
            assert out["demo_steps"] <= 5 and out["feedback"] <= 3
            sc = _scalar("reach", Always(answer), seed, config, session_id=f"session-{seed}")
            assert out == sc.outcome and v["rows"].equals(sc.rows)
        if isinstance(answer, Demonstration):
            assert out["demo_steps"] == 5 and out["demonstrations"] == 2  # 4 + the 1 left
            assert out["ignored_over_budget"]["demonstration"] > 0
        else:
            assert out["feedback"] == 3 and out["ignored_over_budget"]["feedback"] == out["steps"] - 3


def test_a_bad_answer_is_a_type_error():
    with pytest.raises(TypeError, match="expected None, Feedback or Demonstration"):
        run_sessions_vectorised("reach", lambda: Always("help"), range(2), SessionConfig(time_limit_s=5))


def test_one_teacher_object_for_many_sessions_is_refused():
    with pytest.raises(ValueError, match="one per session"):
        run_sessions_vectorised("reach", REG.teacher("oracle").build(), range(2))


# --- learned teachers: one predict_proba per step for the batch --------------------------------


@pytest.fixture(scope="module")
def tiny_plan():
    frame = open_dataset().frame
    frame = frame[frame["task"] == "reach"]
    model = fit_teacher_model(REG.teacher("layered_rf"), frame, params={"n_estimators": 5}, seed=0)
    from hirlbench.fit.compile import compile_model

    return LearnedPlan(compile_model(model, X_check=compute_features(frame)), ContentPolicy.from_frame(frame))


class CountingPredictor:
    """Wraps a compiled model and counts its predict_proba calls."""

    def __init__(self, inner):
        self.inner, self.calls, self.rows = inner, 0, []

    def predict_proba(self, X):
        self.calls += 1
        self.rows.append(len(X))
        return self.inner.predict_proba(X)

    def predict_labels(self, proba, X):
        return self.inner.predict_labels(proba, X)

    @property
    def content(self):  # the model's content mode (a wrapper without it would deploy "model" content)
        return getattr(self.inner, "content", "model")


@pytest.mark.parametrize("decision", ["argmax", "sample"])
def test_learned_teacher_calls_predict_proba_once_per_step_and_equals_the_scalar_teacher(tiny_plan, decision):
    counting = CountingPredictor(tiny_plan.predictor)
    plan = LearnedPlan(counting, tiny_plan.policy, decision)
    seeds = list(range(6))
    config = SessionConfig(time_limit_s=150)
    vec = run_sessions_vectorised("reach", plan, seeds, config, record_rows=True)
    frames = [v["rows"] for v in vec]
    decision_steps = set().union(*(f.loc[decision_points(f), "t_session"] for f in frames))
    # sessions run in lock-step: one call per loop step in which some session decides
    assert counting.calls == len(decision_steps)
    assert sum(counting.rows) == sum(int(decision_points(f).sum()) for f in frames)
    for seed, v in zip(seeds, vec):
        teacher = DeployedTeacher(tiny_plan.predictor, tiny_plan.policy, decision)
        sc = _scalar("reach", teacher, seed, config, session_id=f"session-{seed}")
        assert v["outcome"] == sc.outcome and v["rows"].equals(sc.rows)
        assert v["content_sources"] == dict(teacher.sources)
    if decision == "sample":  # the tuned v3 rule rarely intervenes under argmax (docs/benchmark.md)
        assert any(v["outcome"]["demonstrations"] + v["outcome"]["feedback"] for v in vec)  # it did intervene
    regrouped = run_sessions_vectorised("reach", LearnedPlan(tiny_plan.predictor, tiny_plan.policy, decision),
                                        seeds, config, batch_size=4)
    assert [r["outcome"] for r in regrouped] == [v["outcome"] for v in vec]


def test_a_run_plan_with_the_content_policy_in_extra_is_accepted(tiny_plan):
    from hirlbench.run.plan import TeacherPlan

    plan = TeacherPlan("layered_rf", 1, "learned", "p", {}, "argmax", tiny_plan.predictor)
    a = run_sessions_vectorised("reach", plan, range(3), SessionConfig(time_limit_s=60),
                                extra={"content_policy": tiny_plan.policy})
    b = run_sessions_vectorised("reach", tiny_plan, range(3), SessionConfig(time_limit_s=60))
    assert [r["outcome"] for r in a] == [r["outcome"] for r in b]
