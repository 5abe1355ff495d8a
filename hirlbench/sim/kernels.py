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
        top = q2[r, 0]
        for a in range(1, k):
            if q2[r, a] > top:
                top = q2[r, a]
        for a in range(k):
            z[i, a] = (q2[r, a] - top) / tau
    return z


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
    for i in range(m):
        r = rows[i]
        for a in range(k):
            if abs(d2[r, a]) > offset:
                return i
    p = np.empty(k)
    cdf = np.empty(k)
    for i in range(m):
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
            cdf[a] = p[a] / t if a == 0 else cdf[a - 1] + p[a] / t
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
def q_update(q2, rows, a, r, rows2, done, alpha, gamma):
    """One Q-learning update per row: ``q2[rows, a] += alpha * (target - q2[rows, a])``, ``target`` being
    ``r`` when ``done``, else ``r + gamma * q2[rows2].max(axis=1)`` (read before any row is written)."""
    m, k = rows.shape[0], q2.shape[1]
    target = np.empty(m)
    for i in range(m):
        r2 = rows2[i]
        top = q2[r2, 0]
        for b in range(1, k):
            if q2[r2, b] > top:
                top = q2[r2, b]
        target[i] = r[i] if done[i] else r[i] + gamma * top
    for i in range(m):
        qa = q2[rows[i], a[i]]
        q2[rows[i], a[i]] = qa + alpha * (target[i] - qa)
