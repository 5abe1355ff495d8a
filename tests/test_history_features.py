"""The history feature set: one running state (SessionHistory) online and offline, equal features."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from hirlbench.data.catalog import open_dataset
from hirlbench.data.features import FEATURE_SETS, HISTORY_FEATURES, FEATURES, compute_features, history_columns
from hirlbench.data.structure import decision_points
from hirlbench.fit.deploy import ContentPolicy, DeployedTeacher, LearnedPlan, optimal_tables
from hirlbench.fit.evaluate import fit_teacher_model
from hirlbench.fit.compile import FittedPredictor
from hirlbench.plugin.manager import get_registry
from hirlbench.sim.session import SessionConfig, run_session
from hirlbench.sim.session import run_sessions as run_sessions_vectorised

REG = get_registry()
GOOD = FEATURE_SETS["history"].index("move_good")


@pytest.fixture(scope="module")
def reach():
    frame = open_dataset().frame
    frame = frame[frame["task"] == "reach"]
    keep = sorted(frame["participant_id"].unique())[:12]
    return frame[frame["participant_id"].isin(keep)].reset_index(drop=True)


@pytest.fixture(scope="module")
def predictor(reach):
    model = fit_teacher_model(REG.teacher("logistic"), reach, params={"features": "history"}, seed=0)
    assert model.features == "history" and model.n_features_in_ == len(FEATURE_SETS["history"])
    return FittedPredictor(model)


class Spy:
    """A predictor that keeps every feature row it is asked about."""

    def __init__(self, inner):
        self.inner, self.seen = inner, []
        self.features, self.content = inner.features, "model"

    def predict_proba(self, X):
        self.seen.append(np.array(X, copy=True))
        return self.inner.predict_proba(X)


class OneByOne:
    """A deployed teacher without ``decide_batch``: the engine asks ``decide`` per session."""

    def __init__(self, teacher):
        self.teacher = teacher

    def reset(self, ctx):
        self.teacher.reset(ctx)

    def decide(self, ctx):
        return self.teacher.decide(ctx)


def _check_online_equals_offline(online: list[np.ndarray], sessions: list[pd.DataFrame]) -> None:
    """``online[i]``: the rows the teacher computed in session ``i`` (the engine's ``sessions[i]``)."""
    offline, demo = [], []
    for rows in sessions:
        rows = rows.reset_index(drop=True)
        decided = decision_points(rows)
        offline.append(compute_features(rows.assign(task="reach"), "history", optimal_tables(["reach"]))[decided])
        demo.append((rows.loc[decided, "label"] == "demonstration").to_numpy())
    online, offline, demo = np.concatenate(online), np.concatenate(offline), np.concatenate(demo)
    labels = pd.concat(sessions)["label"]
    assert online.shape == offline.shape and len(online) > 50
    assert demo.any() and (labels == "feedback").any()  # the history had something to keep
    # every feature at every decision point; move goodness where the learner's move is recorded (on a
    # demonstration row the dataset has the demonstrated move, online the teacher sees the learner's)
    other = [i for i in range(offline.shape[1]) if i != GOOD]
    np.testing.assert_array_equal(online[:, other], offline[:, other])
    np.testing.assert_array_equal(online[~demo, GOOD], offline[~demo, GOOD])
    assert online[:, len(FEATURES) + HISTORY_FEATURES.index("in_demonstration")].any()


def test_history_features_online_equal_the_offline_function_batched(reach, predictor):
    spy = Spy(predictor)
    policy = ContentPolicy.from_frame(reach, optimal_tables(["reach"])["reach"])
    config = SessionConfig(time_limit_s=120)
    out = run_sessions_vectorised("reach", LearnedPlan(spy, policy, "sample"), range(12), config, record_rows=True)
    # one model call per step for the sessions deciding then: split the calls back by session
    rows = [o["rows"] for o in out]
    calls = iter(spy.seen)
    per_session = [[] for _ in rows]
    deciding = [set(r.loc[decision_points(r), "t_session"]) for r in rows]
    for t in sorted(set().union(*deciding)):
        X = next(calls)
        who = [i for i, d in enumerate(deciding) if t in d]
        assert len(X) == len(who)
        for w, i in enumerate(who):
            per_session[i].append(X[w])
    _check_online_equals_offline([np.array(seen) for seen in per_session], rows)


def test_history_features_online_equal_the_offline_function_one_by_one(reach, predictor):
    spy = Spy(predictor)
    policy = ContentPolicy.from_frame(reach, optimal_tables(["reach"])["reach"])
    env = REG.task("reach").make(backend="kinematic")
    online, sessions = [], []
    for seed in range(8):
        spy.seen = []
        teacher = OneByOne(DeployedTeacher(spy, policy, "sample"))
        sessions.append(run_session(env, teacher, seed=seed, config=SessionConfig(time_limit_s=120), task_name="reach").rows)
        online.append(np.concatenate(spy.seen))
    _check_online_equals_offline(online, sessions)


def test_a_recorded_session_replayed_gives_the_offline_features(reach, predictor):
    from hirlbench.sim.teaching import RecordedSession

    session = reach[reach["session_id"] == reach["session_id"].iloc[0]].drop(columns="task")
    spy = Spy(predictor)
    teacher = DeployedTeacher(spy, ContentPolicy.from_frame(reach), "sample")
    recorded = RecordedSession("reach", optimal_tables(["reach"])["reach"], 150, 75)
    teacher.decision_distribution(session, recorded)
    np.testing.assert_array_equal(spy.seen[0], compute_features(session.assign(task="reach"), "history",
                                                                optimal_tables(["reach"])))


def test_history_definitions_on_a_hand_made_session():
    rows = pd.DataFrame({
        "session_id": "s", "task": "t", "episode": [1, 1, 1, 1, 1, 1, 2],
        "step": [1, 2, 3, 4, 5, 6, 1], "t_session": [0.0, 1, 2, 3, 4, 5, 6],
        "state_key": ["a", "a", "a", "b", "c", "c", "a"], "action": [0, 1, 0, 0, 1, 1, 0],
        "label": ["none", "feedback", "demonstration", "demonstration", "none", "none", "none"],
    })
    optimal = {"t": {"a": frozenset({0}), "b": frozenset({0}), "c": frozenset({0})}}
    h = pd.DataFrame(history_columns(rows, optimal))
    assert h["since_feedback"].tolist() == [0, 1, 1, 2, 3, 4, 5]  # since the start, then since row 1
    assert h["since_demonstration"].tolist() == [0, 1, 2, 1, 1, 2, 3]  # since the start, then the last demonstrated move
    assert h["recent_good"].tolist() == [0, 1, 1, 1, 1, 1, 1]  # the learner's moves only (rows 1, 2, 5, 6)
    assert h["stuck"].tolist() == [0, 0, 1, 0, 0, 1, 0]  # bad learner moves since a good one / a demonstration
    assert h["in_demonstration"].tolist() == [0, 0, 0, 1, 1, 0, 0]
    # the learner's move on rows it played; on a demonstration row its previous move's (row 2: bad)
    assert h["move_good"].tolist() == [1, 0, 0, 0, 0, 0, 1]


def test_an_unknown_feature_set_is_refused(reach):
    with pytest.raises(ValueError, match="features must be one of paper, history, got 'gaze'"):
        compute_features(reach, "gaze")
    model = REG.teacher("logistic").build(features="history")
    with pytest.raises(ValueError, match="means 12 columns"):
        model.fit(compute_features(reach), np.zeros(len(reach), dtype=int))
