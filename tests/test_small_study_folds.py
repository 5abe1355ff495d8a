"""A small study works with the default folds: fewer participants than --folds gives one fold per
participant, with a note; `evaluate` and `run --dataset` on a 3-person folder succeed."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from hirlbench.data.catalog import open_dataset
from hirlbench.fit.evaluate import EvaluationError, participant_folds

HIRLBENCH = [sys.executable, "-m", "hirlbench.cli"]


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    frame = open_dataset(None).frame
    ids = sorted(frame["participant_id"].astype(str).unique())[:3]
    folder = tmp_path_factory.mktemp("small")
    frame[frame["participant_id"].astype(str).isin(ids)].to_csv(folder / "sessions.csv", index=False)
    return folder


def test_fewer_participants_than_folds_gives_one_fold_each(small):
    frame = open_dataset(str(small)).frame
    folds = participant_folds(frame, 5, 0)
    assert len(folds) == 3 and sorted(p for f in folds for p in f) == sorted(frame["participant_id"].astype(str).unique())
    assert participant_folds(frame, 2, 0) and len(participant_folds(frame, 2, 0)) == 2
    with pytest.raises(EvaluationError, match="at least 2 participants"):
        participant_folds(frame[frame["participant_id"] == frame["participant_id"].iloc[0]], 5, 0)


def test_evaluate_and_run_on_a_small_study_succeed_with_a_note(small, tmp_path):
    r = subprocess.run([*HIRLBENCH, "evaluate", "--dataset", str(small), "--teacher", "logistic", "--json"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert "--folds 5 reduced to 3" in r.stderr and json.loads(r.stdout)[0]["folds"] == 3
    r = subprocess.run([*HIRLBENCH, "run", "--dataset", str(small), "--teacher", "oracle", "--sessions", "2",
                        "--tasks", "reach", "--out", str(tmp_path / "run"), "--jobs", "1"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert "--folds 5 reduced to 3" in r.stdout + r.stderr
