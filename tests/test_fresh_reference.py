"""``hirlbench run --reference fresh:N``: realism against N fresh people of a synthetic dataset's
generator (a power study), recorded in the human records and the leaderboard rows."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import pytest

from hirlbench.run.config import RunConfigError, parse_reference


def test_the_reference_option_is_recorded_or_fresh_n_with_n_at_least_the_folds():
    assert parse_reference("recorded", 5).kind == "recorded"
    assert parse_reference("fresh:40", 5).people == 40
    for bad in ("fresh", "fresh:x", "fresh:-3", "people", "fresh:4"):
        with pytest.raises(RunConfigError, match="--reference"):
            parse_reference(bad, 5)


def test_fresh_people_are_the_generators_own_and_the_same_for_a_seed():
    from hirlbench.data.generate import fresh_people, fresh_seed, plan_jobs

    a = fresh_people("persona", 3, fresh_seed(0), ["reach"], "kinematic")
    b = fresh_people("persona", 3, fresh_seed(0), ["reach"], "kinematic")
    assert a.equals(b) and sorted(a["participant_id"].unique()) == ["F01", "F02", "F03"]
    assert fresh_seed(0) != 0 and fresh_seed(0) != fresh_seed(1)
    assert len(plan_jobs(3, fresh_seed(0), ["reach"])) == 3


def test_a_dataset_without_a_generator_is_refused_in_one_sentence(tmp_path):
    from hirlbench.plugin.manager import get_registry

    data = tmp_path / "people.parquet"  # the bundled rows without their datacard: nothing names a generator
    shutil.copy(get_registry().default_dataset().path, data)
    out = tmp_path / "run"
    res = subprocess.run([sys.executable, "-m", "hirlbench.cli", "run", "--teacher", "none", "--tasks", "reach",
                          "--backend", "kinematic", "--sessions", "2", "--dataset", str(data),
                          "--reference", "fresh:10", "--out", str(out)], capture_output=True, text=True)
    assert res.returncode == 2, res.stderr
    assert "synthetic dataset whose datacard names its generator" in res.stderr
    assert res.stderr.count("error:") == 1 and not out.exists()


@pytest.fixture(scope="module")
def fresh_run(tmp_path_factory):
    from hirlbench.run.execute import RunConfig, run_benchmark

    out = tmp_path_factory.mktemp("fresh") / "run"
    run_benchmark(RunConfig(teachers=["persona", "none"], tasks=["reach"], sessions=5, backend="kinematic", out=out,
                            seed=0, reference="fresh:10"), leaderboard=False)
    _leaderboard(out, out)
    return out


def _leaderboard(run, out):
    from hirlbench.report.leaderboard import build_leaderboard, gather_records, stream_records

    build_leaderboard(gather_records(stream_records(run), steps=run), out, n_resamples=100, realism_resamples=10)


def test_the_fresh_people_replace_the_recorded_ones_in_the_human_record_and_the_leaderboard(fresh_run):
    from hirlbench.data.generate import fresh_seed

    records = [json.loads(line) for line in (fresh_run / "records.jsonl").read_text().splitlines()]
    human = next(r for r in records if r["kind"] == "human")
    assert human["key"].endswith("|fresh10")
    assert human["reference"] == {"kind": "fresh", "people": 10, "generator": "persona", "generator_version": 2,
                                  "seed": fresh_seed(0), "backend": "kinematic", "tasks": ["reach"]}
    assert sorted(s["participant_id"] for s in human["sessions"]) == [f"F{j:02d}" for j in range(1, 11)]
    assert sorted(p for fold in human["folds"] for p in fold) == [f"F{j:02d}" for j in range(1, 11)]
    rows = [r for r in json.loads((fresh_run / "leaderboard.json").read_text()) if "people" in r]
    assert {r["people"] for r in rows} == {f"fresh: 10 people of persona v2 (seed {fresh_seed(0)}, kinematic)"}
    assert {r["n_human"] for r in rows} == {10}
    # the likelihood stays the recorded people's (30 of them)
    assert {r["n_people"] for r in records if r["kind"] == "likelihood"} == {30}


def test_a_rebuilt_leaderboard_compares_with_the_same_fresh_people(fresh_run, tmp_path):
    _leaderboard(fresh_run, tmp_path)
    assert (tmp_path / "leaderboard.json").read_bytes() == (fresh_run / "leaderboard.json").read_bytes()


def test_resuming_with_another_reference_is_refused(fresh_run):
    from hirlbench.run.execute import RunConfig, run_benchmark

    with pytest.raises(RunConfigError, match="same --reference"):
        run_benchmark(RunConfig(teachers=["persona", "none"], tasks=["reach"], sessions=5, backend="kinematic",
                                out=fresh_run, seed=0, resume=True))
