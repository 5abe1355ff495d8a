"""`hirlbench tune`: Optuna studies that resume, and params files that evaluate reads."""

from __future__ import annotations

import json

import numpy as np
import pytest
from predictive_data import make_frame
from typer.testing import CliRunner

from hirlbench.cli import app
from hirlbench.data.catalog import Dataset
from hirlbench.fit.evaluate import split
from hirlbench.plugin.manager import get_registry
from hirlbench.errors import ParamsError
from hirlbench.fit.tune import TuneError, get_objective, macro_f1_objective, tune
from hirlbench.plugin.params import read_params_file

runner = CliRunner()


@pytest.fixture(scope="module")
def frame():
    return make_frame(n_participants=6, sessions_per_participant=1, episodes_per_session=5, seed=2)


@pytest.fixture(scope="module")
def dataset(frame):
    return Dataset(name="synth", path="", sha256="a" * 64, frame=frame)


@pytest.fixture(scope="module")
def dataset_file(tmp_path_factory, frame):
    from hirlbench.data.io import write_table

    path = tmp_path_factory.mktemp("data") / "synth.parquet"
    write_table(frame, path)
    return path


def test_trial_count_is_the_total_and_a_rerun_resumes(dataset, tmp_path):
    spec = get_registry().teacher("logistic")
    seen = []
    first = tune(spec, dataset, 3, out_dir=tmp_path, seed=0, on_trial=lambda done, total: seen.append((done, total)))
    assert (first["n_trials"], first["n_trials_this_run"]) == (3, 3)
    assert seen[0] == (0, 3) and seen[-1] == (3, 3)
    assert (tmp_path / "optuna-journal.log").is_file()

    again = tune(spec, dataset, 3, out_dir=tmp_path, seed=0)
    assert (again["n_trials"], again["n_trials_this_run"]) == (3, 0)
    assert again["best_value"] == first["best_value"]

    more = tune(spec, dataset, 4, out_dir=tmp_path, seed=0)
    assert (more["n_trials"], more["n_trials_this_run"]) == (4, 1)
    assert more["best_value"] >= first["best_value"]


def test_best_params_file_records_the_study(dataset, tmp_path):
    spec = get_registry().teacher("logistic")
    tune(spec, dataset, 2, out_dir=tmp_path, seed=5)
    saved = json.loads((tmp_path / "best-params-logistic.json").read_text())
    assert saved["teacher"] == "logistic" and saved["teacher_version"] == spec.version
    assert (saved["objective"], saved["protocol"], saved["seed"]) == ("macro_f1", "grouped", 5)
    assert saved["dataset_sha256"] == "a" * 64 and saved["study_name"].endswith("seed5-" + "a" * 12)
    assert saved["sampler"]["name"] == "TPESampler" and saved["sampler"]["seed"] == 5
    assert set(saved["params"]) == set(spec.params) and "random_state" not in saved["params"]
    assert 0.0 <= saved["best_value"] <= 1.0
    assert read_params_file(tmp_path / "best-params-logistic.json") == ("logistic", saved["params"])


def test_rdb_storage_works_too(dataset, tmp_path):
    url = f"sqlite:///{tmp_path / 'study.db'}"
    result = tune(get_registry().teacher("logistic"), dataset, 1, storage=url, out_dir=tmp_path, seed=0)
    assert result["storage"] == url and (tmp_path / "study.db").is_file()


def test_the_objective_never_sees_the_evaluation_test_participants(frame, dataset):
    spec = get_registry().teacher("logistic")
    params = {"C": 0.5}
    before = macro_f1_objective(spec, params, dataset, "grouped", 0)
    _, test = split(frame, "grouped", 0)
    scrambled = frame.copy()
    labels = scrambled["label"].to_numpy().copy()
    labels[test] = np.random.default_rng(0).permutation(labels[test])
    scrambled["label"] = labels
    after = macro_f1_objective(spec, params, Dataset("x", "", "b" * 64, scrambled), "grouped", 0)
    assert before == after


def test_unknown_objective_is_a_clear_error():
    assert get_objective("realism").direction == "maximize"
    with pytest.raises(TuneError, match="unknown objective 'f1'"):
        get_objective("f1")


def test_params_files_take_tune_output_or_a_plain_mapping(tmp_path):
    plain = tmp_path / "plain.json"
    plain.write_text('{"C": 2.0}')
    assert read_params_file(plain) == (None, {"C": 2.0})
    bad = tmp_path / "bad.json"
    bad.write_text("[1, 2]")
    with pytest.raises(ParamsError, match="must hold a JSON object"):
        read_params_file(bad)


def test_cli_tune_then_evaluate_with_the_best_params(dataset_file, tmp_path):
    out = tmp_path / "tune"
    result = runner.invoke(
        app, ["tune", "-t", "logistic", "--trials", "2", "--dataset", str(dataset_file), "--out", str(out), "--json"]
    )
    assert result.exit_code == 0, result.output
    best = json.loads(result.stdout)
    path = out / "best-params-logistic.json"
    assert best["path"] == str(path) and best["n_trials"] == 2

    result = runner.invoke(
        app, ["evaluate", "-t", "logistic", "--params", str(path), "--dataset", str(dataset_file), "--json"]
    )
    assert result.exit_code == 0, result.output
    (record,) = [r for r in json.loads(result.stdout) if r["teacher"] == "logistic"]  # besides constant_rate
    assert record["params"]["C"] == best["params"]["C"]
    assert record["params"]["class_weight"] == best["params"]["class_weight"]


def test_cli_tune_params_file_for_another_teacher_is_refused(dataset_file, tmp_path):
    path = tmp_path / "best-params-flat_rf.json"
    path.write_text(json.dumps({"teacher": "flat_rf", "params": {"n_estimators": 5}}))
    result = runner.invoke(app, ["evaluate", "-t", "logistic", "--params", str(path), "--dataset", str(dataset_file)])
    assert result.exit_code == 2 and "is for teacher 'flat_rf'" in result.stderr


def test_cli_tune_realism_deploys_candidates_and_writes_best_params(tmp_path):
    """Realism tuning on the bundled dataset: short deployments scored against held-out people."""
    result = runner.invoke(
        app, ["tune", "-t", "logistic", "--objective", "realism", "--trials", "1", "--out", str(tmp_path), "--json"]
    )
    assert result.exit_code == 0, result.output
    best = json.loads(result.stdout)
    assert best["objective"] == "realism" and 0.0 < best["best_value"] <= 1.0
    assert (tmp_path / "best-params-logistic.json").exists()
