"""The built-in metrics plugin: registration, downstream values, realism components and score."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import ks_2samp

from hirlbench.plugin.manager import build_registry, make_plugin_manager
from hirlbench.plugin.registry import resolve
from hirlbench_metrics import downstream, predictive
from hirlbench_metrics.realism import KS_COMPONENTS, ks_statistic, realism_report, realism_score


def _registry():
    pm, failures = make_plugin_manager(builtins=("hirlbench_metrics",), load_entry_points=False)
    reg = build_registry(pm, failures)
    assert not reg.failures
    return reg


def _session(demos=(), feedback=(), *, done=True, ttc=100.0, attempts=3, demo_count=None, fb_count=None):
    """A session dict as in records: metrics plus trace; ``demos``/``feedback`` are progress values."""
    n_demo = len(demos) if demo_count is None else demo_count
    n_fb = len(feedback) if fb_count is None else fb_count
    return {
        "metrics": {
            "outcome": "Done" if done else "Time", "success": done,
            "time_to_completion": ttc if done else None, "attempts": attempts if done else None,
            "demonstrations": n_demo, "feedback": n_fb, "demo_steps": 4 * n_demo, "total_reward": -50.0,
            "greedy_success": 1.0, "greedy_path_ratio": 1.2 if done else None,
            "feedback_positive": (2 * n_fb) // 3,
        },
        "trace": {"demo_progress": list(demos), "feedback_progress": list(feedback),
                  "feedback_gaps": np.round(np.diff(np.sort(np.asarray(feedback, dtype=float))) * 300, 3).tolist(),
                  "demonstrations": n_demo, "feedback": n_fb},
    }


def _population(seed: int, n: int = 25, demo_rate: float = 3.0, fb_rate: float = 8.0, shift: int = 0):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        nd, nf = int(rng.poisson(demo_rate)) + shift, int(rng.poisson(fb_rate)) + shift
        done = bool(rng.random() < 0.7)
        out.append(_session(np.round(rng.uniform(0, 1, nd), 4), np.round(rng.uniform(0, 1, nf), 4), done=done,
                            ttc=float(rng.uniform(80, 300)), attempts=int(rng.integers(1, 8))))
    return out


# --------------------------------------------------------------------------- registration


def test_every_registered_metric_declares_kind_and_direction_and_resolves():
    reg = _registry()
    metrics = reg.items("metrics")
    assert {m.kind for m in metrics} == {"downstream", "realism", "predictive"}
    for m in metrics:
        assert m.kind in ("downstream", "realism", "predictive"), m.name
        assert isinstance(m.higher_is_better, bool), m.name
        assert m.description, m.name
        assert m.plugin == "hirlbench_metrics"
        assert callable(resolve(m.fn)), m.name


def test_directions_follow_the_meaning_of_each_metric():
    reg = _registry()
    higher = {m.name: m.higher_is_better for m in reg.items("metrics")}
    assert higher["success"] and higher["greedy_success"] and higher["realism_score"] and higher["macro_f1"]
    for name in ("time_to_completion", "attempts", "greedy_path_ratio", "interventions", *KS_COMPONENTS):
        assert higher[name] is False, name


def test_the_paper_metrics_are_all_registered():
    names = set(_registry().names("metrics"))
    assert {
        "success", "time_to_completion", "attempts", "total_reward", "demo_steps", "demonstrations", "feedback",
        "interventions", "greedy_success", "greedy_path_ratio", "realism_score", *KS_COMPONENTS,
        "macro_f1", "balanced_accuracy",
    } <= names


# --------------------------------------------------------------------------- downstream


def test_downstream_values_of_a_done_session():
    m = _session([0.1, 0.5], [0.2, 0.3, 0.9], ttc=212.0, attempts=4)["metrics"]
    assert downstream.success(m) == 1.0
    assert downstream.time_to_completion(m) == 212.0
    assert downstream.attempts(m) == 4.0
    assert downstream.interventions(m) == 5.0
    assert downstream.demo_steps(m) == 8.0
    assert downstream.greedy_path_ratio(m) == 1.2


def test_completion_time_attempts_and_path_ratio_are_undefined_in_time_sessions():
    m = _session([0.1], done=False)["metrics"]
    assert downstream.success(m) == 0.0
    assert math.isnan(downstream.time_to_completion(m))
    assert math.isnan(downstream.attempts(m))
    assert math.isnan(downstream.greedy_path_ratio(m))
    assert downstream.interventions(m) == 1.0


def test_a_time_session_with_a_stale_completion_time_still_counts_as_undefined():
    m = {"outcome": "Time", "time_to_completion": 99.0, "attempts": 2}
    assert math.isnan(downstream.time_to_completion(m)) and math.isnan(downstream.attempts(m))


def test_a_missing_key_is_nan_not_zero():
    assert math.isnan(downstream.total_reward({"outcome": "Done"}))


# --------------------------------------------------------------------------- KS statistic


@pytest.mark.parametrize("seed", range(40))
def test_ks_statistic_is_scipys_ks_2samp_statistic_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    n1, n2 = int(rng.integers(1, 60)), int(rng.integers(1, 60))
    # integer values give ties, as intervention counts do
    x = rng.integers(0, 8, n1).astype(float) if seed % 2 else rng.normal(size=n1)
    y = rng.integers(0, 10, n2).astype(float) if seed % 2 else rng.normal(0.3, 1.2, size=n2)
    assert ks_statistic(x, y) == float(ks_2samp(x, y).statistic)


def test_ks_statistic_matches_scipy_on_large_samples_too():
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=12000), rng.normal(0.05, 1.0, size=300)  # scipy's asymptotic branch
    assert ks_statistic(x, y) == pytest.approx(float(ks_2samp(x, y).statistic), abs=1e-12)


def test_ks_statistic_is_nan_when_a_side_is_empty_and_ignores_nans():
    assert math.isnan(ks_statistic([], [1.0, 2.0]))
    assert math.isnan(ks_statistic([1.0], [float("nan")]))
    assert ks_statistic([1.0, float("nan"), 2.0], [1.0, 2.0]) == 0.0


# --------------------------------------------------------------------------- realism


def test_a_teacher_compared_with_itself_has_realism_exactly_one():
    humans = _population(seed=1)
    report = realism_report(humans, humans)
    assert report["realism_score"] == 1.0
    assert all(report[k] == 0.0 for k in KS_COMPONENTS)
    assert report["n_ks"] == len(KS_COMPONENTS) == 8
    assert report["rate_ratio_demonstration"] == report["rate_ratio_feedback"] == 1.0
    assert report["ratio_time_to_completion"] == report["ratio_attempts"] == 1.0


def test_realism_falls_as_simulated_counts_drift_away_from_the_humans():
    humans = _population(seed=1)
    scores = [realism_score(_population(seed=2, shift=shift), humans) for shift in (0, 2, 5, 12)]
    assert all(s < 1.0 for s in scores)
    assert scores == sorted(scores, reverse=True) and len(set(scores)) == 4


def test_ks_components_by_hand_on_a_tiny_example():
    sim = [
        _session([0.1], [], ttc=100.0, attempts=2),           # demo count 1, feedback 0
        _session([0.2, 0.3], [0.5], ttc=200.0, attempts=3),   # demo 2, feedback 1
        _session([], [0.6, 0.7], done=False),                 # demo 0, feedback 2
    ]
    human = [
        _session([0.5, 0.6], [0.1], ttc=100.0, attempts=2),   # demo 2, feedback 1
        _session([0.7, 0.8, 0.9], [0.2, 0.3], ttc=300.0, attempts=5),  # demo 3, feedback 2
    ]
    r = realism_report(sim, human)
    # demo counts {0,1,2} vs {2,3}: at 1, F_sim = 2/3 and F_human = 0
    assert r["ks_count_demonstration"] == pytest.approx(2 / 3)
    # feedback counts {0,1,2} vs {1,2}: at 0, 1/3 vs 0; at 1, 2/3 vs 1/2
    assert r["ks_count_feedback"] == pytest.approx(1 / 3)
    # demo times {.1,.2,.3} vs {.5,.6,.7,.8,.9}: all simulated ones come first
    assert r["ks_timing_demonstration"] == 1.0
    # feedback times {.5,.6,.7} vs {.1,.2,.3}: disjoint again
    assert r["ks_timing_feedback"] == 1.0
    # Done only: completion {100, 200} vs {100, 300}: at 200, 1 vs 1/2
    assert r["ks_time_to_completion"] == pytest.approx(0.5)
    # attempts {2, 3} vs {2, 5}: at 3, 1 vs 1/2
    assert r["ks_attempts"] == pytest.approx(0.5)
    assert r["n_done_sim"] == 2 and r["n_done_human"] == 2
    assert r["rate_ratio_demonstration"] == pytest.approx(1.0 / 2.5)
    assert r["rate_ratio_feedback"] == pytest.approx(1.0 / 1.5)
    assert r["ratio_time_to_completion"] == pytest.approx(150.0 / 200.0)
    # feedback gaps {30 s} vs {30 s}; positive shares {0, 1/2} vs {0, 1/2} (sessions with feedback)
    assert r["ks_feedback_gap"] == 0.0 and r["ks_positive_share"] == 0.0
    mean_ks = (2 / 3 + 1 / 3 + 1 + 1 + 0.5 + 0.5 + 0 + 0) / 8
    assert r["realism_score"] == pytest.approx(1 - mean_ks)


def test_undefined_components_are_left_out_of_the_score():
    # the teacher never gives feedback and never finishes: no feedback times, no Done sessions
    sim = [_session([0.1, 0.2], [], done=False), _session([0.3], [], done=False)]
    human = [_session([0.4], [0.5], ttc=50.0), _session([0.6, 0.7], [0.1, 0.2], ttc=70.0)]
    r = realism_report(sim, human)
    assert math.isnan(r["ks_timing_feedback"])
    assert math.isnan(r["ks_time_to_completion"]) and math.isnan(r["ks_attempts"])
    assert math.isnan(r["ratio_time_to_completion"])
    assert r["n_ks"] == 3
    defined = [r["ks_count_demonstration"], r["ks_count_feedback"], r["ks_timing_demonstration"]]
    assert r["realism_score"] == pytest.approx(1 - sum(defined) / 3)
    # counts {1,2} vs {1,2}; feedback {0,0} vs {1,2}; demo times {.1,.2,.3} vs {.4,.6,.7}
    assert defined == [0.0, 1.0, 1.0]


def test_the_rate_ratio_is_undefined_when_humans_never_use_the_modality():
    sim = [_session([], [0.2])]
    human = [_session([], [0.5])]
    r = realism_report(sim, human)
    assert math.isnan(r["rate_ratio_demonstration"]) and r["rate_ratio_feedback"] == 1.0
    assert math.isnan(r["ks_timing_demonstration"])  # neither side has a demonstration time


def test_realism_is_nan_without_human_sessions():
    r = realism_report(_population(seed=3, n=5), [])
    assert math.isnan(r["realism_score"]) and r["n_ks"] == 0


def test_counts_fall_back_to_metrics_when_the_trace_has_none():
    a = _session([0.1, 0.2], [0.3])
    b = _session([0.1, 0.2], [0.3])
    del b["trace"]["demonstrations"], b["trace"]["feedback"]
    assert realism_report([a], [b])["ks_count_demonstration"] == 0.0


def test_registered_realism_metrics_agree_with_the_report():
    reg = _registry()
    sim, human = _population(seed=4), _population(seed=5, shift=1)
    report = realism_report(sim, human)
    assert reg.metric("realism_marginal")(sim, human) == report["realism_score"]  # the marginal score (issue 22)
    for name in KS_COMPONENTS:
        assert reg.metric(name)(sim, human) == report[name], name
    # the headline needs step rows (events); without them it is undefined, not the marginal score
    assert np.isnan(reg.metric("realism_score")(sim, human))


# --------------------------------------------------------------------------- predictive


def test_macro_f1_and_balanced_accuracy_by_hand():
    y_true = [0, 0, 0, 0, 1, 1, 2, 2]
    y_pred = [0, 0, 0, 1, 1, 0, 2, 1]
    # class 0: P 3/4 R 3/4 F1 .75; class 1: P 1/3 R 1/2 F1 .4; class 2: P 1 R 1/2 F1 2/3
    assert predictive.macro_f1(y_true, y_pred) == pytest.approx((0.75 + 0.4 + 2 / 3) / 3)
    assert predictive.balanced_accuracy(y_true, y_pred) == pytest.approx((0.75 + 0.5 + 0.5) / 3)
    assert math.isnan(predictive.macro_f1([], []))
