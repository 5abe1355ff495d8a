"""Per-session random streams drawn for many sessions at once, the same numbers as one call at a time.

Batched learners (see ``docs/learners.md``) use these so that a session's draws depend on its own
stream alone, whatever batch it runs in, and equal those of the scalar learner:

- :class:`BlockUniforms`: ``rng.random()`` per session, fetched ahead in blocks (``random(256)``
  gives the same numbers as 256 calls); the inverse-CDF draw with one uniform is what
  ``Generator.choice(k, p=p)`` does;
- :class:`TieBreaker`: ``rng.integers(0, k)`` per session (``Generator.choice(candidates)``),
  replayed from ``random_raw`` blocks with Lemire's multiply-shift, verified against NumPy once
  per process (if that check fails it calls ``integers`` one by one).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

#: uniforms drawn per refill of a session's buffer
UNIFORM_BLOCK = 256


class BlockUniforms:
    """Per-session uniform streams, drawn ahead in blocks (the same numbers as one draw at a time)."""

    def __init__(self, rngs: Sequence[np.random.Generator], block: int = UNIFORM_BLOCK):
        self.rngs, self.block = rngs, block
        self.buf = np.empty((len(rngs), block))
        self.pos = np.full(len(rngs), block)

    def draw(self, idx: np.ndarray) -> np.ndarray:
        """One uniform for each session in ``idx``."""
        pos = self.pos[idx]
        empty = pos >= self.block
        if empty.any():
            for i in idx[empty].tolist():
                self.rngs[i].random(out=self.buf[i])
            pos = np.where(empty, 0, pos)
        self.pos[idx] = pos + 1
        return self.buf[idx, pos]


def inverse_cdf(p: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Row-wise draws from probabilities ``p`` (m, k) with uniforms ``u`` (m,): ``Generator.choice(k, p=row)``."""
    cdf = np.cumsum(p, axis=1)
    cdf /= cdf[:, -1:]
    return np.minimum((cdf <= u[:, None]).sum(axis=1), p.shape[1] - 1)


class TieBreaker:
    """``rngs[i].integers(0, k)`` for many sessions at once, the same numbers as the calls.

    ``Generator.choice(candidates)`` is ``integers(0, k)``, which for ``k < 2**32`` is Lemire's
    multiply-shift on the bit generator's 32-bit outputs (PCG64: the low, then the high half of
    each 64-bit output). This replays it from blocks of ``random_raw`` outputs, vectorised.
    """

    def __init__(self, rngs: Sequence[np.random.Generator], block: int = 64):
        self.rngs = rngs
        self.exact_vectorised = lemire_is_exact() and all(type(r.bit_generator).__name__ == "PCG64" for r in rngs)
        self.block = 2 * block
        self.buf = np.empty((len(rngs), self.block), dtype=np.uint64)
        self.pos = np.full(len(rngs), self.block)

    def _next32(self, idx: np.ndarray) -> np.ndarray:
        pos = self.pos[idx]
        empty = pos >= self.block
        if empty.any():
            for i in idx[empty].tolist():
                raw = self.rngs[i].bit_generator.random_raw(self.block // 2)
                self.buf[i, 0::2] = raw & 0xFFFFFFFF
                self.buf[i, 1::2] = raw >> 32
            pos = np.where(empty, 0, pos)
        self.pos[idx] = pos + 1
        return self.buf[idx, pos]

    def integers(self, idx: np.ndarray, k: np.ndarray) -> np.ndarray:
        """``rngs[i].integers(0, k_i)`` for each session ``i`` in ``idx``."""
        if not self.exact_vectorised:
            return np.array([self.rngs[i].integers(0, n) for i, n in zip(idx.tolist(), k.tolist())], dtype=np.int64)
        k = k.astype(np.uint64)
        m = self._next32(idx) * k
        leftover = m & 0xFFFFFFFF
        threshold = (np.uint64(2**32) - k) % k
        retry = np.flatnonzero(leftover < threshold)
        while retry.size:  # probability about k / 2**32 per draw
            m[retry] = self._next32(idx[retry]) * k[retry]
            leftover[retry] = m[retry] & 0xFFFFFFFF
            retry = retry[leftover[retry] < threshold[retry]]
        return (m >> 32).astype(np.int64)

    def argmax(self, idx: np.ndarray, best: np.ndarray) -> np.ndarray:
        """Per row of the boolean (m, k) ``best``: its only True column, or one drawn as ``choice(flatnonzero(row))``."""
        actions = np.argmax(best, axis=1)
        count = best.sum(axis=1)
        tied = np.flatnonzero(count > 1)
        if tied.size:
            ranks = self.integers(idx[tied], count[tied])
            actions[tied] = np.argmax(np.cumsum(best[tied], axis=1) > ranks[:, None], axis=1)
        return actions


_LEMIRE_EXACT: bool | None = None


def lemire_is_exact() -> bool:
    """Whether :class:`TieBreaker`'s replay equals ``Generator.integers`` on this NumPy (checked once)."""
    global _LEMIRE_EXACT
    if _LEMIRE_EXACT is None:
        ks = np.resize(np.array([2, 3, 4, 5, 6, 3, 2, 5], dtype=np.int64), 3000)
        ref = np.random.default_rng(20240611)
        want = np.array([ref.integers(0, k) for k in ks.tolist()])
        _LEMIRE_EXACT = True  # let the replay run once
        tb = TieBreaker([np.random.default_rng(20240611)], block=7)
        got = np.concatenate([tb.integers(np.zeros(1, np.int64), ks[j : j + 1]) for j in range(len(ks))])
        _LEMIRE_EXACT = bool(np.array_equal(want, got))
    return _LEMIRE_EXACT
