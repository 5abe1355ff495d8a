"""A leaderboard that measures something: cross-fitting, per-task content, decision-point fits,
the staged rule, fallback demonstrations, the human ceiling and rank confidence."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from hirlbench.data.catalog import open_dataset
from hirlbench.data.structure import decision_points
from hirlbench.fit.deploy import ContentPolicy, content_policies
from hirlbench.fit.evaluate import fit_and_score, fold_splits, participant_folds
from hirlbench.plugin.manager import get_registry
from hirlbench_metrics.realism import (
    KS_COMPONENTS,
    _ks_components,
    _Side,
    human_ceiling,
    rank_confidence,
    realism_score,
)

REG = get_registry()


@pytest.fixture(scope="module")
def data():
    return open_dataset()


def test_folds_cover_every_participant_once_and_hold_every_task(data):
    folds = participant_folds(data.frame, 5, seed=0)
    everyone = sorted(data.frame["participant_id"].unique())
    assert sorted(p for f in folds for p in f) == everyone
    assert all(len(f) == 6 for f in folds)
    for held in folds:
        tasks = set(data.frame.loc[data.frame["participant_id"].isin(held), "task"])
        assert tasks == {"reach", "reach_obstacle", "sequential"}


def test_cross_fitting_never_tests_a_model_on_a_participant_it_was_fitted_on(data):
    frame = data.frame
    who = frame["participant_id"].to_numpy()
    splits = fold_splits(frame, "decision", seed=0, folds=5)
    record, models, *_ = fit_and_score(REG.teacher("logistic"), data, "decision", 0, folds=5)
    assert len(models) == 5 and record["folds"] == 5
    tested = []
    for (train, test), held in zip(splits, record["fold_participants"]):
        assert set(who[train]).isdisjoint(who[test])
        assert sorted(set(who[test])) == held
        tested.extend(held)
    assert sorted(tested) == sorted(set(who))  # out-of-fold: every participant scored once
    assert record["n_test"] == int(decision_points(frame).sum())
    assert len(record["fold_macro_f1"]) == 5


class Counting:
    """A classifier that remembers how many rows it was fitted on."""

    def __init__(self, random_state=None):
        self.random_state = random_state

    def fit(self, X, y):
        self.n_rows_ = len(y)
        return self

    def predict(self, X):
        return np.zeros(len(X), dtype=int)


def test_deployed_models_are_fitted_on_decision_points_only(data):
    """The decision protocol fits each fold's model on its training participants' decision points."""
    from hirlbench.plugin.registry import TeacherSpec

    spec = TeacherSpec(name="counting", factory=Counting, family="learned", description="counts rows")
    record, models, *_ = fit_and_score(spec, data, "decision", 0, folds=5)
    frame = data.frame
    keep = decision_points(frame)
    assert keep.sum() < len(frame)
    for model, held in zip(models, record["fold_participants"]):
        assert model.n_rows_ == int((keep & ~frame["participant_id"].isin(held).to_numpy()).sum())
    _, all_rows, *_ = fit_and_score(spec, data, "grouped", 0, folds=5)
    assert all_rows[0].n_rows_ > models[0].n_rows_


def test_run_deploys_fold_k_models_only_in_fold_k_sessions(tmp_path):
    from hirlbench.run.execute import RunConfig, run_benchmark
    from hirlbench.report.leaderboard import load_records

    config = RunConfig(teachers=["logistic", "none"], tasks=["reach"], sessions=10, backend="kinematic",
                       out=tmp_path / "run", folds=5)
    run_benchmark(config, leaderboard=False)
    records = load_records(tmp_path / "run")
    sessions = [r for r in records if r["kind"] == "session"]
    assert {(r["seeds"]["session_index"] % 5) == r["fold"]["index"] for r in sessions} == {True}
    human = next(r for r in records if r["kind"] == "human")
    assert len(human["sessions"]) == 30  # every participant of the task is the reference
    predictive = next(r for r in records if r["kind"] == "predictive")
    assert predictive["protocol"] == "decision" and len(predictive["fold_participants"]) == 5


def test_a_state_two_tasks_share_answers_from_its_own_task_only():
    rows = pd.DataFrame({
        "participant_id": "P1", "session_id": ["a"] * 4 + ["b"] * 4,
        "task": ["reach"] * 4 + ["reach_obstacle"] * 4,
        "episode": 1, "step": [1, 2, 3, 4] * 2,
        "state_key": ["0,0,0", "0,0,0", "1,0,0", "2,0,0"] * 2,
        "action": [0, 1, 1, 1, 0, 4, 4, 4],
        "label": ["feedback", "demonstration", "demonstration", "none", "feedback", "demonstration", "demonstration", "none"],
        "feedback_value": pd.array([1, None, None, None, -1, None, None, None], dtype="Int64"),
        "demo_id": pd.array([None, "a-d1", "a-d1", None, None, "b-d1", "b-d1", None], dtype="string"),
    })
    policies = content_policies(rows)
    assert policies["reach"].feedback(None, "0,0,0", 0) == (1, "state_action")
    assert policies["reach_obstacle"].feedback(None, "0,0,0", 0) == (-1, "state_action")
    assert policies["reach"].demos_by_state["0,0,0"] == [(1, 1)]
    assert policies["reach_obstacle"].demos_by_state["0,0,0"] == [(4, 4)]


def test_fallback_demonstrations_come_from_the_most_similar_recorded_state_not_an_expert():
    policy = ContentPolicy(
        feedback_by_state_action={}, feedback_by_state={},
        demos_by_state={"0,0,0|0": [(2, 3)], "5,5,5|0": [(1,)], "0,0,1|1": [(4,)]},
        demo_length_mean=3.0, demo_length_sd=0.0, demo_action_share=(0, 0, 0, 0, 0, 1.0),
    )

    class NoExpert:
        def expert_path(self, n):  # pragma: no cover - must not be called
            raise AssertionError("the fallback must not use the expert")

        expert_action = expert_path

    rng = np.random.default_rng(0)
    actions, source = policy.demonstration(NoExpert(), "1,0,0|0", rng, budget_left=10)
    assert source == "similar_state" and actions == [2, 3, 2]  # nearest same-target start, repeated to length 3
    actions, source = policy.demonstration(NoExpert(), "not-a-cell", rng, budget_left=10)
    assert source == "random" and actions == [5, 5, 5]


#: the layered teachers whose rule is tuned on inner folds (version 3): argmax(P * w) with tuned w
TUNED_LAYERED = {"layered_rf", "personal_layered_rf", "layered_xgboost"}


def test_layered_teachers_default_to_the_papers_staged_rule_unless_their_rule_is_tuned():
    for spec in REG.items("teachers"):
        if spec.family == "learned" and "layered" in spec.name and spec.plugin == "hirlbench_teachers":
            tuned = spec.name in TUNED_LAYERED
            assert spec.params["decision"] == ("argmax" if tuned else "staged"), spec.name
            assert spec.params.get("tune_decision", False) == tuned, spec.name
            assert spec.version >= 3
    assert REG.teacher("paper_layered_rf").build(n_estimators=3).decision == "staged"
    model = REG.teacher("layered_rf").build(n_estimators=3)
    assert (model.decision, model.tune_decision, model.calibration) == ("argmax", True, "multinomial")


def test_staged_rule_intervenes_where_the_composed_argmax_does_not():
    from hirlbench_teachers.models import layered_rf

    rng = np.random.default_rng(0)
    X = rng.normal(size=(600, 6))
    y = np.where(X[:, 0] + rng.normal(0, 0.8, 600) > 0.6, np.where(rng.random(600) < 0.5, 1, 2), 0)
    plain = {"calibration": None, "tune_decision": False}  # the rules themselves, not tuned
    staged = layered_rf(n_estimators=20, min_samples_leaf=5, decision="staged", random_state=0, **plain).fit(X, y)
    argmax = layered_rf(n_estimators=20, min_samples_leaf=5, decision="argmax", random_state=0, **plain).fit(X, y)
    p = staged.predict_proba(X)
    p1 = 1 - p[:, 0]
    both = (p1 >= 0.5) & (p[:, 0] > np.maximum(p[:, 1], p[:, 2]))
    assert both.any()  # e.g. p1 0.6 split 0.3/0.3: staged intervenes, argmax says none
    assert (staged.predict(X[both]) != 0).all() and (argmax.predict(X[both]) == 0).all()


def _session(count_fb, gaps=(), pos=0, done=True, ttc=100.0, attempts=2, demos=1, progress=(0.5,)):
    return {
        "metrics": {"outcome": "Done" if done else "Time", "success": done, "time_to_completion": ttc if done else None,
                    "attempts": attempts if done else None, "feedback": count_fb, "feedback_positive": pos,
                    "demonstrations": demos},
        "trace": {"demonstrations": demos, "feedback": count_fb, "demo_progress": list(progress)[:demos],
                  "feedback_progress": [0.1 * (i + 1) for i in range(count_fb)], "feedback_gaps": list(gaps)},
    }


def test_ceiling_equals_realism_computed_by_hand_on_a_tiny_example():
    human = [_session(1, pos=1), _session(2, gaps=[3.0], pos=1, ttc=120.0), _session(3, gaps=[1.0, 2.0], pos=2, attempts=3),
             _session(0, done=False, demos=2, progress=(0.2, 0.9))]
    got = human_ceiling(human, n_sim=8, n_splits=3, seed=11)
    rng = np.random.default_rng(11)
    scale = math.sqrt((1 / 8 + 1 / 4) / (1 / 2 + 1 / 2))
    by_hand = []
    for _ in range(3):
        perm = rng.permutation(4)
        ks = _ks_components(_Side([human[i] for i in perm[:2]]), _Side([human[i] for i in perm[2:]]))
        defined = [min(1.0, ks[k] * scale) for k in KS_COMPONENTS if not math.isnan(ks[k])]
        by_hand.append(1 - sum(defined) / len(defined))
    assert got["estimate"] == pytest.approx(np.mean(by_hand))
    assert got["low"] <= got["estimate"] <= got["high"]
    assert got["n_human"] == 4 and got["n_sim"] == 8


def test_rank_confidence_is_certain_for_a_copy_of_the_humans_and_split_for_twins():
    human = [_session(k % 4, gaps=[1.0 + k % 3] * max(k % 4 - 1, 0), pos=k % 3, ttc=90.0 + 10 * k) for k in range(12)]
    far = [_session(20, gaps=[0.1] * 19, pos=0, ttc=5.0, attempts=1) for _ in range(12)]
    ranks = rank_confidence([human, far, list(human)], human, n_resamples=50, seed=0)
    assert [r["rank"] for r in ranks] == [1, 3, 2]
    assert ranks[1]["rank_low"] == ranks[1]["rank_high"] == 3 and ranks[1]["p_rank"] == 1.0
    assert ranks[0]["rank_low"] == 1 and ranks[0]["rank_high"] == 2  # twins cannot be told apart
    assert realism_score(human, human) == 1.0
