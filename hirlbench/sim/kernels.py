"""numba kernels of the lock-step loop's per-step work: the tabular learners' Q-learning update and
the Advise learner's shaped draw (docs/learners.md).

Each computes what the NumPy expressions it replaces compute, element for element and in the
same order (a row's sums left to right, as NumPy's reductions over a (m, 6) array's rows add
them), so the numbers are the same bit for bit; ``tests/test_batched.py`` checks them against
NumPy. ``exp`` stays NumPy's: the kernels take its results, so no libm difference can enter.
The kernels are cached with the forest kernels (:func:`hirlbench.fit.kernel.cache_kernels_of`).
"""

from __future__ import annotations

import numpy as np

from hirlbench.fit.kernel import cache_kernels_of

cache_kernels_of(__file__)

import numba  # noqa: E402

_OPTS = dict(cache=True, nogil=True, boundscheck=False, error_model="numpy")


@numba.njit(**_OPTS)
def boltzmann_exponents(q2, rows, tau):
    """``(q - q.max(axis=1, keepdims=True)) / tau`` of the rows ``q2[rows]`` (m, k)."""
    m, k = rows.shape[0], q2.shape[1]
    z = np.empty((m, k))
    for i in range(m):
        r = rows[i]
        top = _row_max(q2, r)
        for a in range(k):
            z[i, a] = (q2[r, a] - top) / tau
    return z


@numba.njit(nogil=True, boundscheck=False, error_model="numpy")
def _row_max(q2, r):
    """``q2[r].max()``."""
    top = q2[r, 0]
    for a in range(1, q2.shape[1]):
        if q2[r, a] > top:
            top = q2[r, a]
    return top


@numba.njit(**_OPTS)
def shaped_draws(boltz, d2, rows, table, offset, u, actions, cdf_out):
    """Advise's acting draw of each row ``i``: ``inverse_cdf(p, u)`` of the shaped policy ``p``.

    ``boltz``: ``exp`` of :func:`boltzmann_exponents`; ``p`` is ``boltz / boltz.sum()`` times
    ``table[d2[rows[i]] + offset]`` (P_F by net feedback), normalised. Returns -1, or the first
    row with a feedback delta beyond the table (``actions`` then unset: the caller uses NumPy).
    ``cdf_out``: (m, k) to receive each row's normalised cumulative policy (what the draw compares
    ``u`` with), or (0, k) for none.
    """
    m, k = boltz.shape
    bad = _beyond(d2, rows, offset)
    if bad >= 0:
        return bad
    p = np.empty(k)
    cdf = np.empty(k)
    for i in range(m):
        _shaped_row(boltz, d2, rows, table, offset, i, p)
        for a in range(k):
            cdf[a] = p[a] if a == 0 else cdf[a - 1] + p[a]
        n = 0
        keep = cdf_out.shape[0] > 0
        for a in range(k):
            c = cdf[a] / cdf[k - 1]
            n += c <= u[i]
            if keep:
                cdf_out[i, a] = c
        actions[i] = min(n, k - 1)
    return -1


@numba.njit(**_OPTS)
def shaped_best(boltz, d2, rows, table, offset, tie, best):
    """``best[i] = p >= p.max() - tie`` of each row's shaped policy ``p`` (see :func:`shaped_draws`); -1 or a bad row."""
    m, k = boltz.shape
    bad = _beyond(d2, rows, offset)
    if bad >= 0:
        return bad
    p = np.empty(k)
    for i in range(m):
        _shaped_row(boltz, d2, rows, table, offset, i, p)
        top = p[0]
        for a in range(1, k):
            if p[a] > top:
                top = p[a]
        for a in range(k):
            best[i, a] = p[a] >= top - tie
    return -1


@numba.njit(nogil=True, boundscheck=False, error_model="numpy")
def _beyond(d2, rows, offset):
    """The first row with a feedback delta beyond the P_F table, or -1."""
    for i in range(rows.shape[0]):
        for a in range(d2.shape[1]):
            if abs(d2[rows[i], a]) > offset:
                return i
    return -1


@numba.njit(nogil=True, boundscheck=False, error_model="numpy")
def _shaped_row(boltz, d2, rows, table, offset, i, p):
    """Row ``i``'s shaped policy into ``p``: ``boltz / boltz.sum()`` times P_F, normalised (NumPy's row sums, left to right)."""
    k = boltz.shape[1]
    r = rows[i]
    s = boltz[i, 0]
    for a in range(1, k):
        s += boltz[i, a]
    for a in range(k):
        p[a] = (boltz[i, a] / s) * table[d2[r, a] + offset]
    t = p[0]
    for a in range(1, k):
        t += p[a]
    for a in range(k):
        p[a] = p[a] / t


@numba.njit(**_OPTS)
def q_update(q2, rows, a, r, rows2, done, alpha, gamma):
    """One Q-learning update per row: ``q2[rows, a] += alpha * (target - q2[rows, a])``, ``target`` being
    ``r`` when ``done``, else ``r + gamma * q2[rows2].max(axis=1)`` (read before any row is written)."""
    m = rows.shape[0]
    target = np.empty(m)
    for i in range(m):
        target[i] = r[i] if done[i] else r[i] + gamma * _row_max(q2, rows2[i])
    for i in range(m):
        qa = q2[rows[i], a[i]]
        q2[rows[i], a[i]] = qa + alpha * (target[i] - qa)


# --- NumPy's PCG64, for the evaluation's tie-breaks -------------------------------------------

_M32 = np.uint64(0xFFFFFFFF)
_MUL_HI, _MUL_LO = np.uint64(2549297995355413924), np.uint64(4865540595714422341)  # PCG_DEFAULT_MULTIPLIER_128
_U1, _U32, _U58, _U63 = np.uint64(1), np.uint64(32), np.uint64(58), np.uint64(63)


@numba.njit(nogil=True, boundscheck=False, error_model="numpy")
def _mul_wide(a, b):
    """The 128-bit product of two uint64s as (high, low)."""
    a0, a1, b0, b1 = a & _M32, a >> _U32, b & _M32, b >> _U32
    p00, p01, p10 = a0 * b0, a0 * b1, a1 * b0
    mid = (p00 >> _U32) + (p01 & _M32) + (p10 & _M32)
    return a1 * b1 + (p01 >> _U32) + (p10 >> _U32) + (mid >> _U32), (p00 & _M32) | (mid << _U32)


@numba.njit(nogil=True, boundscheck=False, error_model="numpy")
def _pcg_step(st, i):
    """``state = state * multiplier + inc`` (mod 2**128) of row ``i`` of ``st`` = [state hi, state lo, inc hi, inc lo]."""
    hi, lo = _mul_wide(st[i, 1], _MUL_LO)
    hi += st[i, 0] * _MUL_LO + st[i, 1] * _MUL_HI
    lo2 = lo + st[i, 3]
    st[i, 0] = hi + st[i, 2] + (_U1 if lo2 < lo else np.uint64(0))
    st[i, 1] = lo2


@numba.njit(nogil=True, boundscheck=False, error_model="numpy")
def pcg64_next64(st, i):
    """The next 64-bit output of PCG64 stream ``i`` (``random_raw``): a step, then XSL-RR of the state."""
    _pcg_step(st, i)
    hi, lo = st[i, 0], st[i, 1]
    x, rot = hi ^ lo, hi >> _U58
    return (x >> rot) | (x << ((np.uint64(64) - rot) & _U63))


@numba.njit(**_OPTS)
def pcg64_states(words):
    """PCG64 states seeded as ``PCG64(seed_seq)`` is from ``seed_seq.generate_state(4, uint64)`` (rows of ``words``):
    ``pcg64_set_seed``, i.e. PCG's ``srandom_r`` with state words 0-1 and sequence words 2-3."""
    n = words.shape[0]
    st = np.zeros((n, 4), np.uint64)
    for i in range(n):
        st[i, 2] = (words[i, 2] << _U1) | (words[i, 3] >> _U63)
        st[i, 3] = (words[i, 3] << _U1) | _U1
        _pcg_step(st, i)
        lo = st[i, 1] + words[i, 1]
        st[i, 0] += words[i, 0] + (_U1 if lo < st[i, 1] else np.uint64(0))
        st[i, 1] = lo
        _pcg_step(st, i)
    return st


@numba.njit(**_OPTS)
def pcg64_raw(st, i, n):
    """``random_raw(n)`` of stream ``i`` (for the check against NumPy)."""
    out = np.empty(n, np.uint64)
    for j in range(n):
        out[j] = pcg64_next64(st, i)
    return out


@numba.njit(nogil=True, boundscheck=False, error_model="numpy")
def _lemire(st, half, has_half, j, k):
    """``integers(0, k)`` of PCG64 stream ``j`` for ``1 < k < 2**32``: Lemire's multiply-shift on 32-bit outputs
    (the low half of a 64-bit output, its high half kept for the next), as ``Generator.integers``."""
    kk = np.uint64(k)
    threshold = (np.uint64(4294967296) - kk) % kk
    while True:
        if has_half[j]:
            has_half[j] = False
            x = half[j]
        else:
            r = pcg64_next64(st, j)
            has_half[j], half[j] = True, r >> _U32
            x = r & _M32
        m = x * kk
        if (m & _M32) >= threshold:
            return np.int64(m >> _U32)


@numba.njit(**_OPTS)
def tie_draws(st, half, has_half, idx, k, out):
    """``out[i] = integers(0, k[i])`` of stream ``idx[i]``, for each ``i`` in order."""
    for i in range(idx.shape[0]):
        out[i] = _lemire(st, half, has_half, idx[i], k[i]) if k[i] > 1 else 0


@numba.njit(**_OPTS)
def greedy_from_sets(code, idx, st, half, has_half, set_count, set_nth, out):
    """The greedy action of each row from its best-action set ``code`` (6 bits): the set's only action, or
    its ``integers(0, count)``-th one drawn from stream ``idx[i]``."""
    for i in range(code.shape[0]):
        c = code[i]
        n = set_count[c]
        out[i] = set_nth[c, _lemire(st, half, has_half, idx[i], n) if n > 1 else 0]
