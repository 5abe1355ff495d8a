"""Calibrated probabilities, tuned decision rules and per-person effects of decision models.

The parts a learned teacher's model shares with its compiled form (:mod:`hirlbench.fit.compile`) and
its deployment (:mod:`hirlbench.fit.deploy`): the same functions run in all three, so the compiled
model's probabilities and labels are the fitted model's bit for bit.

- :class:`ProbabilityCalibrator`: multinomial ("vector") scaling of the three label
  probabilities, ``softmax(log(P) @ A.T + c)``, fitted on out-of-fold probabilities of inner
  participant folds (Guo et al. 2017, "On calibration of modern neural networks", the matrix /
  vector scaling family; here a multinomial logistic regression on the log-probabilities).
- :func:`weighted_labels` / :func:`staged_labels`: the decision rules, ``argmax(P * w)`` and the
  paper's staged rule with thresholds (intervene iff ``1 - P[none] >= t1``, then demonstration
  iff ``P[demo] / (P[demo] + P[feedback]) >= t2``); :func:`tune_weights` /
  :func:`tune_thresholds` choose ``w`` / ``(t1, t2)`` maximising macro-F1 on given rows.
- :func:`personalise`: a person's random effects (shifts of the log-odds of "intervene" and of
  "demonstration | intervene") applied to population probabilities.
- :func:`inner_folds`: the inner participant folds the fitting uses.

The calibration map and the decision rules are numba functions over rows (:func:`calibrate_rows`,
:func:`rule_labels`), one row at a time in a fixed order of operations: a row's numbers do not
depend on how many rows are computed with it (NumPy's matrix product, a BLAS call, rounds a row
differently in a batch than alone: measured on 2% of rows), and the compiled model's fused
kernel (:mod:`hirlbench.fit.kernel`) calls the same functions, so its labels are the fitted
model's bit for bit.
"""

from __future__ import annotations

from typing import Any, Sequence

import numba
import numpy as np

#: probabilities are clipped to [CLIP, 1 - CLIP] before a log or a logit
CLIP = 1e-6
#: candidate class weights of the demonstration and feedback labels (none has weight 1)
WEIGHT_GRID: np.ndarray = np.geomspace(1.0, 60.0, 24)
#: candidate thresholds of "intervene" (t1) and of "demonstration | intervene" (t2)
T1_GRID: np.ndarray = np.geomspace(0.02, 0.6, 30)
T2_GRID: np.ndarray = np.linspace(0.05, 0.95, 19)


def _log(P: np.ndarray) -> np.ndarray:
    return np.log(np.clip(P, CLIP, 1.0))


def _logit(p: np.ndarray) -> np.ndarray:
    p = np.clip(p, CLIP, 1.0 - CLIP)
    return np.log(p) - np.log1p(-p)


def _sigmoid(z: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-z))


#: the decision rules' codes in :func:`rule_labels`
WEIGHTED, STAGED = 0, 1


@numba.njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def calibrate_rows(P, present, coef, intercept, out):
    """``out[r] = softmax(log(clip(P[r, present])) @ coef.T + intercept)`` over the labels ``present``
    (at least two; the others get 0), row by row: each row's sums in the order of ``present``."""
    k = present.shape[0]
    z = np.empty(k)
    for r in range(P.shape[0]):
        for c in range(out.shape[1]):
            out[r, c] = 0.0
        for i in range(k):
            acc = 0.0
            for j in range(k):
                p = P[r, present[j]]
                p = CLIP if p < CLIP else (1.0 if p > 1.0 else p)
                acc += np.log(p) * coef[i, j]
            z[i] = acc + intercept[i]
        m = z[0]
        for i in range(1, k):
            if z[i] > m:
                m = z[i]
        s = 0.0
        for i in range(k):
            z[i] = np.exp(z[i] - m)
            s += z[i]
        for i in range(k):
            out[r, present[i]] = z[i] / s


@numba.njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def rule_label(p0, p1, p2, kind, values):
    """One row's label by a decision rule: WEIGHTED ``argmax(P * values)`` (first maximum), or
    STAGED: none unless ``1 - p0 >= values[0]``, then demonstration iff ``p1 >= values[1] * (p1 + p2)``."""
    if kind == STAGED:
        if not (1.0 - p0 >= values[0]):
            return 0
        return 1 if p1 >= values[1] * (p1 + p2) else 2
    a, b, c = p0 * values[0], p1 * values[1], p2 * values[2]
    if a >= b and a >= c:
        return 0
    return 1 if b >= c else 2


@numba.njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def rule_labels(P, kind, values, labels):
    """:func:`rule_label` of every row of ``P`` into ``labels``."""
    for r in range(P.shape[0]):
        labels[r] = rule_label(P[r, 0], P[r, 1], P[r, 2], kind, values)


class ProbabilityCalibrator:
    """Multinomial scaling of three-label probabilities: ``softmax(log(P) @ coef.T + intercept)``.

    ``C`` is the inverse L2 strength of the logistic regression fitted on ``log(P)``; with enough
    rows it hardly matters (9 + 3 numbers are fitted). It is fitted over the labels present
    among its rows (``present_``): a label missing there keeps probability 0, and with a single
    label present the calibrated answer is that label. ``transform`` is :func:`calibrate_rows`,
    which the compiled model's kernel calls too, so both get the same numbers.
    """

    def __init__(self, C: float = 10.0):
        self.C = C

    def fit(self, P: np.ndarray, y: np.ndarray) -> "ProbabilityCalibrator":
        """Fit on out-of-fold probabilities ``P`` (n, 3) and their labels ``y`` (codes 0..2)."""
        from sklearn.linear_model import LogisticRegression

        y = np.asarray(y)
        self.present_ = np.unique(y).astype(np.int64)
        if len(self.present_) < 2:
            self.coef_, self.intercept_ = np.zeros((len(self.present_), 0)), np.zeros(len(self.present_))
            return self
        Z = _log(np.asarray(P, dtype=float)[:, self.present_])
        model = LogisticRegression(C=self.C, max_iter=2000).fit(Z, y)
        coef = np.asarray(model.coef_, dtype=np.float64)
        intercept = np.asarray(model.intercept_, dtype=np.float64)
        if len(self.present_) == 2:  # scikit-learn's binary form: one row for the second class
            coef, intercept = np.vstack([np.zeros_like(coef), coef]), np.concatenate([[0.0], intercept])
        self.coef_, self.intercept_ = coef, intercept
        return self

    def transform(self, P: np.ndarray) -> np.ndarray:
        """Calibrated probabilities of the rows of ``P`` (each row sums to 1)."""
        P = np.ascontiguousarray(P, dtype=np.float64)
        out = np.zeros((len(P), 3))
        if len(self.present_) == 1:
            out[:, self.present_[0]] = 1.0
            return out
        calibrate_rows(P, *self.args, out)
        return out

    @property
    def args(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(present, coef, intercept)`` as :func:`calibrate_rows` takes them (contiguous)."""
        return (np.ascontiguousarray(self.present_, dtype=np.int64), np.ascontiguousarray(self.coef_, dtype=np.float64),
                np.ascontiguousarray(self.intercept_, dtype=np.float64))


def _mean_class_f1(y: np.ndarray, pred: np.ndarray) -> float:
    """Macro-F1 over the three labels (F1 0 for a label neither true nor predicted), as scikit-learn's."""
    f1 = []
    for k in range(3):
        tp = np.sum((pred == k) & (y == k))
        denom = np.sum(pred == k) + np.sum(y == k)
        f1.append(2.0 * tp / denom if denom else 0.0)
    return float(np.mean(f1))


def _labels_by(P: np.ndarray, kind: int, values: Sequence[float]) -> np.ndarray:
    P = np.ascontiguousarray(P, dtype=np.float64)
    labels = np.empty(len(P), dtype=np.int64)
    rule_labels(P, kind, np.ascontiguousarray(values, dtype=np.float64), labels)
    return labels


def weighted_labels(P: np.ndarray, weights: Sequence[float]) -> np.ndarray:
    """``argmax(P * weights)`` per row (ties to the lower label)."""
    return _labels_by(P, WEIGHTED, weights)


def staged_labels(P: np.ndarray, thresholds: Sequence[float]) -> np.ndarray:
    """The staged rule on three-label probabilities: none unless ``1 - P[none] >= t1``; then
    demonstration iff ``P[demo] >= t2 * (P[demo] + P[feedback])``, else feedback."""
    return _labels_by(P, STAGED, thresholds)


def tune_weights(P: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The weights ``[1, w_demo, w_feedback]`` (from :data:`WEIGHT_GRID`) maximising macro-F1 of
    :func:`weighted_labels` on ``(P, y)``; the first best in grid order."""
    best, best_w = -1.0, np.ones(3)
    for a in WEIGHT_GRID:
        for b in WEIGHT_GRID:
            w = np.array([1.0, a, b])
            score = _mean_class_f1(y, weighted_labels(P, w))
            if score > best:
                best, best_w = score, w
    return best_w


def tune_thresholds(P: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The thresholds ``(t1, t2)`` (from :data:`T1_GRID` x :data:`T2_GRID`) maximising macro-F1
    of :func:`staged_labels` on ``(P, y)``; the first best in grid order."""
    best, best_t = -1.0, np.array([0.5, 0.5])
    for t1 in T1_GRID:
        for t2 in T2_GRID:
            t = np.array([t1, t2])
            score = _mean_class_f1(y, staged_labels(P, t))
            if score > best:
                best, best_t = score, t
    return best_t


def personalise(P: np.ndarray, effects: np.ndarray) -> np.ndarray:
    """Population probabilities ``P`` (n, 3) shifted by per-row person effects ``(b1, b2)`` (n, 2):
    ``p1 = sigmoid(logit(1 - P[none]) + b1)``, ``p2 = sigmoid(logit(P[demo] / (P[demo] + P[fb])) + b2)``,
    returned as ``[1 - p1, p1 p2, p1 (1 - p2)]``; probabilities that are exactly 0 or 1 stay so."""
    P = np.asarray(P, dtype=np.float64)
    effects = np.asarray(effects, dtype=np.float64)
    q1 = 1.0 - P[:, 0]
    p1 = _sigmoid(_logit(q1) + effects[:, 0])
    inter = P[:, 1] + P[:, 2]
    share = np.divide(P[:, 1], inter, out=np.full(len(P), 0.5), where=inter > 0)
    p2 = _sigmoid(_logit(share) + effects[:, 1])
    # a probability the population model gives as exactly 0 or 1 (a label never seen) stays so
    p1 = np.where(q1 <= 0.0, 0.0, np.where(q1 >= 1.0, 1.0, p1))
    p2 = np.where(P[:, 1] <= 0.0, 0.0, np.where(P[:, 2] <= 0.0, 1.0, p2))
    return np.column_stack([1.0 - p1, p1 * p2, p1 * (1.0 - p2)])


def person_offset(q: np.ndarray, hits: np.ndarray, prior_sd: float) -> float:
    """The log-odds shift ``b`` of one person: the MAP of ``sum log Bernoulli(hits | sigmoid(logit(q) + b))``
    with a ``Normal(0, prior_sd)`` prior (Newton steps; 0 without rows)."""
    if len(q) == 0:
        return 0.0
    z = _logit(np.asarray(q, dtype=np.float64))
    hits = np.asarray(hits, dtype=np.float64)
    b = 0.0
    for _ in range(50):
        p = _sigmoid(z + b)
        grad = np.sum(hits - p) - b / prior_sd**2
        hess = -np.sum(p * (1.0 - p)) - 1.0 / prior_sd**2
        step = grad / hess
        b -= step
        if abs(step) < 1e-10:
            break
    return float(b)


def inner_folds(groups: np.ndarray | None, n_rows: int, k: int, seed: Any) -> list[np.ndarray]:
    """``k`` boolean masks of held-out rows: by group (participant) when ``groups`` is given (groups
    shuffled with ``seed`` and dealt round-robin), else ``k`` contiguous blocks of rows (rows of one
    session stay together when the rows are in session order). Every row is held out once."""
    if k < 2:
        raise ValueError(f"inner folds must be at least 2, got {k}")
    if groups is None:
        edges = np.linspace(0, n_rows, k + 1).astype(int)
        out = []
        for a, b in zip(edges[:-1], edges[1:]):
            mask = np.zeros(n_rows, dtype=bool)
            mask[a:b] = True
            out.append(mask)
        return out
    groups = np.asarray(groups).astype(str)
    if len(groups) != n_rows:
        raise ValueError(f"groups must give one participant per row ({n_rows}), got {len(groups)}")
    ids = np.array(sorted(set(groups.tolist())))
    if len(ids) < 2:
        raise ValueError(f"inner folds need at least 2 participants among the training rows, got {len(ids)}")
    k = min(k, len(ids))  # a small study: one inner fold per participant
    rng = np.random.default_rng(0 if seed is None else seed)
    order = ids[rng.permutation(len(ids))]
    return [np.isin(groups, order[i::k]) for i in range(k)]


def person_mixture(P: np.ndarray, effects: np.ndarray) -> np.ndarray:
    """``mean_j personalise(P, effects[j])``: the probabilities of a person drawn at random from the
    people whose effects are ``effects`` (people, 2)."""
    P = np.asarray(P, dtype=np.float64)
    out = np.zeros_like(P)
    for b in np.asarray(effects, dtype=np.float64):
        out += personalise(P, np.broadcast_to(b, (len(P), 2)))
    return out / len(effects)
