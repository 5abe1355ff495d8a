"""The teaching session: schema rows, budgets, Done/Time, determinism, oracle vs none."""

from __future__ import annotations

import numpy as np
import pytest

from hirlbench import Demonstration, Feedback
from hirlbench.data.features import compute_features
from hirlbench.data.validate import validate
from hirlbench.data.structure import decision_points
from hirlbench.plugin.manager import get_registry
from hirlbench.sim.session import SessionConfig, run_session

REG = get_registry()
TASKS = REG.names("tasks")
#: teachers that need nothing but the task (human_rate needs a run's dataset)
SELF_CONTAINED = [s.name for s in REG.items("teachers") if s.family == "scripted" and s.name != "human_rate"]


def _env(task="reach", backend="kinematic"):
    return REG.task(task).make(backend=backend)


class Spy:
    """Records every step context; answers with a fixed script."""

    def __init__(self, answer=lambda ctx: None):
        self.answer = answer
        self.seen = []

    def reset(self, ctx):
        self.seen = []

    def decide(self, ctx):
        self.seen.append(ctx)
        return self.answer(ctx)


@pytest.mark.parametrize("task", TASKS)
@pytest.mark.parametrize("teacher", SELF_CONTAINED)
def test_every_teacher_runs_every_task_into_valid_rows(task, teacher):
    env = _env(task)
    result = run_session(env, REG.teacher(teacher).build(), seed=1, task_name=task, session_id=f"{teacher}-{task}", participant_id="p")
    rows = result.rows
    validate(rows, source=f"{teacher}/{task}", known_tasks=TASKS)
    out = result.outcome
    assert out["outcome"] in ("Done", "Time")
    assert out["steps"] == len(rows)
    assert out["demo_steps"] == int((rows["label"] == "demonstration").sum()) <= 150
    assert out["feedback"] == int((rows["label"] == "feedback").sum()) <= 75
    assert 0.0 <= out["greedy_success"] <= 1.0


def test_features_online_equal_features_from_the_rows():
    env = _env("reach_obstacle")
    persona = REG.teacher("persona").build(participant_seed=5)

    class Both(Spy):
        def decide(self, ctx):
            self.seen.append(ctx)
            return persona.decide(ctx)

        def reset(self, ctx):
            super().reset(ctx)
            persona.reset(ctx)

    spy = Both()
    rows = run_session(env, spy, seed=2).rows
    decided = rows.index[decision_points(rows)]
    online = np.array([c.features for c in spy.seen])
    assert len(online) == len(decided) > 50
    np.testing.assert_array_equal(online, compute_features(rows.loc[decided]))


def test_same_seed_same_session_and_different_seed_differs():
    env = _env("sequential")
    a = run_session(env, REG.teacher("persona").build(participant_seed=3), seed=11).rows
    b = run_session(env, REG.teacher("persona").build(participant_seed=3), seed=11).rows
    c = run_session(env, REG.teacher("persona").build(participant_seed=3), seed=12).rows
    assert a.equals(b)
    assert not a.equals(c)


def test_pybullet_and_kinematic_sessions_agree():
    teacher = REG.teacher("persona")
    a = run_session(_env("reach", "pybullet"), teacher.build(participant_seed=1), seed=4).rows
    b = run_session(_env("reach", "kinematic"), teacher.build(participant_seed=1), seed=4).rows
    assert a.equals(b)


def test_budgets_are_enforced_and_over_budget_answers_counted():
    config = SessionConfig(demo_budget=5, feedback_budget=3)
    always_demo = Spy(lambda ctx: Demonstration([0, 0, 0, 0]))
    out = run_session(_env(), always_demo, seed=0, config=config).outcome
    assert out["demo_steps"] == 5 and out["demonstrations"] == 2  # 4 + the 1 left
    assert out["ignored_over_budget"]["demonstration"] > 0
    always_good = Spy(lambda ctx: Feedback(+1))
    res = run_session(_env(), always_good, seed=0, config=config)
    assert res.outcome["feedback"] == 3
    assert res.outcome["ignored_over_budget"]["feedback"] == len(res.rows) - 3
    # the loop tells the teacher what is left
    assert [c.feedback_budget_left for c in always_good.seen[:4]] == [3, 2, 1, 0]


def test_feedback_judges_the_learners_action_and_reaches_the_learner():
    spy = Spy(lambda ctx: Feedback(-1) if ctx.session_step == 1 else None)
    res = run_session(_env(), spy, seed=0, config=SessionConfig(time_limit_s=5))
    first = spy.seen[0]
    row = res.rows.iloc[0]
    assert row["label"] == "feedback" and row["feedback_value"] == -1
    assert row["action"] == first.learner_action
    assert first.learner.feedback_delta(first.state_key)[first.learner_action] == -1


def test_goal_reached_by_a_demonstration_is_not_done():
    env = _env()
    expert = Spy(lambda ctx: Demonstration(ctx.env.expert_path(20)))
    res = run_session(env, expert, seed=0, config=SessionConfig(time_limit_s=60))
    assert res.outcome["outcome"] == "Time"
    assert res.outcome["episodes"] > 1  # every episode ends at the goal, by demonstration


def test_time_limit_ends_the_session():
    res = run_session(_env("sequential"), REG.teacher("none").build(), seed=0, config=SessionConfig(time_limit_s=30))
    assert res.outcome["outcome"] == "Time" and res.outcome["steps"] == 30
    assert res.outcome["attempts"] is None and res.outcome["time_to_completion"] is None


def test_oracle_teaches_clearly_better_than_no_teacher():
    """Over 20 seeded sessions per task: the oracle succeeds far more often and sooner."""
    from scipy.stats import fisher_exact, mannwhitneyu

    for task in TASKS:
        env = _env(task)
        oracle = [run_session(env, REG.teacher("oracle").build(), seed=s).outcome for s in range(20)]
        none = [run_session(env, REG.teacher("none").build(), seed=s).outcome for s in range(20)]
        o_done = sum(o["success"] for o in oracle)
        n_done = sum(o["success"] for o in none)
        assert o_done == 20, task
        if n_done < 20:
            assert fisher_exact([[o_done, 20 - o_done], [n_done, 20 - n_done]])[1] < 0.01, task
        o_t = [o["session_time"] for o in oracle]
        n_t = [o["session_time"] for o in none]
        assert mannwhitneyu(o_t, n_t, alternative="less").pvalue < 0.001, task
