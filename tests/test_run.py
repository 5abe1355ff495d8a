"""`hirlbench run` end to end: records, determinism across workers and executors, resume."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hirlbench.run.records import RecordStore

TEACHERS = ["oracle", "huang", "logistic", "human_rate"]
BASE = ["--sessions", "3", "--backend", "kinematic", "--tasks", "reach,reach_obstacle"]


def _run(out: Path, *extra: str, teachers=TEACHERS, timeout=600):
    args = [sys.executable, "-m", "hirlbench.cli", "run", *BASE, "--out", str(out), *extra]
    for t in teachers:
        args += ["--teacher", t]
    return subprocess.run(args, capture_output=True, text=True, timeout=timeout)


def _comparable(folder: Path) -> list[dict]:
    """Records without what legitimately differs between runs (wall time)."""
    out = []
    for rec in RecordStore(folder).read():
        rec = dict(rec)
        rec.pop("wall_time_s", None)
        rec.pop("fit_seconds", None)
        out.append(rec)
    return out


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("jobs1")
    res = _run(out, "--jobs", "1")
    assert res.returncode == 0, res.stderr[-3000:]
    return out, res


def test_run_writes_records_leaderboard_and_figures(reference):
    out, res = reference
    for name in ("records.jsonl", "leaderboard.md", "leaderboard.csv", "leaderboard.json",
                 "leaderboard.html", "fig4.png", "fig5.png"):
        assert (out / name).stat().st_size > 0, name
    assert not (out / "parts").exists()
    records = RecordStore(out).read()
    kinds = [r["kind"] for r in records]
    assert kinds.count("session") == len(TEACHERS) * 2 * 3
    assert kinds.count("human") == 2 and kinds.count("predictive") == 1
    for rec in records:
        for field in ("schema_version", "hirlbench_version", "packages", "key", "run"):
            assert field in rec, (field, rec["key"])
    session = next(r for r in records if r["kind"] == "session" and r["teacher"]["name"] == "logistic")
    assert session["teacher"]["decision"] == "sample" and session["backend"] == "kinematic"
    assert session["task"]["geometry"] and session["session_config"]["learner"]["gamma"] == 0.9
    board = json.loads((out / "leaderboard.json").read_text())
    assert {"teacher", "task", "realism", "success_rate"} <= set(board[0])
    assert "Table I" in res.stdout


def test_same_seed_same_records_with_two_workers(reference, tmp_path):
    ref, _ = reference
    res = _run(tmp_path, "--jobs", "2")
    assert res.returncode == 0, res.stderr[-3000:]
    assert _comparable(tmp_path) == _comparable(ref)


def test_same_records_on_a_dask_local_cluster(reference, tmp_path):
    pytest.importorskip("distributed")
    ref, _ = reference
    res = _run(tmp_path, "--jobs", "2", "--executor", "dask")
    assert res.returncode == 0, res.stderr[-3000:]
    assert _comparable(tmp_path) == _comparable(ref)


def records_in_parts(parts: Path) -> int:
    """Records a running run has written so far (one part per job, one line per record)."""
    n = 0
    for part in parts.glob("*.jsonl") if parts.is_dir() else ():
        try:
            n += part.read_text().count("\n")
        except FileNotFoundError:  # merged into records.jsonl meanwhile
            pass
    return n


KILL_ARGS = ["--sessions", "6", "--backend", "pybullet", "--tasks", "reach_obstacle,sequential",
             "--teacher", "persona", "--teacher", "human_rate", "--jobs", "1"]


def test_killed_run_leaves_whole_records_and_resume_completes_it(tmp_path):
    """SIGKILL in the middle of a run (pybullet: slow enough to catch it mid-way), then --resume."""
    ref, killed = tmp_path / "ref", tmp_path / "killed"
    base = [sys.executable, "-m", "hirlbench.cli", "run", *KILL_ARGS]
    full = subprocess.run([*base, "--out", str(ref)], capture_output=True, text=True, timeout=600)
    assert full.returncode == 0, full.stderr[-3000:]
    total = len(RecordStore(ref).read())
    proc = subprocess.Popen([*base, "--out", str(killed)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    staged = killed / ".hirlbench-staging"  # a run without --resume is staged until it finishes (issue 25)
    parts = staged / "parts"
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        if records_in_parts(parts) >= 6:
            break
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    interrupted = RecordStore(staged).read()  # raises on a broken record
    assert 0 < len(interrupted) < total, "the run was not caught mid-way"
    assert not (killed / "records.jsonl").exists()  # nothing was swapped in
    res = subprocess.run([*base, "--out", str(killed), "--resume"], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "already done" in res.stderr
    assert _comparable(killed) == _comparable(ref)


def test_unknown_teacher_is_one_sentence_with_a_suggestion(tmp_path):
    res = _run(tmp_path, teachers=["layered_fr"])
    assert res.returncode == 2
    assert "did you mean 'layered_rf'" in res.stderr
    assert "Traceback" not in res.stderr
    assert not (tmp_path / "records.jsonl").exists()


def test_leaderboard_rebuilds_from_records_alone(reference, tmp_path):
    ref, _ = reference
    res = subprocess.run([sys.executable, "-m", "hirlbench.cli", "leaderboard", str(ref), "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=300, env={**os.environ, "HIRLBENCH_DISABLE_PLUGINS": "hirlbench_datasets"})
    assert res.returncode == 0, res.stderr[-3000:]
    assert (tmp_path / "leaderboard.md").read_bytes() == (ref / "leaderboard.md").read_bytes()
    assert (tmp_path / "leaderboard.json").read_bytes() == (ref / "leaderboard.json").read_bytes()


def test_fitted_model_deployed_without_compiling_gives_the_same_records(reference, tmp_path):
    ref, _ = reference
    res = _run(tmp_path, "--no-compile", teachers=["logistic"])
    assert res.returncode == 0, res.stderr[-3000:]
    ours = {r["key"]: r for r in _comparable(tmp_path) if r["kind"] == "session"}
    theirs = {r["key"]: r for r in _comparable(ref) if r["key"] in ours}
    assert len(ours) == 6 and ours == theirs


def test_run_with_two_learners_writes_rows_and_a_matrix_carrying_the_learner(tmp_path):
    """The issue's command (on kinematic, for speed): every record, row and matrix cell names its learner."""
    args = [sys.executable, "-m", "hirlbench.cli", "run", "--teacher", "oracle", "--teacher", "layered_rf",
            "--learner", "advise", "--learner", "q_learning", "--tasks", "reach", "--sessions", "4",
            "--backend", "kinematic", "--out", str(tmp_path)]
    res = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    sessions = [r for r in RecordStore(tmp_path).read() if r["kind"] == "session"]
    assert len(sessions) == 2 * 2 * 4
    assert {r["learner"]["name"] for r in sessions} == {"advise", "q_learning"}
    assert {r["session_config"]["learner"].get("consistency") for r in sessions} == {0.8, None}
    entries = json.loads((tmp_path / "leaderboard.json").read_text())
    rows = [e for e in entries if "view" not in e and e["family"] != "human"]
    assert sorted((r["teacher"], r["learner"]) for r in rows) == [
        ("layered_rf", "advise"), ("layered_rf", "q_learning"), ("oracle", "advise"), ("oracle", "q_learning")]
    cells = [e for e in entries if e.get("view") == "learner_matrix"]
    assert len(cells) == 4 and all(c["learner"] in ("advise", "q_learning") for c in cells)
    (ranking,) = [e for e in entries if e.get("view") == "learner_ranking"]
    assert ranking["realistic_teachers"] == ["layered_rf (sample)"] and ranking["learners"] == ["advise", "q_learning"]
    md = (tmp_path / "leaderboard.md").read_text()
    assert "| learner |" in md and "Kendall's τ" in md


def test_an_unknown_learner_is_one_sentence_and_exit_2(tmp_path):
    args = [sys.executable, "-m", "hirlbench.cli", "run", "--teacher", "oracle", "--learner", "advice",
            "--out", str(tmp_path)]
    res = subprocess.run(args, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "did you mean 'advise'" in res.stderr and "Traceback" not in res.stderr


def test_hirlbench_jobs_sets_the_default_workers_and_a_bad_value_is_one_sentence(tmp_path, monkeypatch):
    from hirlbench.run.config import default_jobs, machine_cores

    monkeypatch.setenv("HIRLBENCH_JOBS", "3")
    assert default_jobs() == 3
    monkeypatch.delenv("HIRLBENCH_JOBS")
    assert default_jobs() == min(machine_cores(), 8)
    out = tmp_path / "out"
    for value in ("zero", "0"):
        res = subprocess.run([sys.executable, "-m", "hirlbench.cli", "run", "--teacher", "none", "--out", str(out)],
                             capture_output=True, text=True, timeout=120, env={**os.environ, "HIRLBENCH_JOBS": value})
        assert res.returncode == 2 and "Traceback" not in res.stderr
        assert f"HIRLBENCH_JOBS must be a whole number >= 1, got {value!r}" in res.stderr
        assert not out.exists()
