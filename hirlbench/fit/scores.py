"""Scores of stated decision distributions (docs/metrics-and-leaderboard.md, "decision_nll").

One function computes the per-decision negative log-likelihood wherever hirlbench reports it: the
leaderboard's ``decision_nll`` column and ``hirlbench evaluate``'s ``nll``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

N_LABELS = 3  #: 0 none, 1 demonstration, 2 feedback
NLL_FLOOR = 1e-12  #: probabilities are clipped here before the log


def decision_nll(proba: Any, y: Any) -> float:
    """Mean negative log-likelihood (nats) per decision of the observed labels: ``-mean(log P[i, y_i])``.

    ``proba``: (n, 3) probabilities of none / demonstration / feedback (used as given); ``y``: the
    n observed label codes 0..2. Probabilities are clipped at 1e-12. NaN for no decisions.
    """
    P = np.asarray(proba, dtype=float)
    y = np.asarray(y, dtype=np.int64).ravel()
    if P.ndim != 2 or P.shape[1] != N_LABELS or len(P) != len(y):
        raise ValueError(f"decision_nll needs (n, 3) probabilities and n labels, got {P.shape} and {y.shape}")
    if len(y) == 0:
        return float("nan")
    if y.min() < 0 or y.max() >= N_LABELS:
        raise ValueError(f"decision_nll labels must be 0, 1 or 2, got {sorted(set(y.tolist()))}")
    p = np.clip(P[np.arange(len(y)), y], NLL_FLOOR, 1.0)
    return float(-np.mean(np.log(p)))


def brier(proba: Any, y: Any) -> float:
    """Multi-class Brier score: mean over decisions of ``sum_k (P[i, k] - [y_i == k])**2`` (0..2; lower
    is better), ``hirlbench evaluate``'s ``brier``. Same inputs and checks as :func:`decision_nll`."""
    P = np.asarray(proba, dtype=float)
    y = np.asarray(y, dtype=np.int64).ravel()
    if P.ndim != 2 or P.shape[1] != N_LABELS or len(P) != len(y):
        raise ValueError(f"brier needs (n, 3) probabilities and n labels, got {P.shape} and {y.shape}")
    if len(y) == 0:
        return float("nan")
    if y.min() < 0 or y.max() >= N_LABELS:
        raise ValueError(f"brier labels must be 0, 1 or 2, got {sorted(set(y.tolist()))}")
    return float(np.mean(np.sum((P - np.eye(N_LABELS)[y]) ** 2, axis=1)))


def label_shares(y: Any) -> np.ndarray:
    """The share of each label code among ``y``: the ``constant_rate`` baseline's probabilities."""
    y = np.asarray(y, dtype=np.int64).ravel()
    if len(y) == 0:
        raise ValueError("label shares of no rows are undefined")
    return np.bincount(y, minlength=N_LABELS)[:N_LABELS] / len(y)


def valence_nll(p_positive: Any, values: Any) -> float:
    """Mean negative log-likelihood (nats) per feedback signal of the observed signs:
    ``-mean(log P(v_i))`` with ``P(+1) = p_positive[i]``, ``P(-1) = 1 - p_positive[i]``.

    ``values``: the observed +1 / -1. Probabilities are clipped at 1e-12. NaN for no signals.
    """
    p = np.asarray(p_positive, dtype=float).ravel()
    v = np.asarray(values, dtype=np.int64).ravel()
    if len(p) != len(v):
        raise ValueError(f"valence_nll needs one probability per signal, got {p.shape} and {v.shape}")
    if len(v) == 0:
        return float("nan")
    if not np.isin(v, (-1, 1)).all():
        raise ValueError(f"valence_nll signs must be +1 or -1, got {sorted(set(v.tolist()))}")
    q = np.clip(np.where(v > 0, p, 1.0 - p), NLL_FLOOR, 1.0)
    return float(-np.mean(np.log(q)))
