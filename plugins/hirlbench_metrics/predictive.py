"""Predictive metrics: how well a decision model predicts the human labels (y_true, y_pred).

Labels are the codes 0 none, 1 demonstration, 2 feedback. ``hirlbench.fit.evaluate.scores`` calls
these registered functions for every predictive record, so the records and the registry share one
definition of each.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

#: the label codes every predictive metric scores over (none, demonstration, feedback)
N_LABELS = 3


def confusion(y_true: Sequence[int], y_pred: Sequence[int]) -> np.ndarray:
    """The 3 x 3 confusion counts: rows true label, columns predicted label."""
    y, p = np.asarray(y_true, dtype=int), np.asarray(y_pred, dtype=int)
    return np.bincount(y * N_LABELS + p, minlength=N_LABELS * N_LABELS).reshape(N_LABELS, N_LABELS)


def f1_per_label(y_true: Sequence[int], y_pred: Sequence[int]) -> np.ndarray:
    """F1 of each of the three labels, ``2 tp / (2 tp + fp + fn)``; 0 for a label neither true nor predicted."""
    cm = confusion(y_true, y_pred).astype(float)
    tp = np.diag(cm)
    denom = cm.sum(axis=0) + cm.sum(axis=1)
    return np.divide(2 * tp, denom, out=np.zeros(N_LABELS), where=denom > 0)


def macro_f1(y_true: Sequence[int], y_pred: Sequence[int]) -> float:
    """Unweighted mean of the F1 of all three labels, a label absent from both sides counting 0.

    Over all three (not only the labels present) so that a model never predicting a rare label
    scores the same on every test split; it equals scikit-learn's
    ``f1_score(y_true, y_pred, labels=[0, 1, 2], average="macro", zero_division=0)`` to the bit.
    """
    if len(y_true) == 0:
        return float("nan")
    return float(np.mean(f1_per_label(y_true, y_pred)))


def balanced_accuracy(y_true: Sequence, y_pred: Sequence) -> float:
    """Mean per-class recall over the classes in y_true (chance level = 1 / number of classes)."""
    import warnings

    from sklearn.metrics import balanced_accuracy_score

    if len(y_true) == 0:
        return float("nan")
    with warnings.catch_warnings():  # a class predicted but absent from y_true warns; the value is defined
        warnings.simplefilter("ignore")
        return float(balanced_accuracy_score(y_true, y_pred))
