"""Exact numba traversal of fitted scikit-learn forests and trees (used by :mod:`hirlbench.fit.compile`).

:class:`ForestKernel` holds a compact copy of every tree's ``tree_`` arrays, all trees in one
array of 8-byte nodes: an int32 key of the threshold (:func:`float_keys`, order-preserving) and
the right child packed with the feature index; the left child of node ``i`` is ``i + 1``
(scikit-learn's depth-first order, asserted; trees grown best-first are renumbered). A leaf's
key is ``LEAF_KEY + v`` with ``v`` its row in a table of the forest's distinct ``tree_.value``
rows (class fractions, bit for bit; an unpruned forest has a few dozen): below every finite
float32's key, so a leaf points right at itself and a walk step is branch-free, and the row is
read from the node the walk already stands on (31 rows for the 219 k leaves of the default
balanced_rf, 744 bytes where a value row per node took 10.5 MB). 8 walks advance in
lock-step until all 8 stand on leaves: 8 rows through one tree in a batch (every row through a
tree before the next tree, which stays in cache), 8 trees for a single row. Memory latency of
the unpruned trees (about a million nodes per 100-tree forest) is what limits the walk. A batch
walks each distinct row once (:func:`_distinct`, a hash of the rows' keys): in a lock-step step
many sessions stand in the same situation.
Labels need fewer trees than probabilities: :meth:`ForestKernel.decide` stops a row's walk once
its argmax is certain (the leading class ahead by more than the remaining trees can add), and
:func:`layered_decide` answers a layered model's labels in one call: stage 1 stops early for a
row once "none" is certain, stage 2 runs only on the rows stage 1 leaves open.

The probabilities are scikit-learn's ``predict_proba`` bit for bit:

- scikit-learn casts X to float32 and compares ``x <= threshold`` in float64; for a float32
  ``x`` that is ``x <= t32`` with ``t32`` the threshold rounded *down* to float32, which is
  what is stored;
- a tree's probabilities are its leaf's ``tree_.value`` row (class fractions since
  scikit-learn 1.4; asserted at build);
- a forest adds the trees' rows in ``estimators_`` order into zeros and divides by the number
  of trees, as ``ForestClassifier.predict_proba`` does with ``n_jobs=1``.

Numba's cache goes to its own directory (:func:`cache_dir`), because LLVM's x86 cmov
converter is switched off process-wide for these kernels (it turns the branch-free child
selection back into a branch, about 3x slower in a batch) and numba's cache key does not
include LLVM options.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

#: walks advanced in lock-step (rows of a batch, or trees for a single row)
LANES = 8

#: a leaf's key is LEAF_KEY + its row in the forest's table of distinct value rows: below the key
#: of every finite float32 (the smallest, -FLT_MAX's, is LEAF_KEY + 2**23), so below every
#: threshold a walk compares
LEAF_KEY = -(2**31)

#: distinct value rows a forest may have (leaf keys stay below every finite float32's key)
MAX_LEAF_ROWS = 2**23

#: seconds spent compiling (or loading from numba's cache) on this process's first call
FIRST_CALL_SECONDS: dict[str, float] = {}


def cache_dir() -> Path:
    """Where numba caches these kernels: ``$HIRLBENCH_KERNEL_CACHE`` or ``~/.cache/hirlbench/numba-kernels``."""
    env = os.environ.get("HIRLBENCH_KERNEL_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "hirlbench" / "numba-kernels"


#: the source files whose numba kernels are cached in :func:`cache_dir` (this one, and those of :func:`cache_kernels_of`)
_CACHED_FILES = {os.path.abspath(__file__)}


def cache_kernels_of(py_file: str) -> None:
    """Cache the ``cache=True`` kernels of source file ``py_file`` in :func:`cache_dir` too, compiled under
    this module's LLVM options (call it at import, before the file's first ``numba.njit``)."""
    _CACHED_FILES.add(os.path.abspath(py_file))


def _install_cache_locator() -> None:
    """Send numba's cache for this file (and only the files of :func:`cache_kernels_of`) to :func:`cache_dir`."""
    from numba.core import caching

    class _KernelCacheLocator(caching.UserProvidedCacheLocator):
        def __init__(self, py_func, py_file):
            super().__init__(py_func, py_file)
            # one folder per checkout, so two checkouts do not evict each other's entries
            self._cache_path = str(cache_dir() / self.get_suitable_cache_subpath(py_file))

        @classmethod
        def from_function(cls, py_func, py_file):
            if os.path.abspath(py_file) not in _CACHED_FILES:
                return None
            return caching._SourceFileBackedLocatorMixin.from_function.__func__(cls, py_func, py_file)

    locators = caching.CacheImpl._locator_classes
    if not any(k.__name__ == "_KernelCacheLocator" for k in locators):
        locators.insert(0, _KernelCacheLocator)


import llvmlite.binding as _llvm  # noqa: E402
import numba  # noqa: E402

from hirlbench.fit.calibration import calibrate_rows, rule_label  # noqa: E402

# process-wide and before the first compile; numba's cache key ignores it (hence cache_dir())
_llvm.set_option("", "-x86-cmov-converter=false")
_install_cache_locator()


@numba.njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def _keys(X, n_pad):
    """:func:`float_keys` of float32(X), padded with copies of the last row; ``(keys, -1)`` or ``(_, bad row)``."""
    n, nf = X.shape
    xf = np.empty((n_pad, nf), np.float32)
    for r in range(n_pad):
        for f in range(nf):
            v = np.float32(X[min(r, n - 1), f])
            if math.isnan(v) or math.isinf(v):
                return xf.view(np.int32), r
            xf[r, f] = v + np.float32(0.0)  # -0.0 + 0.0 is +0.0: one key for zero
    xs = xf.view(np.int32)
    for r in range(n_pad):
        for f in range(nf):
            b = xs[r, f]
            xs[r, f] = b ^ ((b >> 31) & 0x7FFFFFFF)
    return xs, -1


#: early stops of :func:`_walk`: none (every tree walked), "none" certain (a layered model's
#: stage 1), the argmax certain (a flat forest's label)
FULL, NONE_CERTAIN, ARGMAX_CERTAIN = 0, 1, 2

#: stage 1 stops walking a row once even all remaining trees voting "intervene" would keep
#: P(intervene) below this (far from 0.5 next to float rounding): "none" is then certain
_NONE_CERTAIN = 0.499

#: a flat forest stops walking a row once its leading class's sum exceeds every other class's
#: by more than the trees left can add plus this (far above the sums' rounding, ~1e-13)
_ARGMAX_MARGIN = 1e-6


@numba.njit(nogil=True, boundscheck=False, error_model="numpy")
def _lockstep(xs, base, node, nodes, shift, mask):
    """Advance the LANES walks ``node[j]`` (keys from ``xs[base[j]:]``, one row of the flat key array) until every one stands on a leaf."""
    moved = True
    while moved:
        moved = False
        for j in range(LANES):
            k = node[j]
            p = nodes[k, 1]
            nxt = (p >> shift) if xs[base[j] + (p & mask)] > nodes[k, 0] else k + 1
            moved |= nxt != k
            node[j] = nxt


@numba.njit(nogil=True, boundscheck=False, error_model="numpy")
def _lockstep_row(xs, base, node, nodes, shift, mask):
    """:func:`_lockstep` with every walk on the one key row at ``xs[base:]`` (a row through LANES trees):
    a load less per step, about 1.2x faster for a single row."""
    moved = True
    while moved:
        moved = False
        for j in range(LANES):
            k = node[j]
            p = nodes[k, 1]
            nxt = (p >> shift) if xs[base + (p & mask)] > nodes[k, 0] else k + 1
            moved |= nxt != k
            node[j] = nxt


@numba.njit(nogil=True, boundscheck=False, error_model="numpy")
def _leaf_row(nodes, k):
    """The value-table row of leaf ``k`` (its key less :data:`LEAF_KEY`; the node a walk ends on is in cache)."""
    return np.int64(nodes[k, 0]) - LEAF_KEY


@numba.njit(nogil=True, boundscheck=False, error_model="numpy")
def _first_max(out, r):
    """The first column of row ``r`` holding its maximum (NumPy's argmax)."""
    a = 0
    for c in range(1, out.shape[1]):
        if out[r, c] > out[r, a]:
            a = c
    return a


@numba.njit(nogil=True, boundscheck=False, error_model="numpy")
def _certain(out, r, left, n_trees, stop):
    """Whether row ``r``'s sums ``out[r]`` after all but ``left`` trees already fix its answer under ``stop``."""
    if stop == NONE_CERTAIN:
        # a tree adds at most 1 to the class-1 sum: below this, P(intervene) cannot reach 0.5
        return out[r, 1] + left < _NONE_CERTAIN * n_trees
    a = _first_max(out, r)
    for c in range(out.shape[1]):
        if c != a and not (out[r, a] - out[r, c] > left + _ARGMAX_MARGIN):
            return False
    return True


@numba.njit(nogil=True, boundscheck=False, error_model="numpy")
def _walk(xs, n, nodes, shift, mask, roots, val, out, decided, stop):
    """``out[r] = sum over trees in order of val[row of leaf(tree, row r)] / n_trees`` for the first ``n`` key rows ``xs``.

    With ``stop`` other than FULL a row walks no more trees once :func:`_certain` holds: it is
    marked ``decided`` and its ``out`` keeps the undivided partial sums. The other rows' ``out``
    is exactly the full walk's. Rows of a batch advance LANES at a time through one tree (every
    row through a tree before the next tree, which stays in cache; each row still adds the trees
    in order), checked after every tree once half of them are walked (no answer is certain
    before: a tree adds at most 1 to a sum); a single row (or a few) walks LANES trees at a
    time, checked after each LANES.
    """
    nc = out.shape[1]
    nf = xs.shape[1]
    n_trees = roots.shape[0]
    flat = xs.ravel()
    for r in range(n):
        decided[r] = False
        for c in range(nc):
            out[r, c] = 0.0
    node = np.empty(LANES, np.int64)
    if n >= LANES:
        rows = np.empty(LANES, np.int64)
        base = np.empty(LANES, np.int64)
        active = np.arange(n)
        na = n
        for t in range(n_trees):
            for b in range(0, na, LANES):
                for j in range(LANES):
                    node[j] = roots[t]
                    rows[j] = active[min(b + j, na - 1)]
                    base[j] = rows[j] * nf
                _lockstep(flat, base, node, nodes, shift, mask)
                for j in range(min(LANES, na - b)):
                    v = _leaf_row(nodes, node[j])
                    for c in range(nc):
                        out[rows[j], c] += val[v, c]
            left = n_trees - 1 - t
            if stop != FULL and 0 < left <= t + 1:
                m = 0
                for i in range(na):
                    r = active[i]
                    if _certain(out, r, left, n_trees, stop):
                        decided[r] = True
                    else:
                        active[m] = r
                        m += 1
                na = m
                if na == 0:
                    break
        for i in range(na):
            for c in range(nc):
                out[active[i], c] /= n_trees
        return
    for r in range(n):
        for t0 in range(0, n_trees, LANES):
            for j in range(LANES):
                node[j] = roots[min(t0 + j, n_trees - 1)]
            _lockstep_row(flat, r * nf, node, nodes, shift, mask)
            for j in range(min(LANES, n_trees - t0)):
                v = _leaf_row(nodes, node[j])
                for c in range(nc):
                    out[r, c] += val[v, c]
            left = n_trees - min(t0 + LANES, n_trees)
            if stop != FULL and left > 0 and _certain(out, r, left, n_trees, stop):
                decided[r] = True
                break
        if not decided[r]:
            for c in range(nc):
                out[r, c] /= n_trees


@numba.njit(nogil=True, boundscheck=False, error_model="numpy")
def _distinct(xs, n):
    """The distinct rows among the first ``n`` key rows ``xs``: ``(first, inv)`` with ``first[u]`` the first row
    of the u-th distinct one (in order of appearance) and ``inv[r]`` the distinct row of row ``r``.

    An open-addressing hash table of the rows' keys, twice the rows in size; equal keys are equal
    float32 rows, whose walks are equal, so a batch walks each distinct row once.
    """
    nf = xs.shape[1]
    size = 1
    while size < 2 * n:
        size <<= 1
    slots = np.full(size, -1, np.int64)
    first = np.empty(n, np.int64)
    inv = np.empty(n, np.int64)
    m = 0
    for r in range(n):
        h = np.uint64(0xCBF29CE484222325)
        for f in range(nf):
            h = (h ^ np.uint64(xs[r, f] & 0xFFFFFFFF)) * np.uint64(0x100000001B3)
        slot = np.int64((h ^ (h >> np.uint64(29))) & np.uint64(size - 1))
        while True:
            u = slots[slot]
            if u < 0:
                slots[slot] = m
                first[m] = r
                inv[r] = m
                m += 1
                break
            q = first[u]
            same = True
            for f in range(nf):
                if xs[q, f] != xs[r, f]:
                    same = False
                    break
            if same:
                inv[r] = u
                break
            slot = (slot + 1) & (size - 1)
    return first[:m], inv


@numba.njit(nogil=True, boundscheck=False, error_model="numpy")
def _walk_distinct(xs, n, nodes, shift, mask, roots, val, out, decided, stop):
    """:func:`_walk` with each distinct row walked once (:func:`_distinct`), the results copied to its equal rows.

    A row's walk depends on its keys alone (the trees in order, into zeros), so its ``out`` and
    ``decided`` are those of the full batch's walk, bit for bit. In a lock-step step many
    sessions stand in the same situation (about 1 row in 7 of the default layered_rf's calls is
    distinct).
    """
    if n < 2:  # one row (a single session's decision): nothing to share
        _walk(xs, n, nodes, shift, mask, roots, val, out, decided, stop)
        return
    first, inv = _distinct(xs, n)
    m = first.shape[0]
    if m == n:
        _walk(xs, n, nodes, shift, mask, roots, val, out, decided, stop)
        return
    nf = xs.shape[1]
    xu = np.empty((((m + LANES - 1) // LANES) * LANES, nf), np.int32)
    for i in range(xu.shape[0]):
        xu[i] = xs[first[min(i, m - 1)]]
    ou = np.empty((m, out.shape[1]))
    du = np.empty(m, np.bool_)
    _walk(xu, m, nodes, shift, mask, roots, val, ou, du, stop)
    for r in range(n):
        u = inv[r]
        decided[r] = du[u]
        for c in range(out.shape[1]):
            out[r, c] = ou[u, c]


@numba.njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def _forest_proba(X, nodes, shift, mask, roots, val, out):
    """scikit-learn's ``predict_proba(X)`` into ``out``; returns -1, or the first row that is not finite in float32."""
    n = X.shape[0]
    xs, bad = _keys(X, ((n + LANES - 1) // LANES) * LANES)
    if bad >= 0:
        return bad
    _walk_distinct(xs, n, nodes, shift, mask, roots, val, out, np.empty(n, np.bool_), FULL)  # FULL: none decided
    return -1


@numba.njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def _forest_decide(X, nodes, shift, mask, roots, val, labels):
    """``argmax(predict_proba(X), axis=1)`` into ``labels``, a row's walk stopping once its argmax is certain; -1 or a bad row.

    A stopped row's leading partial sum exceeds every other class's by more than the trees left
    can add (:data:`_ARGMAX_MARGIN` above it), so its full sums, and after the division by the
    number of trees its probabilities, keep that class strictly first. The other rows take the
    first maximum of their full probabilities, as NumPy's argmax does.
    """
    n = X.shape[0]
    xs, bad = _keys(X, ((n + LANES - 1) // LANES) * LANES)
    if bad >= 0:
        return bad
    out = np.empty((n, val.shape[1]))
    _walk_distinct(xs, n, nodes, shift, mask, roots, val, out, np.empty(n, np.bool_), ARGMAX_CERTAIN)
    for r in range(n):
        labels[r] = _first_max(out, r)
    return -1


@numba.njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def _layered_decide(X, nodes1, shift1, mask1, roots1, val1, nodes2, shift2, mask2, roots2, val2, staged, labels):
    """A layered model's labels into ``labels``, stage 2 walked only for rows stage 1 leaves open; -1 or a bad row.

    With ``p1``/``p2`` the stages' class-1 probabilities: ``staged`` is ``p1 >= 0.5`` then
    ``p2 >= 0.5``; otherwise the argmax (first maximum, as NumPy's) of
    ``[1 - p1, p1 * p2, p1 * (1 - p2)]``, where ``1 - p1 >= p1`` means "none" whatever ``p2``.
    Stage 1 stops early for a row once "none" is certain (NONE_CERTAIN).
    """
    n, nf = X.shape
    xs, bad = _keys(X, ((n + LANES - 1) // LANES) * LANES)
    if bad >= 0:
        return bad
    p1 = np.empty((n, val1.shape[1]))
    decided = np.empty(n, np.bool_)
    _walk_distinct(xs, n, nodes1, shift1, mask1, roots1, val1, p1, decided, NONE_CERTAIN)
    rows = np.empty(n, np.int64)
    m = 0
    for r in range(n):
        labels[r] = 0
        if decided[r]:
            continue
        q = p1[r, 1]
        if (q >= 0.5) if staged else not (1.0 - q >= q):
            rows[m] = r
            m += 1
    if m == 0:
        return -1
    m_pad = ((m + LANES - 1) // LANES) * LANES
    xs2 = np.empty((m_pad, nf), np.int32)
    for i in range(m_pad):
        xs2[i] = xs[rows[min(i, m - 1)]]
    p2 = np.empty((m, val2.shape[1]))
    _walk_distinct(xs2, m, nodes2, shift2, mask2, roots2, val2, p2, np.empty(m, np.bool_), FULL)
    for i in range(m):
        q1, q2 = p1[rows[i], 1], p2[i, 1]
        if staged:
            labels[rows[i]] = 1 if q2 >= 0.5 else 2
        else:
            a, b, c = 1.0 - q1, q1 * q2, q1 * (1.0 - q2)
            labels[rows[i]] = 0 if (a >= b and a >= c) else (1 if b >= c else 2)
    return -1


@numba.njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def _post_labels(P, calibrated, present, coef, intercept, kind, values, labels):
    """A tuned model's labels from its three probabilities ``P``: calibrated (when ``calibrated``) by
    :func:`~hirlbench.fit.calibration.calibrate_rows`, then its rule
    (:func:`~hirlbench.fit.calibration.rule_label`): the fitted model's own functions."""
    Q = P
    if calibrated:
        Q = np.empty_like(P)
        calibrate_rows(P, present, coef, intercept, Q)
    for r in range(P.shape[0]):
        labels[r] = rule_label(Q[r, 0], Q[r, 1], Q[r, 2], kind, values)


@numba.njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def _flat_rule(X, nodes, shift, mask, roots, val, calibrated, present, coef, intercept, kind, values, labels):
    """A tuned flat forest's labels in one call: every tree's probabilities (a calibrated rule needs
    them all), the calibration map and the rule (:func:`_post_labels`); -1 or a bad row."""
    P = np.empty((X.shape[0], val.shape[1]))
    bad = _forest_proba(X, nodes, shift, mask, roots, val, P)
    if bad >= 0:
        return bad
    _post_labels(P, calibrated, present, coef, intercept, kind, values, labels)
    return -1


@numba.njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
def _layered_rule(X, nodes1, shift1, mask1, roots1, val1, nodes2, shift2, mask2, roots2, val2,
                  calibrated, present, coef, intercept, kind, values, labels):
    """A tuned layered model (two binary forests) in one call: both stages' probabilities ``p1``,
    ``p2`` composed as ``[1 - p1, p1 * p2, p1 * (1 - p2)]``, then :func:`_post_labels`; -1 or a bad row."""
    n = X.shape[0]
    xs, bad = _keys(X, ((n + LANES - 1) // LANES) * LANES)
    if bad >= 0:
        return bad
    p1 = np.empty((n, val1.shape[1]))
    p2 = np.empty((n, val2.shape[1]))
    unused = np.empty(n, np.bool_)
    _walk_distinct(xs, n, nodes1, shift1, mask1, roots1, val1, p1, unused, FULL)
    _walk_distinct(xs, n, nodes2, shift2, mask2, roots2, val2, p2, unused, FULL)
    P = np.empty((n, 3))
    for r in range(n):
        q1, q2 = p1[r, 1], p2[r, 1]
        P[r, 0] = 1.0 - q1
        P[r, 1] = q1 * q2
        P[r, 2] = q1 * (1.0 - q2)
    _post_labels(P, calibrated, present, coef, intercept, kind, values, labels)
    return -1


def _depth_first(tree: Any) -> tuple[np.ndarray, ...]:
    """``(right, feature, threshold, value, is_leaf)`` with nodes in depth-first order (left child = i + 1)."""
    t = tree.tree_
    left, right = t.children_left, t.children_right
    internal = left >= 0
    order = np.arange(t.node_count)
    if not np.all(left[internal] == order[internal] + 1):
        # another builder's order (best-first with max_leaf_nodes): renumber depth-first
        order, stack = [], [0]
        while stack:
            i = stack.pop()
            order.append(i)
            if left[i] >= 0:
                stack.extend((right[i], left[i]))
        order = np.asarray(order)
    new = np.empty(t.node_count, np.int64)
    new[order] = np.arange(t.node_count)
    is_leaf = left[order] < 0
    r = np.where(is_leaf, np.arange(t.node_count), new[np.where(is_leaf, 0, right[order])])
    if not np.all(np.where(is_leaf, True, new[left[order].clip(0)] == np.arange(t.node_count) + 1)):
        raise ValueError("a tree's nodes could not be put in depth-first order")
    return r, t.feature[order], t.threshold[order], t.value[order], is_leaf


def float_keys(x: np.ndarray) -> np.ndarray:
    """int32 keys ordered as the float32 values ``x`` (+0.0 for -0.0): ``a <= b`` iff ``key(a) <= key(b)``."""
    b = (np.asarray(x, dtype=np.float32) + np.float32(0.0)).view(np.int32)
    return b ^ ((b >> 31) & np.int32(0x7FFFFFFF))


def _round_down_f32(thr: np.ndarray) -> np.ndarray:
    """The largest float32 <= each float64 threshold: ``x32 <= t`` iff ``x32 <= t32`` for float32 ``x32``."""
    t32 = thr.astype(np.float32)
    above = t32.astype(np.float64) > thr
    t32[above] = np.nextafter(t32[above], np.float32(-np.inf))
    return t32


class ForestKernel:
    """A compiled scikit-learn classification forest (or one tree): ``predict_proba`` bit for bit.

    ``estimator``: a fitted ``DecisionTreeClassifier``/``ExtraTreeClassifier`` or a forest of
    them (``RandomForestClassifier``, ``ExtraTreesClassifier``, imbalanced-learn's
    ``BalancedRandomForestClassifier``) with one output. Raises ValueError for anything else.
    """

    def __init__(self, estimator: Any):
        trees = list(getattr(estimator, "estimators_", [estimator]))
        if not trees or not all(hasattr(t, "tree_") for t in trees):
            raise ValueError(f"{type(estimator).__name__} is not a fitted tree or forest of trees")
        if getattr(estimator, "n_outputs_", 1) != 1:
            raise ValueError("only single-output forests have a kernel")
        self.n_classes = int(np.atleast_1d(estimator.n_classes_)[0])
        self.n_features = int(estimator.n_features_in_)
        rights, feats, keys_all, leaves, vals, roots = [], [], [], [], [], []
        offset = 0
        for tree in trees:
            right, feature, threshold, value, is_leaf = _depth_first(tree)
            if value.shape[1] != 1 or value.shape[2] != self.n_classes:
                raise ValueError("a tree's value array does not have one output of the forest's classes")
            value = value[:, 0, :]
            # predict_proba returns the leaf's value row unnormalised: it must hold class fractions
            sums = value[is_leaf].sum(axis=1)
            if not np.allclose(sums, 1.0, rtol=0, atol=1e-9):
                raise ValueError("tree_.value does not hold class fractions (scikit-learn < 1.4?)")
            keys_all.append(float_keys(_round_down_f32(threshold)))
            leaves.append(is_leaf)
            rights.append(right + offset)
            feats.append(np.where(is_leaf, 0, feature))
            vals.append(np.ascontiguousarray(value[is_leaf], dtype=np.float64))
            roots.append(offset)
            offset += len(right)
        self.shift = max(1, int(self.n_features - 1).bit_length())
        if offset >= 2 ** (31 - self.shift):
            raise ValueError("forest too large for the kernel's packed 32-bit nodes")
        # the distinct value rows, bit for bit (each row compared as its bytes)
        leaf_vals = np.concatenate(vals)
        row_bytes = np.dtype((np.void, leaf_vals.itemsize * self.n_classes))
        distinct, inverse = np.unique(leaf_vals.view(row_bytes).ravel(), return_inverse=True)
        if len(distinct) > MAX_LEAF_ROWS:
            raise ValueError(f"forest has {len(distinct)} distinct leaf value rows, the kernel keys at most {MAX_LEAF_ROWS}")
        keys = np.concatenate(keys_all)
        keys[np.concatenate(leaves)] = LEAF_KEY + inverse.ravel()  # below every finite x: a leaf points right at itself
        self.nodes = np.empty((offset, 2), dtype=np.int32)  # [threshold key or leaf key, right child << shift | feature]
        self.nodes[:, 0] = keys
        self.nodes[:, 1] = (np.concatenate(rights) << self.shift) | np.concatenate(feats)
        #: the forest's distinct leaf value rows (class fractions), indexed by a leaf's key less LEAF_KEY
        self.val = np.ascontiguousarray(distinct.view(np.float64).reshape(-1, self.n_classes))
        self.roots = np.asarray(roots, dtype=np.int64)
        self.n_nodes = offset

    @property
    def args(self) -> tuple:
        """The compact arrays as the kernels take them: ``(nodes, shift, mask, roots, val)``."""
        return self.nodes, self.shift, (1 << self.shift) - 1, self.roots, self.val

    @property
    def nbytes(self) -> int:
        """Bytes of the compact arrays."""
        return sum(a.nbytes for a in (self.nodes, self.val, self.roots))

    def __call__(self, X: np.ndarray) -> np.ndarray:
        X = self._rows(X)
        out = np.empty((X.shape[0], self.n_classes))
        if not len(X):
            return out
        _check(_timed(_forest_proba, X, *self.args, out))
        return out

    def decide(self, X: np.ndarray) -> np.ndarray:
        """``argmax(self(X), axis=1)`` (first maximum), each row's walk stopping once its argmax is certain."""
        X = self._rows(X)
        labels = np.empty(X.shape[0], dtype=np.int64)
        if len(X):
            _check(_timed(_forest_decide, X, *self.args, labels))
        return labels

    def _rows(self, X: np.ndarray) -> np.ndarray:
        X = np.ascontiguousarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != self.n_features:
            raise ValueError(f"X has shape {X.shape}, the forest expects {self.n_features} features")
        return X


def layered_decide(stage1: ForestKernel, stage2: ForestKernel, X: np.ndarray, staged: bool) -> np.ndarray:
    """Labels of a layered model whose two stages are binary forests (see :func:`_layered_decide`), in one call."""
    X = stage1._rows(X)
    labels = np.empty(X.shape[0], dtype=np.int64)
    if len(X):
        _check(_timed(_layered_decide, X, *stage1.args, *stage2.args, bool(staged), labels))
    return labels


def rule_decide(stages: tuple[ForestKernel, ...], X: np.ndarray, post: tuple) -> np.ndarray:
    """Labels of a tuned model whose stages are forests (one flat forest of the three labels, or two
    binary ones), with ``post = (calibrated, present, coef, intercept, kind, values)``
    (see :func:`_flat_rule` / :func:`_layered_rule`), in one call."""
    X = stages[0]._rows(X)
    labels = np.empty(X.shape[0], dtype=np.int64)
    if len(X):
        fn = _flat_rule if len(stages) == 1 else _layered_rule
        _check(_timed(fn, X, *[a for s in stages for a in s.args], *post, labels))
    return labels


def _timed(fn: Any, *args: Any) -> int:
    """``fn(*args)``, recording the first call's seconds (numba compiles or loads its cache then)."""
    name = fn.__name__
    if name in FIRST_CALL_SECONDS:
        return fn(*args)
    started = time.perf_counter()
    result = fn(*args)
    FIRST_CALL_SECONDS[name] = time.perf_counter() - started
    return result


def _check(bad: int) -> None:
    if bad >= 0:
        raise ValueError(f"row {bad} of X contains NaN, infinity or a value too large for float32")
