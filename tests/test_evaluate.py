"""Predictive protocols, scores and `hirlbench evaluate`."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from predictive_data import make_frame
from typer.testing import CliRunner

from hirlbench.cli import app
from hirlbench.data.catalog import Dataset
from hirlbench.data.features import compute_features
from hirlbench.fit.evaluate import (
    EvaluationError,
    decision_points,
    evaluate_teacher,
    fit_teacher_model,
    grouped_participants,
    label_codes,
    resolve_params,
    split,
)
from hirlbench.plugin.manager import get_registry

FAST = {"n_estimators": 10}


@pytest.fixture(scope="module")
def frame():
    return make_frame(n_participants=10, sessions_per_participant=2, episodes_per_session=4, seed=1)


@pytest.fixture(scope="module")
def dataset_file(tmp_path_factory, frame):
    from hirlbench.data.io import write_table

    path = tmp_path_factory.mktemp("data") / "synth.parquet"
    write_table(frame, path)
    return path


def test_grouped_split_holds_out_a_fifth_of_the_participants(frame):
    train, test = split(frame, "grouped", seed=0)
    train_p = set(frame["participant_id"].iloc[train])
    test_p = set(frame["participant_id"].iloc[test])
    assert not train_p & test_p
    assert len(test_p) == 2 and len(train_p) == 8
    assert len(train) + len(test) == len(frame)
    assert (sorted(train_p), sorted(test_p)) == grouped_participants(frame, seed=0)


def test_grouped_split_depends_on_the_seed_only(frame):
    assert grouped_participants(frame, 3) == grouped_participants(frame, 3)
    assert len({tuple(grouped_participants(frame, s)[1]) for s in range(6)}) > 1


def test_paper_split_is_a_stratified_fifth_of_the_rows(frame):
    train, test = split(frame, "paper", seed=0)
    assert len(test) == pytest.approx(0.2 * len(frame), abs=1)
    assert not set(train) & set(test)
    y = label_codes(frame)
    for code in range(3):
        assert np.sum(y[test] == code) == pytest.approx(0.2 * np.sum(y == code), abs=1)


def hand_frame() -> pd.DataFrame:
    """One session, two episodes; demo d1 spans 3 rows, d2 2 rows, d3 restarts an episode."""
    labels = ["none", "demonstration", "demonstration", "demonstration", "feedback", "demonstration", "demonstration",
              "demonstration", "none"]
    demo = [None, "d1", "d1", "d1", None, "d2", "d2", "d3", None]
    episode = [1, 1, 1, 1, 1, 1, 1, 2, 2]
    step = [1, 2, 3, 4, 5, 6, 7, 1, 2]
    return pd.DataFrame(
        {"participant_id": "P1", "session_id": "S1", "episode": episode, "step": step, "label": labels, "demo_id": demo}
    )


def test_decision_points_drop_exactly_the_continuation_rows():
    frame = hand_frame()
    assert decision_points(frame).tolist() == [True, True, False, False, True, True, False, True, True]
    shuffled = frame.sample(frac=1.0, random_state=0)
    assert decision_points(shuffled).tolist() == decision_points(frame)[shuffled.index.to_numpy()].tolist()


def test_decision_protocol_is_grouped_without_continuations(frame):
    keep = decision_points(frame)
    demos = frame["label"] == "demonstration"
    # the synthetic demonstrations never cross an episode: one decision row per demo_id
    assert (~keep).sum() == demos.sum() - frame.loc[demos, "demo_id"].nunique()
    train, test = split(frame, "decision", seed=0)
    g_train, g_test = split(frame, "grouped", seed=0)
    assert set(train) == set(g_train) & set(np.flatnonzero(keep))
    assert set(test) == set(g_test) & set(np.flatnonzero(keep))


def test_unknown_protocol_is_a_one_sentence_error(frame):
    with pytest.raises(EvaluationError, match="choose one of paper, grouped, decision"):
        split(frame, "loso", seed=0)


def test_evaluation_record_is_consistent(frame):
    spec = get_registry().teacher("layered_rf")
    data = Dataset(name="synth", path="", sha256="f" * 64, frame=frame)
    rec = evaluate_teacher(spec, data, "grouped", seed=0, params=FAST)
    cm = np.array(rec["confusion_matrix"])
    assert cm.shape == (3, 3) and cm.sum() == rec["n_test"]
    assert [rec["per_class"][c]["support"] for c in ("none", "demonstration", "feedback")] == cm.sum(axis=1).tolist()
    f1 = [rec["per_class"][c]["f1"] for c in ("none", "demonstration", "feedback")]
    assert rec["macro_f1"] == pytest.approx(np.mean(f1))
    recall = np.diag(cm) / np.maximum(cm.sum(axis=1), 1)
    assert rec["balanced_accuracy"] == pytest.approx(recall[cm.sum(axis=1) > 0].mean())
    assert rec["params"]["n_estimators"] == 10 and rec["params"]["random_state"] == 0
    assert set(rec["feature_importances"]) == {"stage1", "stage2"}
    assert set(rec["feature_importances"]["stage1"]) == {
        "demo_followed", "feedback_followed", "t_episode", "t_session", "distance_to_goal", "cum_reward"
    }
    assert (rec["dataset"], rec["dataset_sha256"], rec["teacher_version"]) == ("synth", "f" * 64, spec.version)
    assert rec["n_test"] == len(frame)  # cross-fitted: every row is scored out of fold once
    assert rec["folds"] == 5 and len(rec["fold_macro_f1"]) == 5
    assert rec["n_train"] < len(frame)
    json.dumps(rec)  # a record is plain JSON


def test_nll_and_brier_score_the_out_of_fold_probabilities(frame):
    from hirlbench.fit.evaluate import constant_rate_record, fit_and_score, fold_splits
    from hirlbench.fit.scores import brier, decision_nll, label_shares

    spec = get_registry().teacher("flat_rf")
    rec, models, *_ = fit_and_score(spec, frame, "decision", 0, params=FAST)
    X, y = compute_features(frame), label_codes(frame)
    splits = fold_splits(frame, "decision", 0)
    test = np.concatenate([te for _, te in splits])
    proba = np.concatenate([m.predict_proba(X[te]) for m, (_, te) in zip(models, splits)])
    assert rec["nll"] == round(decision_nll(proba, y[test]), 4) and rec["brier"] == round(brier(proba, y[test]), 4)
    assert rec["nodes"] == sum(t.tree_.node_count for t in models[0].estimator_.estimators_)
    base = constant_rate_record(frame, "decision", 0)
    shares = np.concatenate([np.tile(label_shares(y[tr]), (len(te), 1)) for tr, te in splits])
    assert base["nll"] == round(decision_nll(shares, y[test]), 4)
    assert base["teacher"] == "constant_rate" and base["n_test"] == rec["n_test"]


def test_same_seed_same_record(frame, monkeypatch):
    monkeypatch.setenv("HIRLBENCH_CACHE", "off")  # the second fit really fits (hirlbench.fit.cache)
    spec = get_registry().teacher("flat_rf")
    a = evaluate_teacher(spec, frame, "paper", seed=4, params=FAST)
    b = evaluate_teacher(spec, frame, "paper", seed=4, params=FAST)
    assert {k: v for k, v in a.items() if k != "fit_seconds"} == {k: v for k, v in b.items() if k != "fit_seconds"}


def test_fit_teacher_model_fits_the_whole_frame(frame):
    model = fit_teacher_model(get_registry().teacher("flat_rf"), frame, params=FAST, seed=2)
    assert model.n_features_in_ == 6 and model.get_params()["random_state"] == 2
    # bootstrap counts of the root node add up to the rows it was fitted on
    assert model.estimator_.estimators_[0].tree_.weighted_n_node_samples[0] == len(frame)
    assert model.predict_proba(compute_features(frame.head(2))).shape == (2, 3)


def test_params_are_checked_against_the_factory():
    reg = get_registry()
    with pytest.raises(EvaluationError, match="has no parameter 'n_trees'; its parameters are: n_estimators"):
        resolve_params(reg.teacher("flat_rf"), {"n_trees": 3})
    with pytest.raises(EvaluationError, match="scripted"):
        resolve_params(reg.teacher("oracle"), {})
    assert resolve_params(reg.teacher("logistic"), {"random_state": 9}, seed=1)["random_state"] == 9


runner = CliRunner()


def test_cli_evaluate_json_has_the_record_keys(dataset_file):
    result = runner.invoke(
        app,
        ["evaluate", "-t", "flat_rf", "-t", "logistic", "--protocol", "all", "--dataset", str(dataset_file), "--json"],
    )
    assert result.exit_code == 0, result.output
    records = json.loads(result.stdout)
    assert [(r["teacher"], r["protocol"]) for r in records] == [
        (t, p) for p in ("paper", "grouped", "decision") for t in ("flat_rf", "logistic", "constant_rate")
    ]
    for rec in records:
        assert {"teacher", "protocol", "macro_f1", "balanced_accuracy", "per_class", "confusion_matrix", "nll",
                "brier"} <= set(rec)
        assert set(rec["per_class"]) == {"none", "demonstration", "feedback"}
        if rec["teacher"] != "constant_rate":
            assert 0.0 <= rec["content_valence_agreement"] <= 1.0 and rec["content_valence"]["content"] == "model"
            moves = rec["content_demo_moves"]
            assert moves["demo_content"] == "lookup" and rec["content_demo_move_accuracy"] == moves["lookup"]
            assert moves["n"] > 0 and all(0.0 <= moves[k] <= 1.0 for k in ("model", "lookup", "optimal"))
            assert rec["params"].get("features", "paper") == "paper" and "features" not in rec["params"]


def test_cli_evaluate_features_history_is_the_features_param(dataset_file):
    result = runner.invoke(app, ["evaluate", "-t", "logistic", "--protocol", "decision", "--features", "history",
                                 "--folds", "2", "--dataset", str(dataset_file), "--json"])
    assert result.exit_code == 0, result.output
    rec = json.loads(result.stdout)[0]
    assert rec["params"]["features"] == "history"
    assert list(rec["feature_importances"])[-6:] == ["since_feedback", "since_demonstration", "recent_good", "stuck",
                                                     "in_demonstration", "move_good"]
    bad = runner.invoke(app, ["evaluate", "-t", "logistic", "--features", "gaze", "--dataset", str(dataset_file)])
    assert bad.exit_code == 2 and "gaze" in bad.output


def test_cli_evaluate_prints_table_one(dataset_file):
    result = runner.invoke(app, ["evaluate", "-t", "logistic", "--dataset", str(dataset_file)], env={"COLUMNS": "120"})
    assert result.exit_code == 0, result.output
    assert "Table I - protocol grouped" in result.stdout
    for word in ("Precision", "Recall", "F1", "logistic", "demonstration", "feedback", "macro-F1", "balanced accuracy"):
        assert word in result.stdout


def test_cli_unknown_teacher_is_one_line_and_exit_2(dataset_file):
    result = runner.invoke(app, ["evaluate", "-t", "layerd_rf", "--dataset", str(dataset_file)])
    assert result.exit_code == 2
    assert result.stderr.strip().count("\n") == 0
    assert "did you mean 'layered_rf'" in result.stderr


@pytest.mark.parametrize(
    "args, message",
    [
        (["-t", "oracle"], "only learned teachers"),
        (["-t", "flat_rf", "--protocol", "loso"], "'loso' is not one of 'paper', 'grouped', 'decision', 'all'"),
        (["-t", "flat_rf", "--params", "/nonexistent/p.json"], "does not exist"),
        ([], "name at least one --teacher"),
    ],
)
def test_cli_user_mistakes_are_one_sentence(dataset_file, args, message):
    result = runner.invoke(app, ["evaluate", *args, "--dataset", str(dataset_file)])
    assert result.exit_code == 2
    assert message in " ".join(result.stderr.replace("│", " ").split()) and "Traceback" not in result.output + result.stderr
