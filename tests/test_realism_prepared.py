"""The realism bootstrap reads each session once (sides prepared as arrays, resamples as index
arrays) and gives exactly the numbers of rebuilding every resample from its session dicts.

The references below are the plain computations: ``realism_score`` / ``realism_report`` called on
the explicitly resampled lists of session dicts, with the same seeds and draws."""

from __future__ import annotations

import gzip
import json
import math
from pathlib import Path

import numpy as np
import pytest

from hirlbench.data.catalog import open_dataset
from hirlbench.run.records import human_sessions
from hirlbench.report.stats import bootstrap_ci_two_sample
from hirlbench_metrics.realism import (
    KS_COMPONENTS,
    _ranks,
    human_ceiling,
    rank_confidence,
    realism_ci,
    realism_report,
    realism_score,
)

GOLDEN = Path(__file__).parent / "golden" / "records.json.gz"


def _session(rng: np.random.Generator, *, fb_rate: float = 6.0, p_done: float = 0.7, trace: bool = True) -> dict:
    nd, nf = int(rng.poisson(2.0)), int(rng.poisson(fb_rate))
    done = bool(rng.random() < p_done)
    feedback = np.sort(np.round(rng.uniform(0, 1, nf), 3))
    metrics = {"outcome": "Done" if done else "Time", "success": done,
               "time_to_completion": float(rng.uniform(60, 300)) if done else None,
               "attempts": int(rng.integers(1, 6)) if done else None,
               "demonstrations": nd, "feedback": nf, "feedback_positive": int(rng.integers(0, nf + 1))}
    if not trace:  # counts from metrics, no pooled values
        return {"metrics": metrics}
    return {"metrics": metrics,
            "trace": {"demonstrations": nd, "feedback": nf, "demo_progress": np.round(rng.uniform(0, 1, nd), 3).tolist(),
                      "feedback_progress": feedback.tolist(), "feedback_gaps": np.round(np.diff(feedback) * 200, 2).tolist()}}


def _population(seed: int, n: int, **kw) -> list[dict]:
    rng = np.random.default_rng(seed)
    return [_session(rng, **kw) for _ in range(n)]


def _golden_sessions() -> list[dict]:
    with gzip.open(GOLDEN, "rt") as f:
        records = json.load(f)
    return [r for r in records.values() if r.get("kind") == "session"]


@pytest.fixture(scope="module")
def people() -> list[dict]:
    return [s for s in human_sessions(open_dataset().frame) if s["task"] == "reach_obstacle"]


def _sides(people: list[dict]) -> dict[str, tuple[list[dict], list[dict]]]:
    """(simulated, human) pairs: real and synthetic sessions, and the edge cases of undefined components."""
    synthetic = _population(1, 300)
    return {
        "real": (_golden_sessions(), people),
        "synthetic": (synthetic, _population(2, 150, fb_rate=9.0)),
        "no feedback on one side": (_population(3, 120, fb_rate=0.0), synthetic[:80]),
        "no Done session on one side": (_population(4, 100, p_done=0.0), synthetic[:60]),
        "no pooled values at all": (_population(5, 90, trace=False), _population(6, 40, trace=False)),
        "a lone session": (synthetic[:1], synthetic[1:30]),
    }


def _same(a, b) -> bool:
    """Equal as values, bit for bit for floats (NaN equal to NaN), in nested dicts and lists."""
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and math.isnan(a):
        return isinstance(b, float) and math.isnan(b)
    return type(a) is type(b) and a == b


def _reference_rank_confidence(teachers, human, *, n_resamples, seed, confidence=0.95):
    point = _ranks(np.array([realism_score(t, human) for t in teachers], dtype=float))
    rng = np.random.default_rng(seed)
    ranks = np.empty((n_resamples, len(teachers)), dtype=int)
    for b in range(n_resamples):
        h = [human[i] for i in rng.integers(len(human), size=len(human))]
        scores = [realism_score([t[i] for i in rng.integers(len(t), size=len(t))], h) if len(t) else math.nan
                  for t in teachers]
        ranks[b] = _ranks(np.array(scores, dtype=float))
    tail = (1.0 - confidence) / 2.0 * 100.0
    return [{"rank": int(point[j]), "rank_low": int(np.floor(np.percentile(ranks[:, j], tail))),
             "rank_high": int(np.ceil(np.percentile(ranks[:, j], 100.0 - tail))),
             "p_rank": float(np.mean(ranks[:, j] == point[j]))} for j in range(len(teachers))]


def _reference_ceiling(human, n_sim, *, n_splits, seed, confidence=0.95):
    n, a = len(human), len(human) // 2
    scale = math.sqrt((1.0 / n_sim + 1.0 / n) / (1.0 / a + 1.0 / (n - a)))
    rng = np.random.default_rng(seed)
    values = []
    for _ in range(n_splits):
        perm = rng.permutation(n)
        ks = realism_report([human[i] for i in perm[:a]], [human[i] for i in perm[a:]])
        defined = [min(1.0, ks[k] * scale) for k in KS_COMPONENTS if not math.isnan(ks[k])]
        if defined:
            values.append(1.0 - sum(defined) / len(defined))
    tail = (1.0 - confidence) / 2.0 * 100.0
    return {"estimate": float(np.mean(values)), "low": float(np.percentile(values, tail)),
            "high": float(np.percentile(values, 100.0 - tail)), "n_human": n, "n_sim": n_sim, "n_splits": len(values)}


def test_a_prepared_resample_scores_exactly_its_session_lists(people):
    rng = np.random.default_rng(7)
    for name, (sim, human) in _sides(people).items():
        score = realism_score.prepare(sim, human)
        for _ in range(20):
            i_sim, i_human = rng.integers(len(sim), size=len(sim)), rng.integers(len(human), size=len(human))
            got = score(i_sim, i_human)
            want = realism_score([sim[i] for i in i_sim], [human[j] for j in i_human])
            assert _same(got, want), name


def test_realism_interval_equals_the_interval_of_the_resampled_session_lists(people):
    def from_lists(a, b):  # no ``prepare``: the bootstrap rebuilds every resample from its lists
        return realism_score(a, b)

    for name, (sim, human) in _sides(people).items():
        want = bootstrap_ci_two_sample(sim, human, from_lists, n_resamples=60, seed=3, centred=True, bounds=(0.0, 1.0))
        assert _same(realism_ci(sim, human, n_resamples=60, seed=3), want), name
        # what the leaderboard calls: the registered realism function itself
        got = bootstrap_ci_two_sample(sim, human, realism_score, n_resamples=60, seed=3, centred=True, bounds=(0.0, 1.0))
        assert _same(got, want), name


def test_the_undefined_components_leave_the_score_defined_or_nan_as_before(people):
    sides = _sides(people)
    sim, human = sides["no feedback on one side"]
    report = realism_report(sim, human)
    assert math.isnan(report["ks_timing_feedback"]) and math.isnan(report["ks_feedback_gap"])
    assert not math.isnan(realism_ci(sim, human, n_resamples=20)["low"])
    sim, human = sides["no Done session on one side"]
    assert math.isnan(realism_report(sim, human)["ks_time_to_completion"])
    sim, human = sides["no pooled values at all"]
    assert all(math.isnan(realism_report(sim, human)[k]) for k in ("ks_timing_demonstration", "ks_feedback_gap"))


def test_rank_confidence_equals_ranking_the_resampled_session_lists(people):
    sides = _sides(people)
    synthetic, human = sides["synthetic"]
    teachers = [synthetic[:120], sides["no feedback on one side"][0], [], sides["no Done session on one side"][0],
                list(human), sides["a lone session"][0]]
    got = rank_confidence(teachers, human, n_resamples=40, seed=5)
    assert _same(got, _reference_rank_confidence(teachers, human, n_resamples=40, seed=5))
    real_sim, real_human = sides["real"]
    teachers = [real_sim[:100], real_sim[100:], real_human[::2]]
    got = rank_confidence(teachers, real_human, n_resamples=30, seed=0)
    assert _same(got, _reference_rank_confidence(teachers, real_human, n_resamples=30, seed=0))
    # no human session: every resampled score is NaN, as before
    assert _same(rank_confidence(teachers, [], n_resamples=5), _reference_rank_confidence(teachers, [], n_resamples=5, seed=0))


def test_human_ceiling_equals_the_ceiling_of_the_split_session_lists(people):
    for name, (sim, human) in _sides(people).items():
        if len(human) < 4:
            continue
        got = human_ceiling(human, len(sim), n_splits=50, seed=2)
        assert _same(got, _reference_ceiling(human, len(sim), n_splits=50, seed=2)), name
