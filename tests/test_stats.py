"""Bootstrap intervals and the teacher-vs-human tests."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import fisher_exact, mannwhitneyu

from hirlbench.report.stats import bootstrap_ci, bootstrap_ci_two_sample, fisher_success, mann_whitney


def test_bootstrap_ci_brackets_the_mean_and_records_how_it_was_made():
    values = np.random.default_rng(0).normal(10.0, 2.0, 40)
    ci = bootstrap_ci(values, n_resamples=1000, seed=3)
    assert ci["estimate"] == pytest.approx(values.mean())
    assert ci["low"] < ci["estimate"] < ci["high"]
    # about two standard errors either side
    se = values.std(ddof=1) / math.sqrt(values.size)
    assert ci["high"] - ci["low"] == pytest.approx(2 * 1.96 * se, rel=0.25)
    assert (ci["n"], ci["n_resamples"], ci["seed"], ci["method"]) == (40, 1000, 3, "percentile bootstrap")


def test_bootstrap_ci_covers_the_true_mean_about_95_percent_of_the_time():
    rng = np.random.default_rng(1)
    hits = 0
    for k in range(200):
        ci = bootstrap_ci(rng.exponential(1.0, 30), n_resamples=500, seed=k)
        hits += ci["low"] <= 1.0 <= ci["high"]
    assert 0.85 <= hits / 200 <= 0.99


def test_bootstrap_ci_is_deterministic_per_seed():
    values = np.arange(25.0) ** 1.5
    assert bootstrap_ci(values, seed=7) == bootstrap_ci(values, seed=7)
    assert bootstrap_ci(values, seed=7)["low"] != bootstrap_ci(values, seed=8)["low"]


def test_bootstrap_ci_of_no_value_is_nan_and_of_one_value_is_that_value():
    empty = bootstrap_ci([])
    assert empty["n"] == 0 and all(math.isnan(empty[k]) for k in ("estimate", "low", "high"))
    one = bootstrap_ci([float("nan"), 4.5])
    assert one["n"] == 1 and one["estimate"] == one["low"] == one["high"] == 4.5


def test_bootstrap_ci_drops_nans():
    assert bootstrap_ci([1.0, np.nan, 3.0, None], seed=0) == bootstrap_ci([1.0, 3.0], seed=0)


def test_the_vectorised_path_equals_one_call_per_resample():
    values = np.random.default_rng(2).normal(size=17)
    fast = bootstrap_ci(values, statistic=np.median, seed=5)
    slow = bootstrap_ci(values, statistic=lambda x: float(np.median(x)), seed=5)
    assert fast == slow


def test_a_constant_sample_has_a_degenerate_interval():
    ci = bootstrap_ci([0.5] * 12)
    assert ci["low"] == ci["high"] == ci["estimate"] == 0.5


def test_bootstrap_ci_rejects_a_confidence_outside_0_1():
    with pytest.raises(ValueError, match="confidence"):
        bootstrap_ci([1.0, 2.0], confidence=95)


def test_two_sample_bootstrap_brackets_a_difference_of_means():
    rng = np.random.default_rng(3)
    a, b = list(rng.normal(1.0, 1.0, 40)), list(rng.normal(0.0, 1.0, 35))

    def diff(x, y):
        return float(np.mean(x) - np.mean(y))

    ci = bootstrap_ci_two_sample(a, b, diff, n_resamples=300, seed=1)
    assert ci["estimate"] == pytest.approx(np.mean(a) - np.mean(b))
    assert ci["low"] < ci["estimate"] < ci["high"] and ci["low"] > 0
    assert (ci["n_a"], ci["n_b"], ci["n_resamples"], ci["seed"]) == (40, 35, 300, 1)
    assert ci == bootstrap_ci_two_sample(a, b, diff, n_resamples=300, seed=1)


def test_a_centred_interval_keeps_the_width_and_brackets_a_biased_estimate():
    rng = np.random.default_rng(4)
    a, b = list(rng.normal(0.0, 1.0, 30)), list(rng.normal(0.0, 1.0, 30))

    def distinct_share(x, y):  # resampling duplicates items, so this statistic always drops
        return len(set(x) | set(y)) / (len(x) + len(y))

    plain = bootstrap_ci_two_sample(a, b, distinct_share, n_resamples=200, seed=2)
    centred = bootstrap_ci_two_sample(a, b, distinct_share, n_resamples=200, seed=2, centred=True)
    assert plain["estimate"] == 1.0 and plain["high"] < 1.0  # the plain interval misses its estimate
    assert centred["low"] < centred["estimate"] < centred["high"]
    assert centred["high"] - centred["low"] == pytest.approx(plain["high"] - plain["low"])
    clipped = bootstrap_ci_two_sample(a, b, distinct_share, n_resamples=200, seed=2, centred=True, bounds=(0, 1))
    assert clipped["high"] == 1.0 and clipped["low"] == centred["low"]
    assert clipped["method"] == "centred percentile bootstrap, both sides resampled"


def test_a_statistic_with_prepare_is_resampled_by_index_to_the_same_interval():
    rng = np.random.default_rng(5)
    a, b = list(rng.normal(1.0, 1.0, 25)), list(rng.normal(0.0, 2.0, 20))

    def diff(x, y):
        return float(np.mean(x) - np.mean(y))

    seen = []

    def prepare(x, y):
        xs, ys = np.array(x), np.array(y)

        def at(ia, ib):
            seen.append((ia, ib))
            return diff(list(xs[ia]), list(ys[ib]))

        return at

    indexed = lambda x, y: diff(x, y)  # noqa: E731
    indexed.prepare = prepare
    ci = bootstrap_ci_two_sample(a, b, indexed, n_resamples=150, seed=4, centred=True)
    assert ci == bootstrap_ci_two_sample(a, b, diff, n_resamples=150, seed=4, centred=True)
    assert len(seen) == 150 and seen[0][0].shape == (25,) and seen[0][1].shape == (20,)


def test_two_sample_bootstrap_with_an_empty_side_is_nan():
    ci = bootstrap_ci_two_sample([], [1.0], lambda x, y: 0.0)
    assert math.isnan(ci["estimate"]) and math.isnan(ci["low"]) and math.isnan(ci["high"])


def test_mann_whitney_agrees_with_scipy_and_drops_nans():
    sim, human = [3.0, 5.0, 1.0, np.nan, 8.0], [7.0, 9.0, 6.0, 10.0]
    res = mann_whitney(sim, human)
    ref = mannwhitneyu([3.0, 5.0, 1.0, 8.0], human, alternative="two-sided")
    assert res == {"statistic": float(ref.statistic), "p_value": float(ref.pvalue), "n_sim": 4, "n_human": 4}


def test_mann_whitney_with_an_empty_side_is_nan():
    res = mann_whitney([np.nan], [1.0, 2.0])
    assert math.isnan(res["p_value"]) and res["n_sim"] == 0


def test_fisher_success_agrees_with_scipy():
    res = fisher_success(sim_done=3, sim_total=10, human_done=9, human_total=10)
    ref = fisher_exact([[3, 7], [9, 1]])
    assert res == {"odds_ratio": float(ref.statistic), "p_value": float(ref.pvalue)}
    assert res["p_value"] < 0.05


def test_fisher_success_without_sessions_is_nan_and_bad_counts_are_an_error():
    assert math.isnan(fisher_success(0, 0, 3, 5)["p_value"])
    with pytest.raises(ValueError, match="sim_done"):
        fisher_success(6, 5, 1, 2)
