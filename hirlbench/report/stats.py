"""Interval estimates and teacher-vs-human tests (docs/metrics-and-leaderboard.md).

Every aggregate is reported with a percentile bootstrap CI from a fixed seed; the seed, the number
of resamples and the method travel with the numbers. Tests follow the paper: Mann–Whitney U for
continuous or count outcomes, Fisher's exact test for success (Done / Time).
"""

from __future__ import annotations

import math
from typing import Any, Callable, Sequence

import numpy as np

NAN = float("nan")
# resample in chunks so that one chunk holds at most this many values (memory stays small for large n)
_CHUNK_VALUES = 2_000_000


def _clean(values: Any) -> np.ndarray:
    a = np.asarray(values, dtype=float).ravel()
    return a[~np.isnan(a)]


def _interval(stats: np.ndarray, confidence: float) -> tuple[float, float]:
    stats = stats[~np.isnan(stats)]
    if stats.size == 0:
        return NAN, NAN
    tail = 100.0 * (1.0 - confidence) / 2.0
    low, high = np.percentile(stats, [tail, 100.0 - tail])
    return float(low), float(high)


def _check(confidence: float, n_resamples: int) -> None:
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be between 0 and 1, got {confidence!r}")
    if n_resamples < 1:
        raise ValueError(f"n_resamples must be at least 1, got {n_resamples!r}")


def _apply(statistic: Callable[..., Any], samples: np.ndarray) -> np.ndarray:
    """``statistic`` of every row of ``samples``: one vectorised call when it takes ``axis``."""
    try:
        out = np.asarray(statistic(samples, axis=1), dtype=float)
        if out.shape == (samples.shape[0],):
            return out
    except TypeError:
        pass
    return np.array([statistic(row) for row in samples], dtype=float)


def bootstrap_ci(
    values: Sequence[float] | np.ndarray,
    statistic: Callable[..., Any] = np.mean,
    confidence: float = 0.95,
    n_resamples: int = 2000,
    seed: int = 0,
) -> dict[str, Any]:
    """Percentile bootstrap CI of ``statistic(values)``, NaNs dropped.

    Returns ``estimate``, ``low``, ``high``, ``n`` (values kept), ``n_resamples``, ``seed`` and
    ``method``. With no value everything is NaN; with one value ``low == high == estimate``.
    ``statistic`` is called once on an (n_resamples, n) array with ``axis=1`` when it accepts that
    (``np.mean``, ``np.median``, ...), else once per resample.
    """
    _check(confidence, n_resamples)
    x = _clean(values)
    n = int(x.size)
    out = {"n": n, "n_resamples": int(n_resamples), "seed": int(seed), "method": "percentile bootstrap"}
    if n == 0:
        return {"estimate": NAN, "low": NAN, "high": NAN, **out}
    estimate = float(statistic(x))
    if n == 1:
        return {"estimate": estimate, "low": estimate, "high": estimate, **out}
    rng = np.random.default_rng(seed)
    rows = max(1, _CHUNK_VALUES // n)
    parts = []
    for start in range(0, n_resamples, rows):
        idx = rng.integers(0, n, size=(min(rows, n_resamples - start), n))
        parts.append(_apply(statistic, x[idx]))
    low, high = _interval(np.concatenate(parts), confidence)
    return {"estimate": estimate, "low": low, "high": high, **out}


def bootstrap_ci_two_sample(
    a: Sequence[Any],
    b: Sequence[Any],
    statistic: Callable[[list, list], float],
    *,
    confidence: float = 0.95,
    n_resamples: int = 200,
    seed: int = 0,
    centred: bool = False,
    bounds: tuple[float, float] | None = None,
) -> dict[str, Any]:
    """Bootstrap CI of ``statistic(a, b)``, resampling the items of both sides.

    For statistics of two groups of sessions, such as the realism score (simulated vs human):
    each resample draws ``len(a)`` items of ``a`` and ``len(b)`` of ``b`` with replacement, so
    whole sessions are resampled and the within-session structure is kept. Returns ``estimate``,
    ``low``, ``high``, ``n_a``, ``n_b``, ``n_resamples``, ``seed``, ``method``; resamples where
    the statistic is NaN are left out, and an empty side gives a NaN interval.

    ``centred=True`` shifts the percentile interval by (estimate − median of the resampled
    statistics), keeping its width and skew but anchoring it at the estimate. Use it for
    statistics that resampling biases: a KS statistic between two resamples (with their
    duplicated sessions) is larger on average than between the two samples, so the plain
    percentile interval of ``1 − KS`` sits below, often entirely below, its own estimate.
    ``bounds`` clips the interval to the statistic's range.

    A ``statistic`` may carry ``statistic.prepare(a, b)``, returning ``f(idx_a, idx_b)`` equal to
    ``statistic([a[i] for i in idx_a], [b[j] for j in idx_b])`` from the two index arrays of a
    resample: the items are then read once, not rebuilt for every resample (the realism score does
    this). The resamples and the result are the same either way.
    """
    _check(confidence, n_resamples)
    a, b = list(a), list(b)
    out = {
        "n_a": len(a),
        "n_b": len(b),
        "n_resamples": int(n_resamples),
        "seed": int(seed),
        "method": ("centred " if centred else "") + "percentile bootstrap, both sides resampled",
    }
    estimate = float(statistic(a, b)) if a and b else NAN
    if not a or not b or math.isnan(estimate):
        return {"estimate": estimate, "low": NAN, "high": NAN, **out}
    rng = np.random.default_rng(seed)
    idx_a = rng.integers(0, len(a), size=(n_resamples, len(a)))
    idx_b = rng.integers(0, len(b), size=(n_resamples, len(b)))
    prepare = getattr(statistic, "prepare", None)
    if prepare is not None:
        resampled = prepare(a, b)
    else:
        def resampled(ia: np.ndarray, ib: np.ndarray) -> float:
            return statistic([a[i] for i in ia], [b[j] for j in ib])
    stats = np.array([resampled(ia, ib) for ia, ib in zip(idx_a, idx_b)], dtype=float)
    low, high = _interval(stats, confidence)
    if centred and not math.isnan(low):
        shift = estimate - float(np.median(stats[~np.isnan(stats)]))
        low, high = low + shift, high + shift
    if bounds is not None and not math.isnan(low):
        low, high = min(max(low, bounds[0]), bounds[1]), min(max(high, bounds[0]), bounds[1])
    return {"estimate": estimate, "low": low, "high": high, **out}


def mann_whitney(sim: Sequence[float] | np.ndarray, human: Sequence[float] | np.ndarray) -> dict[str, Any]:
    """Two-sided Mann–Whitney U test of ``sim`` vs ``human`` (NaNs dropped; NaN result if a side is empty)."""
    from scipy.stats import mannwhitneyu

    x, y = _clean(sim), _clean(human)
    out = {"n_sim": int(x.size), "n_human": int(y.size)}
    if x.size == 0 or y.size == 0:
        return {"statistic": NAN, "p_value": NAN, **out}
    res = mannwhitneyu(x, y, alternative="two-sided")
    return {"statistic": float(res.statistic), "p_value": float(res.pvalue), **out}


def fisher_success(sim_done: int, sim_total: int, human_done: int, human_total: int) -> dict[str, float]:
    """Fisher's exact test (two-sided) of Done/Time counts, simulated vs human.

    ``odds_ratio`` is (sim Done / sim Time) / (human Done / human Time), possibly inf or NaN;
    both values are NaN when a side has no session.
    """
    from scipy.stats import fisher_exact

    for name, done, total in (("sim", sim_done, sim_total), ("human", human_done, human_total)):
        if not 0 <= done <= total:
            raise ValueError(f"{name}_done must be between 0 and {name}_total, got {done} of {total}")
    if sim_total == 0 or human_total == 0:
        return {"odds_ratio": NAN, "p_value": NAN}
    table = [[sim_done, sim_total - sim_done], [human_done, human_total - human_done]]
    res = fisher_exact(table, alternative="two-sided")
    return {"odds_ratio": float(res.statistic), "p_value": float(res.pvalue)}
