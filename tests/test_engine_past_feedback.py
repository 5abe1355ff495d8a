"""PastFeedback: feedback on an earlier step's move, applied to that step's state and action.

The engine keeps the last ``feedback_window`` steps of a teacher that declares one; the judged
step's row carries the feedback, the rows after it count it, the learner receives it on that
step's (state, action), the budget is charged, and the rows still validate as schema v1.
"""

from __future__ import annotations

import numpy as np
import pytest

import hirlbench.sim.session as session_mod
from hirlbench import Demonstration, Feedback
from hirlbench.data.validate import validate
from hirlbench.sim.teaching import InvalidDecision
from hirlbench.run.records import session_trace
from hirlbench.sim.session import SessionConfig, run_session
from hirlbench.sim.teaching import PastFeedback
from hirlbench_panda.envs import GridEnv


def _valid(rows) -> None:
    validate(rows, source="rows")  # raises DatasetError naming the rule a row breaks


class Lagging:
    """Judges the move made ``lag`` steps ago (good when it was on a shortest path), every ``every`` steps."""

    feedback_window = 4

    def __init__(self, lag: int = 2, every: int = 3, demo_at: int | None = None) -> None:
        self.lag, self.every, self.demo_at = lag, every, demo_at
        self.given: list[tuple[int, int]] = []  # (decided at, judged step)

    def reset(self, session_context) -> None:
        self.optimal: dict[int, bool] = {}

    def decide(self, sc):
        self.optimal[sc.session_step] = sc.learner_action in sc.env.optimal_actions()
        if self.demo_at is not None and sc.session_step == self.demo_at:
            return Demonstration([sc.env.expert_action()])
        k = sc.session_step - self.lag
        if sc.session_step % self.every == 0 and k >= 1 and k != self.demo_at:
            self.given.append((sc.session_step, k))
            return PastFeedback(1 if self.optimal[k] else -1, k)
        return None


def _spy(monkeypatch) -> list[tuple[int, int, int]]:
    """Record every (state number, action, value) the learner receives as feedback."""
    calls: list[tuple[int, int, int]] = []
    real = session_mod.run_engine

    def run_engine(eng):
        inner = eng.learner.receive_feedback

        def receive_feedback(idx, s, a, values):
            calls.extend(zip(np.asarray(s).tolist(), np.asarray(a).tolist(), np.asarray(values).tolist()))
            inner(idx, s, a, values)

        eng.learner.receive_feedback = receive_feedback
        return real(eng)

    monkeypatch.setattr(session_mod, "run_engine", run_engine)
    return calls


def test_past_feedback_lands_on_the_judged_row_and_the_learner_gets_that_steps_state_and_action(monkeypatch):
    calls = _spy(monkeypatch)
    teacher = Lagging(lag=2, every=3, demo_at=5)
    env = GridEnv("reach")
    res = run_session(env, teacher, 7, SessionConfig(time_limit_s=12.0, feedback_budget=20), task_name="reach", session_id="s1", participant_id="p1")
    rows = res.rows
    _valid(rows)  # schema v1: counts grow by one after each feedback row, budgets kept
    fb = rows[rows["label"] == "feedback"]
    judged = [k for _, k in teacher.given]
    assert judged and len(fb) == len(judged) == res.outcome["feedback"]
    session_step = np.arange(1, len(rows) + 1)
    assert list(session_step[rows["label"].to_numpy() == "feedback"]) == judged
    for k in judged:  # the learner got that step's (state, action) with the value given
        row = rows.iloc[k - 1]
        assert int(row.feedback_value) == (1 if teacher.optimal[k] else -1)
    assert [(a, v) for _, a, v in calls] == [(int(rows.iloc[k - 1].action), int(rows.iloc[k - 1].feedback_value))
                                             for k in judged]
    # cum_feedback counts the feedback rows before each row
    before = np.concatenate([[0], np.cumsum(rows["label"].to_numpy() == "feedback")[:-1]])
    assert (rows["cum_feedback"].to_numpy() == before).all()
    assert res.outcome["feedback_positive"] == int((fb["feedback_value"] > 0).sum())
    assert res.trace["feedback_progress"] == session_trace(rows)["feedback_progress"]
    assert res.trace["feedback_gaps"] == session_trace(rows)["feedback_gaps"]


def test_past_feedback_state_is_the_judged_steps_state(monkeypatch):
    calls = _spy(monkeypatch)
    teacher = Lagging(lag=1, every=2)
    env = GridEnv("reach")
    res = run_session(env, teacher, 3, SessionConfig(time_limit_s=8.0), task_name="reach", session_id="s1", participant_id="p1")
    keys = res.rows["state_key"].tolist()
    judged = [k for _, k in teacher.given]
    # SingleEnvBatch numbers states in the order it first sees them: the keys the spy saw, by number
    numbered = list(dict.fromkeys(keys))
    assert [numbered[s] for s, _, _ in calls] == [keys[k - 1] for k in judged]


def test_out_of_order_past_feedback_gives_a_trace_sorted_by_time():
    class Mixed(Lagging):
        def decide(self, sc):
            if sc.session_step == 6:
                return Feedback(1)  # step 6 judged now
            if sc.session_step == 7:
                return PastFeedback(-1, 4)  # then step 4, earlier
            return None

    res = run_session(GridEnv("reach"), Mixed(), 1, SessionConfig(time_limit_s=20.0), task_name="reach", session_id="s1", participant_id="p1")
    _valid(res.rows)
    assert res.trace["feedback_progress"] == session_trace(res.rows)["feedback_progress"]
    assert res.trace["feedback_gaps"] == session_trace(res.rows)["feedback_gaps"]
    assert list(res.rows["label"].iloc[[3, 5]]) == ["feedback", "feedback"]


def test_past_feedback_over_budget_is_ignored_and_counted():
    res = run_session(GridEnv("reach"), Lagging(lag=1, every=1), 2, SessionConfig(time_limit_s=6.0, feedback_budget=3),
                      task_name="reach", session_id="s1", participant_id="p1")
    assert res.outcome["feedback"] == 3 and res.outcome["ignored_over_budget"]["feedback"] > 0
    _valid(res.rows)


@pytest.mark.parametrize("answer, match", [
    (lambda sc: PastFeedback(1, sc.session_step), "allows steps"),  # the step being decided is not past
    (lambda sc: PastFeedback(1, sc.session_step - 5), "allows steps"),  # beyond the window of 4
    (lambda sc: PastFeedback(1, 5), "already carries a label"),  # step 5 was judged at once
])
def test_past_feedback_outside_the_window_or_on_a_labelled_row_is_refused(answer, match):
    class Bad(Lagging):
        def decide(self, sc):
            if sc.session_step == 5:
                return Feedback(1)
            return answer(sc) if sc.session_step == 7 else None

    with pytest.raises(InvalidDecision, match=match):
        run_session(GridEnv("reach"), Bad(), 0, SessionConfig(time_limit_s=20.0), task_name="reach", session_id="s1", participant_id="p1")


def test_a_teacher_without_a_feedback_window_cannot_judge_past_steps():
    class NoWindow:
        def reset(self, ctx):
            pass

        def decide(self, sc):
            return PastFeedback(1, 1) if sc.session_step == 3 else None

    with pytest.raises(InvalidDecision, match="feedback_window"):
        run_session(GridEnv("reach"), NoWindow(), 0, SessionConfig(time_limit_s=3.0), task_name="reach", session_id="s1", participant_id="p1")


def test_past_feedback_checks_its_own_fields():
    with pytest.raises(ValueError):
        PastFeedback(2, 3)
    with pytest.raises(ValueError):
        PastFeedback(1, 0)
