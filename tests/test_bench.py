"""`hirlbench bench` helpers: what they measure is real work (timings are printed, never asserted)."""

from __future__ import annotations

import time

import pytest

from hirlbench.tools.bench import _module_of, profile_shares, sessions_per_hour


def test_profiled_time_is_charged_to_the_module_that_spends_it():
    def busy():
        end = time.perf_counter() + 0.05
        while time.perf_counter() < end:
            sum(range(1000))

    shares = profile_shares(busy, top=3)
    assert shares[0]["module"] == "test_bench.py"  # the spinning loop lives in this file
    assert 0 < sum(d["share"] for d in shares) <= 1.0 + 1e-9
    assert _module_of("/x/hirlbench/fit/kernel.py") == "hirlbench/fit/kernel.py"
    assert _module_of("/v/lib/python3.11/site-packages/numpy/core/x.py") == "numpy"


@pytest.mark.slow
def test_sessions_per_hour_runs_every_session_on_the_workers():
    res = sessions_per_hour(sessions=60, workers=2, batch_size=20)
    assert res["sessions"] == 60 and res["workers"] == 2
    assert res["sessions_per_hour"] == pytest.approx(60 / res["seconds"] * 3600)
    assert 0 < res["busy_share"] <= 1.0


def test_the_bench_says_which_host_it_ran_on():
    from hirlbench.tools.bench import host_info

    host = host_info()
    assert host["cores"] >= 1 and host["cpu_count"] >= 1
    assert isinstance(host["cpu_model"], str) and host["python"].startswith("3.")
    assert host["load_at_start"] is None or len(host["load_at_start"]) == 3


def test_the_parallel_figure_runs_a_session_on_the_runs_env_cache():
    """``parallel_speedup``'s unit of work: pybullet sessions on the run's per-process env (a
    change of that cache's signature once broke `hirlbench bench` with a traceback)."""
    from hirlbench.tools.bench import _bench_chunk, _task

    assert _bench_chunk(_task(), "none", [0]) > 0


def test_a_figure_in_rounds_is_the_median_with_its_range():
    from hirlbench.tools.bench import in_rounds

    calls = []

    def measure(i):
        calls.append(i)
        return {"ratio": [3.0, 1.0, 2.0][i], "detail": i}

    first, median, span = in_rounds(measure, lambda r: r["ratio"], 3)
    assert calls == [0, 1, 2] and median == 2.0 and span == [1.0, 3.0]
    assert first["detail"] == 0 and first["rounds"] == [3.0, 1.0, 2.0]
