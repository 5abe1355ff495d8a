"""The bundled dataset and its generator: calibration, reproducibility, the dataset commands."""

from __future__ import annotations

import json
import subprocess
import sys

import pandas as pd
import pytest

from hirlbench.data.catalog import open_dataset
from hirlbench.data.generate import generate
from hirlbench.data.io import sha256_file, write_table
from hirlbench.data.summary import session_table


@pytest.fixture(scope="module")
def bundled():
    return open_dataset("hirl-synth-v2")


@pytest.fixture(scope="module")
def bundled_v1():
    return open_dataset("hirl-synth-v1")


def test_v2_is_the_default_and_v1_stays_loadable():
    assert open_dataset(None).name == "hirl-synth-v2"
    assert open_dataset("hirl-synth-v1").frame["participant_id"].nunique() == 30


@pytest.mark.parametrize("name", ["hirl-synth-v1", "hirl-synth-v2"])
def test_bundled_checksum_matches_the_datacard(name):
    bundled = open_dataset(name)
    folder = __import__("pathlib").Path(bundled.path).parent
    card = json.loads((folder / "datacard.json").read_text())
    assert card["sha256"] == bundled.sha256 == sha256_file(bundled.path)
    assert (folder / "SHA256SUMS").read_text().split()[0] == bundled.sha256
    assert card["synthetic"] is True
    assert "synthetic" in (folder / "datacard.md").read_text().lower()
    assert (folder / bundled.path).stat().st_size < 20 * 2**20


def test_bundled_v2_meets_every_calibration_target(bundled):
    card = json.loads((__import__("pathlib").Path(bundled.path).parent / "datacard.json").read_text())
    missed = [t for t in card["calibration"]["targets"] if not t["met"]]
    assert not missed
    assert {c for c in ("p_none", "p_demonstration", "p_feedback", "reaction_delay_s")} <= set(bundled.frame.columns)


def test_bundled_matches_the_papers_statistics(bundled):
    frame = bundled.frame
    share = frame["label"].value_counts(normalize=True)
    assert abs(share["none"] - 0.84) <= 0.03
    assert abs(share["demonstration"] - 0.10) <= 0.03
    assert abs(share["feedback"] - 0.06) <= 0.03
    assert frame["participant_id"].nunique() == 30
    assert set(frame["task"]) == {"reach", "reach_obstacle", "sequential"}
    sessions = session_table(frame)
    assert sessions["demo_steps"].max() <= 150 and sessions["feedback"].max() <= 75
    counts = sessions["interventions"]
    assert counts.std(ddof=0) / counts.mean() >= 0.3
    values = frame.loc[frame["label"] == "feedback", "feedback_value"].astype(int)
    assert (values > 0).sum() > (values < 0).sum()
    # the paper's Fig. 5, task 1: little intervention early, more as the task progresses
    from hirlbench.data.summary import teaching_statistics

    reach = teaching_statistics(frame)["intervention_rate_by_fifth"]["reach"]
    assert reach[4] > 1.5 * reach[0]
    assert (sessions["feedback"] >= sessions["feedback_budget"]).any()  # budgets bind for some


@pytest.mark.parametrize("name,teacher", [("hirl-synth-v2", "persona"), ("hirl-synth-v1", "persona_v1")])
def test_regenerating_reproduces_the_bundled_rows_byte_for_byte(tmp_path, name, teacher):
    """Participant i's seed does not depend on how many are generated: 2 participants
    regenerated give exactly the bundled file's first two participants (v1 with persona_v1)."""
    bundled = open_dataset(name)
    card = generate(tmp_path / "a", participants=2, seed=0, backend="kinematic", teacher=teacher)
    again = generate(tmp_path / "b", participants=2, seed=0, backend="kinematic", jobs=2, teacher=teacher)
    assert card["sha256"] == again["sha256"]
    ours = pd.read_parquet(tmp_path / "a" / "sessions.parquet")
    first_two = bundled.frame[bundled.frame["participant_id"].isin(["P01", "P02"])].reset_index(drop=True)
    write_table(first_two, tmp_path / "ref.parquet")
    assert sha256_file(tmp_path / "ref.parquet") == card["sha256"]
    assert len(ours) == len(first_two)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "hirlbench.cli", *args], capture_output=True, text=True, timeout=300)


def test_dataset_info_json_reports_label_shares():
    out = _cli("dataset", "info", "hirl-synth-v2", "--json")
    assert out.returncode == 0, out.stderr
    info = json.loads(out.stdout)
    assert info["participants"] == 30 and info["rows"] > 10_000
    assert abs(info["label_share"]["none"] - 0.84) <= 0.03
    assert abs(info["label_share"]["demonstration"] - 0.10) <= 0.03
    assert abs(info["label_share"]["feedback"] - 0.06) <= 0.03
    assert 0.60 <= info["feedback_positive_share"] <= 0.78
    assert info["feedback_agrees_with_judged_move"] >= 0.75
    quart = info["feedback_positive_share_by_participant"]
    assert quart["q3"] - quart["q1"] >= 0.10
    assert 0.5 <= info["reaction_delay_s"]["median"] <= 1.5
    assert set(info["intervention_rate_by_fifth"]) == {"reach", "reach_obstacle", "sequential"}
    assert info["budget_use"]["feedback"]["max_per_session"] == 75


def test_dataset_validate_accepts_bundled_and_rejects_a_broken_copy(tmp_path, bundled):
    ok = _cli("dataset", "validate", bundled.path)
    assert ok.returncode == 0 and ok.stdout.startswith("ok:")
    broken = bundled.frame.head(200).copy()
    broken.loc[7, "action"] = 9
    path = tmp_path / "broken.csv"
    broken.to_csv(path, index=False)
    bad = _cli("dataset", "validate", str(path))
    assert bad.returncode == 2
    assert "broken.csv" in bad.stderr and "'action'" in bad.stderr and "line 9" in bad.stderr
    assert "Traceback" not in bad.stderr


def test_unknown_dataset_name_suggests(tmp_path):
    out = _cli("dataset", "info", "hirl-synth-v3")
    assert out.returncode == 2 and "did you mean" in out.stderr and "hirl-synth-v" in out.stderr
