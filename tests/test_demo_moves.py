"""The learned demonstration-move model: fitted on the training folds' demonstrations, deployed
open loop from the start state, scored against held-out people's demonstrated moves."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from hirlbench.fit.deploy import (
    ContentPolicy, DeployedTeacher, LearnedPlan, content_policies, demo_move_accuracy, optimal_tables,
)
from hirlbench.fit.compile import FittedPredictor
from hirlbench.fit.evaluate import fit_teacher_model, participant_folds
from hirlbench.plugin.manager import get_registry
from hirlbench.sim.session import SessionConfig
from hirlbench.sim.session import run_sessions as run_sessions_vectorised
from test_history_features import reach

REG = get_registry()
__all__ = ["reach"]  # the fixture, shared with the history tests


def test_the_model_walks_the_recorded_transitions_from_the_start_state(reach):
    policy = content_policies(reach)["reach"]
    start = next(iter(policy.demos_by_state))
    moves, complete = policy.model_moves(start, 6)
    assert 1 <= len(moves) <= 6 and complete == (len(moves) == 6)
    good = optimal_tables(["reach"])["reach"]
    state = start
    for move in moves[:-1]:  # every move but the last leads to a state the task knows
        state = policy.next_state(state, move)
        assert state in good
    # a recorded transition first; else the neighbouring cell in the move's direction (+x here)
    assert policy.next_state("0,0,0", 0) == policy.transitions.get(("0,0,0", 0), "1,0,0")
    assert policy.next_state("not a cell", 0) is None
    assert moves[0] in good[start]  # people demonstrate along a shortest path: so does the model


def test_demo_move_accuracy_compares_the_options_on_held_out_people(reach):
    out = demo_move_accuracy(reach, participant_folds(reach, 3, 0))
    assert out["n"] == int((reach["label"] == "demonstration").sum()) > 20
    assert all(0.0 <= out[k] <= 1.0 for k in ("model", "lookup", "optimal"))
    # the recorded-state lookup replays other people's demonstrations from the same cell: the learned
    # model, which follows shortest paths as they do, matches held-out moves more often
    assert out["model"] > out["lookup"]


def test_a_deployed_teacher_with_demo_content_model_demonstrates_the_models_moves(reach):
    model = fit_teacher_model(REG.teacher("logistic"), reach, params={"demo_content": "model"}, seed=0)
    predictor = FittedPredictor(model)
    assert predictor.demo_content == "model"
    policy = ContentPolicy.from_frame(reach, optimal_tables(["reach"])["reach"])
    out = run_sessions_vectorised("reach", LearnedPlan(predictor, policy, "sample"), range(8),
                                  SessionConfig(time_limit_s=120), record_rows=True)
    sources = sum((Counter(o["content_sources"]) for o in out), start=Counter())
    assert sources["demo_model"] + sources["demo_model_cut"] > 0
    assert not any(k in sources for k in ("demo_replay", "demo_similar_state", "demo_random"))
    for o in out:
        rows = o["rows"].reset_index(drop=True)
        demo = rows[rows["label"] == "demonstration"]
        for _, moves in demo.groupby("demo_id"):
            said, _ = policy.model_moves(str(moves["state_key"].iloc[0]), len(moves))
            assert moves["action"].tolist() == said[: len(moves)]  # cut only by the episode's end


def test_the_default_is_the_recorded_state_lookup_and_a_bad_option_is_refused(reach):
    assert REG.teacher("layered_rf").build().demo_content == "lookup"
    policy = ContentPolicy.from_frame(reach)
    with pytest.raises(ValueError, match="demo_content must be one of"):
        DeployedTeacher(type("P", (), {"demo_content": "expert", "predict_proba": None})(), policy)
    model = REG.teacher("logistic").build(demo_content="expert")
    X = np.zeros((6, 6))
    with pytest.raises(ValueError, match="demo_content must be 'lookup' or 'model', got 'expert'"):
        model.fit(X, np.array([0, 1, 2, 0, 1, 2]))
