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

from typing import Any, Sequence

import numpy as np

#: uniforms drawn per refill of a session's buffer
UNIFORM_BLOCK = 256


class BlockUniforms:
    """Per-session uniform streams, drawn ahead in blocks (the same numbers as one draw at a time)."""

    def __init__(self, rngs: Sequence[np.random.Generator], block: int = UNIFORM_BLOCK):
        self.rngs, self.block = rngs, block
        self.buf = np.empty((len(rngs), block))
        self.pos = np.full(len(rngs), block)

    def draw(self, idx: np.ndarray, k: int = 1) -> np.ndarray:
        """One uniform for each session in ``idx`` (shape (m,)); with ``k > 1`` the next k, as ``random(k)`` (m, k)."""
        pos = self.pos[idx]
        short = pos + k > self.block
        if short.any():
            for i in idx[short].tolist():
                self._refill(i)
            pos = self.pos[idx]
        self.pos[idx] = pos + k
        if k == 1:
            return self.buf[idx, pos]
        return self.buf[idx[:, None], pos[:, None] + np.arange(k)]

    def _refill(self, i: int) -> None:
        """Keep session ``i``'s unread numbers, then fill the rest of its buffer from its stream."""
        p = int(self.pos[i])
        rest = max(self.block - p, 0)
        if rest:
            self.buf[i, :rest] = self.buf[i, p:].copy()
        self.rngs[i].random(out=self.buf[i, rest:])
        self.pos[i] = 0

    def sync(self, i: int) -> np.random.Generator:
        """Session ``i``'s generator, put where one draw at a time would have left it; the buffer is emptied.

        For draws other than uniforms (``normal``, ``integers``, ...) in between: the stream
        continues exactly as in the scalar teacher. Needs a bit generator with ``advance``
        (PCG64, NumPy's default); the buffered doubles are one 64-bit output each.
        """
        unread = self.block - int(self.pos[i])
        rng = self.rngs[i]
        if unread > 0:
            bg = rng.bit_generator
            before = bg.state
            bg.advance((1 << 128) - unread)  # back by the unread outputs
            if before.get("has_uint32"):  # advance drops the buffered half of a 64-bit output: keep it
                after = bg.state
                after["has_uint32"], after["uinteger"] = before["has_uint32"], before["uinteger"]
                bg.state = after
        self.pos[i] = self.block
        return rng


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
        self.exact_vectorised = lemire_is_exact() and (
            getattr(rngs, "all_pcg64", False) or all(type(r.bit_generator).__name__ == "PCG64" for r in rngs))
        self.block = 2 * block
        self.buf = np.empty((len(rngs), self.block), dtype=np.uint64)
        self.pos = np.full(len(rngs), self.block)
        #: fresh PCG64 streams replayed in numba (:mod:`hirlbench.sim.kernels`): their states, and the
        #: kept high half of each stream's last 64-bit output; None: the ``random_raw`` blocks above
        self.pcg: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        fresh = getattr(rngs, "fresh_seed_words", None)
        words = fresh() if fresh is not None and self.exact_vectorised else None
        if words is not None and pcg64_is_exact():
            from hirlbench.sim.kernels import pcg64_states

            self.pcg = (pcg64_states(words), np.zeros(len(words), np.uint64), np.zeros(len(words), np.bool_))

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
        if self.pcg is not None:
            from hirlbench.sim.kernels import tie_draws

            out = np.empty(len(idx), np.int64)
            tie_draws(*self.pcg, np.asarray(idx, np.int64), np.asarray(k, np.int64), out)
            return out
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
_PCG64_EXACT: bool | None = None


def pcg64_is_exact() -> bool:
    """Whether :mod:`hirlbench.sim.kernels`' PCG64 (seeding and outputs) equals NumPy's here (checked once)."""
    global _PCG64_EXACT
    if _PCG64_EXACT is None:
        from hirlbench.sim.kernels import pcg64_raw, pcg64_states

        words = np.random.default_rng(20240611).integers(0, 2**64, (3, 4), dtype=np.uint64, endpoint=False)
        st = pcg64_states(words)
        _PCG64_EXACT = all(np.array_equal(pcg64_raw(st, i, 100), np.random.PCG64(PrecomputedSeed(w, 0, (), 4)).random_raw(100))
                           for i, w in enumerate(words))
    return _PCG64_EXACT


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


_BITS = 1 << np.arange(6)
#: per 6-bit action set: how many actions, and the r-th action of the set (-1 past the end)
_SET_COUNT = np.array([bin(c).count("1") for c in range(64)], dtype=np.int64)
_SET_NTH = np.array([[a for a in range(6) if c >> a & 1] + [-1] * (6 - bin(c).count("1")) for c in range(64)],
                    dtype=np.int64)


class GreedyCache:
    """Greedy actions of n sessions' fixed policies (the post-session evaluation), each state's set of
    best actions computed once per session.

    ``best_of(idx, s)`` gives the (m, 6) boolean best-action rows of sessions ``idx`` in states
    ``s`` (the learner's own tie rule); it is asked only for (session, state) pairs not seen
    before, as the policies do not change while they are evaluated. Ties are drawn every time
    from the sessions' evaluation streams, exactly as :meth:`TieBreaker.argmax` draws them.
    """

    def __init__(self, n: int, n_states: int, ties: TieBreaker, best_of):
        self.sets = np.full((n, n_states), -1, dtype=np.int16)
        self.ties, self.best_of = ties, best_of

    def greedy(self, idx: np.ndarray, s: np.ndarray) -> np.ndarray:
        code = self.sets[idx, s].astype(np.int64)
        new = np.flatnonzero(code < 0)
        if new.size:
            code[new] = self.best_of(idx[new], s[new]) @ _BITS
            self.sets[idx[new], s[new]] = code[new]
        if self.ties.pcg is not None:
            from hirlbench.sim.kernels import greedy_from_sets

            actions = np.empty(len(code), np.int64)
            greedy_from_sets(code, np.asarray(idx, np.int64), *self.ties.pcg, _SET_COUNT, _SET_NTH, actions)
            return actions
        count = _SET_COUNT[code]
        actions = _SET_NTH[code, 0]
        tied = np.flatnonzero(count > 1)
        if tied.size:
            actions[tied] = _SET_NTH[code[tied], self.ties.integers(idx[tied], count[tied])]
        return actions


# --- NumPy's SeedSequence for many sessions at once ------------------------------------------

_INIT_A, _MULT_A, _INIT_B, _MULT_B = 0x43B0D7E5, 0x931E8875, 0x8B51F9DD, 0x58F38DED
_MIX_L, _MIX_R, _M32 = 0xCA01F9DD, 0x4973F715, 0xFFFFFFFF
_SHIFT = np.uint32(16)


def _words(x: int) -> list[int]:
    """``numpy.random.bit_generator._int_to_uint32_array``: 32-bit words, least significant first."""
    out = [x & _M32]
    x >>= 32
    while x > 0:
        out.append(x & _M32)
        x >>= 32
    return out


def _assembled(entropy: int, spawn_key: tuple, pool_size: int) -> list[int]:
    """``SeedSequence.get_assembled_entropy`` for an int entropy and int spawn key."""
    run = _words(entropy)
    spawn = [w for k in spawn_key for w in _words(k)]
    if spawn and len(run) < pool_size:
        run = run + [0] * (pool_size - len(run))
    return run + spawn


def seed_states(entropy: np.ndarray, pool_size: int = 4) -> np.ndarray:
    """``SeedSequence(...).generate_state(4, np.uint64)`` for rows of assembled entropy words (m, L), as (m, 4) uint64.

    NumPy's ``mix_entropy`` and ``generate_state`` (O'Neill's seed_seq hash) in uint32 array
    arithmetic, one column operation for all rows; checked against NumPy in ``tests/test_batched.py``.
    """
    m, n = entropy.shape
    hc = _INIT_A

    def hashmix(v: np.ndarray) -> np.ndarray:
        nonlocal hc
        v = v ^ np.uint32(hc)
        hc = (hc * _MULT_A) & _M32
        v = v * np.uint32(hc)
        return v ^ (v >> _SHIFT)

    def mix(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        r = np.uint32(_MIX_L) * x - np.uint32(_MIX_R) * y
        return r ^ (r >> _SHIFT)

    zero = np.zeros(m, np.uint32)
    mixer = [hashmix(entropy[:, i] if i < n else zero) for i in range(pool_size)]
    for src in range(pool_size):
        for dst in range(pool_size):
            if src != dst:
                mixer[dst] = mix(mixer[dst], hashmix(mixer[src]))
    for src in range(pool_size, n):
        for dst in range(pool_size):
            mixer[dst] = mix(mixer[dst], hashmix(entropy[:, src]))
    hb, out = _INIT_B, []
    for i in range(8):
        v = mixer[i % pool_size] ^ np.uint32(hb)
        hb = (hb * _MULT_B) & _M32
        v = v * np.uint32(hb)
        out.append(v ^ (v >> _SHIFT))
    return np.ascontiguousarray(np.stack(out, axis=1)).view("<u8")


class PrecomputedSeed(np.random.bit_generator.ISpawnableSeedSequence):
    """A SeedSequence whose ``generate_state(4, uint64)`` was computed in a batch (:func:`seed_states`).

    For NumPy's bit generators it is the SeedSequence ``SeedSequence(entropy, spawn_key=...,
    pool_size=...)``: anything else asked of it (``spawn``, other state sizes, ``entropy``...)
    goes to that SeedSequence, made then.
    """

    def __init__(self, state: np.ndarray, entropy: int, spawn_key: tuple, pool_size: int = 4):
        self._state, self.entropy, self.spawn_key, self.pool_size = state, entropy, spawn_key, pool_size
        self._real: np.random.SeedSequence | None = None

    def real(self) -> np.random.SeedSequence:
        if self._real is None:
            self._real = np.random.SeedSequence(self.entropy, spawn_key=self.spawn_key, pool_size=self.pool_size)
        return self._real

    @property
    def n_children_spawned(self) -> int:
        return self.real().n_children_spawned

    def generate_state(self, n_words: int, dtype=np.uint32) -> np.ndarray:
        if n_words == 4 and np.dtype(dtype) == np.uint64:
            return self._state.copy()
        return self.real().generate_state(n_words, dtype)

    def spawn(self, n_children: int) -> list:
        return self.real().spawn(n_children)


def batch_generators(parents: Sequence[tuple[int, tuple, int]], children: Sequence[int]) -> list[list[np.random.Generator]]:
    """``default_rng(SeedSequence(e, spawn_key=key + (c,), pool_size=p))`` for each child c of each parent ``(e, key, p)``.

    One list per child, in parent order. The hashing for all of them in array operations
    (:func:`batch_seed_words`); a parent whose entropy or key is not made of non-negative ints, or
    whose pool is not 4 words, is seeded by NumPy itself.
    """
    return [[seeded_generator(entropy, tuple(key) + (c,), pool, w) for (entropy, key, pool), w in zip(parents, words)]
            for c, words in zip(children, batch_seed_words(parents, children))]


def seeded_generator(entropy: Any, spawn_key: tuple, pool: int, words: np.ndarray | None) -> np.random.Generator:
    """``default_rng(SeedSequence(entropy, spawn_key=spawn_key, pool_size=pool))``, from its seed words where
    they were hashed in a batch (:func:`batch_seed_words`; None: NumPy hashes them)."""
    if words is None:
        return np.random.default_rng(np.random.SeedSequence(entropy, spawn_key=spawn_key, pool_size=pool))
    return np.random.Generator(np.random.PCG64(PrecomputedSeed(words, entropy, spawn_key, pool)))


def batch_seed_words(parents: Sequence[tuple[int, tuple, int]], children: Sequence[int]) -> list[list[np.ndarray | None]]:
    """``SeedSequence(e, spawn_key=key + (c,), pool_size=p).generate_state(4, np.uint64)`` for each child c of
    each parent ``(e, key, p)`` (what ``PCG64`` is seeded from), one list per child; None for a parent
    whose entropy or key is not made of non-negative ints, or whose pool is not 4 words."""
    out: list[list[Any]] = [[None] * len(parents) for _ in children]
    groups: dict[int, list[int]] = {}
    base: list[list[int]] = []
    for k, (entropy, key, pool) in enumerate(parents):
        if pool == 4 and type(entropy) is int and entropy >= 0 and all(type(x) is int and x >= 0 for x in key):
            words = _assembled(entropy, tuple(key) + (0,), pool)[:-1]  # the child's index is the last word
            groups.setdefault(len(words), []).append(k)
            base.append(words)
        else:
            base.append([])
    for ks in groups.values():
        words = np.array([base[k] + [0] for k in ks], dtype=np.uint32)
        for j, c in enumerate(children):
            words[:, -1] = c
            for k, st in zip(ks, seed_states(words)):
                out[j][k] = st
    return out
