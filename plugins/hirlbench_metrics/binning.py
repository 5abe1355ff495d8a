"""The classifier test's bin edges, as scikit-learn computes them, in one weighted-percentile call.

``HistGradientBoostingClassifier.fit(X, y, sample_weight=w)`` bins every feature at weighted
quantiles (scikit-learn >= 1.8). Its ``_find_binning_thresholds`` asks
``sklearn.utils.stats._weighted_percentile`` for the 254 edges one at a time, and each call sorts
the column and sums its weights again: in a profile of the hirl-v3 leaderboard 546 of 735 s of
the classifier test's fitting went there. ``_weighted_percentile`` takes all the ranks in one call
(it sorts and sums once), but still walks the ranks in a Python loop of array-API calls (about
0.4 ms a rank, 0.1 s a column: 7 of a small run's 16 s of leaderboard). :func:`averaged_percentiles`
is that function's arithmetic for one column and many ranks with the loop vectorised: the same
sort, cumulative sum, ``searchsorted`` and averaging, element by element, so the same bits.
:func:`find_thresholds` prepares the column exactly as scikit-learn does (missing values and zero
weights dropped, the same ``argsort``) and makes that one call. :func:`weighted_binning` swaps it in
for the fits inside its ``with`` block; tests/test_realism_c2st.py checks the percentiles equal
``_weighted_percentile``'s and the edges scikit-learn's on weighted, tied, missing and few-valued
columns, and the published leaderboards rebuild byte for byte with it.

Where the installed scikit-learn bins differently (before 1.8: no weights in the binning),
:func:`weighted_binning` changes nothing.
"""

from __future__ import annotations

import functools
import inspect
import threading
from contextlib import contextmanager
from typing import Iterator

import numpy as np

_LOCK = threading.Lock()
_ACTIVE = 0
_ORIGINAL = None


def _module():
    from sklearn.ensemble._hist_gradient_boosting import binning

    return binning


@functools.cache  # asked once a fit; the installed scikit-learn does not change
def supported() -> bool:
    """Whether the installed scikit-learn bins with weights through ``_weighted_percentile`` (>= 1.8)."""
    try:
        binning = _module()
        from sklearn.utils.stats import _weighted_percentile
    except ImportError:
        return False
    fn = getattr(binning, "_find_binning_thresholds", None)
    return (fn is not None and "sample_weight" in inspect.signature(fn).parameters
            and "average" in inspect.signature(_weighted_percentile).parameters)


def averaged_percentiles(values: np.ndarray, weights: np.ndarray, ranks: np.ndarray) -> np.ndarray:
    """``sklearn.utils.stats._weighted_percentile(values, weights, ranks, average=True)`` of a 1-D
    float64 column without missing values or zero weights (what :func:`find_thresholds` passes),
    every rank at once: the same operations in the same order, so the same numbers."""
    if not (len(values) and values.ndim == 1 and values.dtype == np.float64 and weights.dtype == np.float64
            and ranks.dtype == np.float64) or np.isnan(values).any() or not (weights != 0).all():
        raise ValueError("averaged_percentiles takes 1-D float64 columns without NaN or zero weights")
    order = np.argsort(values.reshape(-1, 1), axis=0)[:, 0]  # scikit-learn's argsort (stable=False)
    cdf = np.cumsum(weights[order])
    adjusted = ranks / 100 * cdf[-1]
    zero = adjusted == 0  # a leading zero rank moves just above 0, as scikit-learn does (#20528)
    adjusted[zero] = np.nextafter(adjusted[zero], adjusted[zero] + 1)
    last = len(values) - 1
    at = np.clip(np.searchsorted(cdf, adjusted), 0, last)
    above = (cdf[at] - adjusted) > np.finfo(np.float64).eps
    low, high = values[order[at]], values[order[np.clip(at + 1, 0, last)]]
    return np.where(above, low, (low + high) / 2)


def find_thresholds(col_data: np.ndarray, max_bins: int, sample_weight: np.ndarray | None = None) -> np.ndarray:
    """The bin edges of one feature column, equal to scikit-learn's ``_find_binning_thresholds``."""
    from sklearn.ensemble._hist_gradient_boosting.common import ALMOST_INF

    original = _ORIGINAL or _module()._find_binning_thresholds  # scikit-learn's, installed or not
    if sample_weight is None:  # scikit-learn's own unweighted path is already one call
        return original(col_data, max_bins, sample_weight)
    keep = ~np.isnan(col_data)
    values, weights = col_data[keep], sample_weight[keep]
    nonzero = weights != 0
    values, weights = values[nonzero], weights[nonzero]
    order = np.argsort(values)
    values, weights = values[order], weights[order]
    if len(np.unique(values)) <= max_bins:  # few values: midpoints (scikit-learn's own path, no percentiles)
        return original(col_data, max_bins, sample_weight)
    ranks = np.linspace(0, 100, num=max_bins + 1)[1:-1]
    edges = np.unique(averaged_percentiles(values, weights, ranks))  # sorted; duplicates dropped
    return np.clip(edges, None, ALMOST_INF)


@contextmanager
def weighted_binning() -> Iterator[None]:
    """Within the block, histogram gradient boosting bins weighted columns with :func:`find_thresholds`
    (the same edges, one percentile call a column). Safe across threads: the first block to enter
    installs it, the last to leave puts scikit-learn's function back."""
    global _ACTIVE, _ORIGINAL
    if not supported():
        yield
        return
    binning = _module()
    with _LOCK:
        if _ACTIVE == 0:
            _ORIGINAL = binning._find_binning_thresholds
            binning._find_binning_thresholds = find_thresholds
        _ACTIVE += 1
    try:
        yield
    finally:
        with _LOCK:
            _ACTIVE -= 1
            if _ACTIVE == 0:
                binning._find_binning_thresholds = _ORIGINAL
