"""The classifier test's bin edges, as scikit-learn computes them, in one weighted-percentile call.

``HistGradientBoostingClassifier.fit(X, y, sample_weight=w)`` bins every feature at weighted
quantiles (scikit-learn >= 1.8). Its ``_find_binning_thresholds`` asks
``sklearn.utils.stats._weighted_percentile`` for the 254 edges one at a time, and each call sorts
the column and sums its weights again: in a profile of the hirl-v3 leaderboard 546 of 735 s of
the classifier test's fitting went there. ``_weighted_percentile`` takes all the ranks in one call
and returns the same numbers (it sorts and sums once); :func:`find_thresholds` prepares the column
exactly as scikit-learn does (missing values and zero weights dropped, the same ``argsort``) and
makes that one call. :func:`weighted_binning` swaps it in for the fits inside its ``with`` block;
tests/test_realism_c2st.py checks the edges equal scikit-learn's on weighted, tied, missing and
few-valued columns, and the published leaderboards rebuild byte for byte with it.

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


def find_thresholds(col_data: np.ndarray, max_bins: int, sample_weight: np.ndarray | None = None) -> np.ndarray:
    """The bin edges of one feature column, equal to scikit-learn's ``_find_binning_thresholds``."""
    from sklearn.ensemble._hist_gradient_boosting.common import ALMOST_INF
    from sklearn.utils.stats import _weighted_percentile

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
    edges = np.unique(_weighted_percentile(values, weights, ranks, average=True))  # sorted; duplicates dropped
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
