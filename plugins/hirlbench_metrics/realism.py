"""Realism: how close a simulated teacher's sessions are to held-out human sessions (docs/metrics-and-leaderboard.md).

Both arguments of every function here are lists of session dicts as they appear in records
(docs/records.md): a ``session`` record, or one entry of a ``human`` record's ``sessions``. Each has
``metrics`` (outcome, time to completion, attempts, ...) and ``trace`` (from
``hirlbench.run.records.session_trace``: the normalised progress of every demonstration start and
every feedback signal, and their counts). Intervention counts and times are read from ``trace``
because one function made the trace of both sides; ``metrics`` is the fallback for counts.

Components (``realism_report``), per modality m in (demonstration, feedback):

- ``ks_count_m``: KS statistic between the per-session counts of m, simulated vs human;
- ``ks_timing_m``: KS statistic between the progress values (0..1) of every m of every session,
  pooled per side (the distribution behind the paper's Fig. 5);
- ``rate_ratio_m``: mean count per simulated session / mean count per human session;

and, over Done sessions only, ``ks_time_to_completion``, ``ratio_time_to_completion``,
``ks_attempts``, ``ratio_attempts`` (ratios of means); and two components of *how* people teach:

- ``ks_feedback_gap``: KS statistic between the seconds from one feedback to the next, pooled
  per side (bursts, reaction delays and silences shape it; a teacher that gives feedback at
  random moments has geometric gaps);
- ``ks_positive_share``: KS statistic between the per-session shares of positive feedback
  (sessions with feedback; valence and its spread between people).

``realism_score`` = 1 − the mean of the eight ``ks_*`` statistics that are defined. A KS statistic is undefined (NaN) when either side has no
value (e.g. a teacher that never gives feedback has no feedback times; no Done session on one side
has no completion times); an undefined component is left out of the mean, not counted as 0 or 1.
A ratio is undefined when the human mean is 0. The score is NaN when no component is defined.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np

from hirlbench_metrics.downstream import attempts as _attempts
from hirlbench_metrics.downstream import time_to_completion as _time_to_completion

NAN = float("nan")
MODALITIES: tuple[str, ...] = ("demonstration", "feedback")
#: the KS statistics whose mean the realism score subtracts from 1, in report order
KS_COMPONENTS: tuple[str, ...] = (
    "ks_count_demonstration",
    "ks_count_feedback",
    "ks_timing_demonstration",
    "ks_timing_feedback",
    "ks_time_to_completion",
    "ks_attempts",
    "ks_feedback_gap",
    "ks_positive_share",
)
_TRACE_COUNT = {"demonstration": "demonstrations", "feedback": "feedback"}
_TRACE_PROGRESS = {"demonstration": "demo_progress", "feedback": "feedback_progress"}
_EXACT_MAX_N = 10000  # scipy's ks_2samp switches from its exact to its asymptotic method above this


def ks_statistic(x: Sequence[float] | np.ndarray, y: Sequence[float] | np.ndarray) -> float:
    """Two-sample Kolmogorov–Smirnov statistic sup |F_x − F_y|; NaN when a side is empty.

    Bit-for-bit ``scipy.stats.ks_2samp(x, y).statistic`` (NaNs dropped first), about 20x faster,
    which matters because the realism score is bootstrapped for every leaderboard row.
    """
    a = np.asarray(x, dtype=float)
    b = np.asarray(y, dtype=float)
    a = np.sort(a[~np.isnan(a)])
    b = np.sort(b[~np.isnan(b)])
    n1, n2 = a.size, b.size
    if n1 == 0 or n2 == 0:
        return NAN
    both = np.concatenate([a, b])
    c1 = np.searchsorted(a, both, side="right")
    c2 = np.searchsorted(b, both, side="right")
    g = math.gcd(n1, n2)
    n1g, n2g = n1 // g, n2 // g
    if max(n1, n2) <= _EXACT_MAX_N and n1g < np.iinfo(np.int32).max / n2g:
        # scipy's exact method snaps the statistic to a multiple of 1 / lcm(n1, n2)
        h = int(np.max(np.abs(c1 * n2g - c2 * n1g)))
        return h * 1.0 / (n1g * n2)
    diff = c1 / n1 - c2 / n2
    return float(max(np.clip(-diff.min(), 0, 1), diff.max()))


def _numbers(session: Mapping[str, Any]) -> tuple:
    """(count per modality, progress values per modality, time to completion, attempts) of one session."""
    trace = session.get("trace") or {}
    metrics = session.get("metrics") or {}
    counts = []
    for m in MODALITIES:
        v = trace.get(_TRACE_COUNT[m])
        if v is None:
            v = metrics.get(_TRACE_COUNT[m])
        counts.append(NAN if v is None else float(v))
    progress = [trace.get(_TRACE_PROGRESS[m]) or () for m in MODALITIES]
    gaps = trace.get("feedback_gaps") or ()
    n_fb, n_pos = metrics.get("feedback"), metrics.get("feedback_positive")
    share = float(n_pos) / float(n_fb) if n_fb and n_pos is not None else NAN
    return counts, progress, _time_to_completion(metrics), _attempts(metrics), gaps, share


class _Side:
    """The numbers realism needs from one side's sessions: ``_Side(sessions)``, or
    ``_Side.drawn(prepared, idx)`` for the sessions at ``idx`` of a :class:`_Sessions`."""

    def __init__(self, sessions: Sequence[Mapping[str, Any]]):
        self._gather(_Sessions(sessions), None)

    @classmethod
    def drawn(cls, prepared: _Sessions, idx: np.ndarray | None) -> _Side:
        """The sessions at ``idx``, in that order, duplicates kept; None: all of them."""
        side = cls.__new__(cls)
        side._gather(prepared, idx)
        return side

    def _gather(self, p: _Sessions, idx: np.ndarray | None) -> None:
        self.n = p.n if idx is None else len(idx)
        self.counts = {m: _take(v, idx) for m, v in p.counts.items()}
        self.timing = {m: v.take(idx) for m, v in p.timing.items()}
        self.time_to_completion = _defined(_take(p.time_to_completion, idx))
        self.attempts = _defined(_take(p.attempts, idx))
        self.feedback_gaps = p.feedback_gaps.take(idx)
        self.positive_share = _defined(_take(p.positive_share, idx))


class _Sessions:
    """One side's sessions with their numbers extracted once, so that the side of a resample of
    them (an index array) is gathered from arrays instead of rebuilt from the session dicts."""

    def __init__(self, sessions: Sequence[Mapping[str, Any]]):
        numbers = [_numbers(s) for s in sessions]
        self.n = len(sessions)
        self.counts = {m: np.array([n[0][k] for n in numbers], dtype=float) for k, m in enumerate(MODALITIES)}
        self.timing = {m: _Pooled([n[1][k] for n in numbers]) for k, m in enumerate(MODALITIES)}
        self.time_to_completion = np.array([n[2] for n in numbers], dtype=float)
        self.attempts = np.array([n[3] for n in numbers], dtype=float)
        self.feedback_gaps = _Pooled([n[4] for n in numbers])
        self.positive_share = np.array([n[5] for n in numbers], dtype=float)

    def side(self, idx: np.ndarray | None = None) -> _Side:
        """The side made of the sessions at ``idx`` (see :meth:`_Side.drawn`)."""
        return _Side.drawn(self, idx)


class _Pooled:
    """Per-session lists of values as one flat array and each session's offset into it."""

    def __init__(self, lists: Sequence[Sequence[float]]):
        self.values = np.array([v for values in lists for v in values], dtype=float)
        self.offsets = np.zeros(len(lists) + 1, dtype=np.int64)
        self.offsets[1:] = np.cumsum(np.array([len(values) for values in lists], dtype=np.int64))

    def take(self, idx: np.ndarray | None) -> np.ndarray:
        """The values of the sessions at ``idx``, concatenated in that order; None: all of them."""
        if idx is None:
            return self.values
        starts = self.offsets[idx]
        lengths = self.offsets[idx + 1] - starts
        # value j of the gathered session at position p sits at starts[p] + j
        first = np.cumsum(lengths) - lengths
        return self.values[np.arange(int(lengths.sum())) + np.repeat(starts - first, lengths)]


def _take(values: np.ndarray, idx: np.ndarray | None) -> np.ndarray:
    return values if idx is None else values[idx]


def _defined(values: np.ndarray) -> np.ndarray:
    return values[~np.isnan(values)]


def _ratio(sim: np.ndarray, human: np.ndarray) -> float:
    sim, human = _defined(sim), _defined(human)
    if sim.size == 0 or human.size == 0:
        return NAN
    denominator = float(human.mean())
    return float(sim.mean()) / denominator if denominator != 0 else NAN


def _ks_components(s: _Side, h: _Side) -> dict[str, float]:
    out = {}
    for m in MODALITIES:
        out[f"ks_count_{m}"] = ks_statistic(s.counts[m], h.counts[m])
    for m in MODALITIES:
        out[f"ks_timing_{m}"] = ks_statistic(s.timing[m], h.timing[m])
    out["ks_time_to_completion"] = ks_statistic(s.time_to_completion, h.time_to_completion)
    out["ks_attempts"] = ks_statistic(s.attempts, h.attempts)
    out["ks_feedback_gap"] = ks_statistic(s.feedback_gaps, h.feedback_gaps)
    out["ks_positive_share"] = ks_statistic(s.positive_share, h.positive_share)
    return out


def _score(ks: Mapping[str, float]) -> tuple[float, int]:
    defined = [ks[k] for k in KS_COMPONENTS if not math.isnan(ks[k])]
    return (1.0 - sum(defined) / len(defined) if defined else NAN), len(defined)


def _realism(s: _Side, h: _Side) -> float:
    return _score(_ks_components(s, h))[0]


def realism_report(sim: Sequence[Mapping[str, Any]], human: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Every realism component of ``sim`` sessions against ``human`` sessions, plus ``realism_score``.

    Keys: ``n_sim``, ``n_human``, ``n_done_sim``, ``n_done_human``, the six ``ks_*`` of
    ``KS_COMPONENTS``, ``rate_ratio_demonstration``, ``rate_ratio_feedback``,
    ``rate_ratio_interventions``, ``ratio_time_to_completion``, ``ratio_attempts``, ``n_ks`` (how
    many KS statistics were defined and entered the score) and ``realism_score``. Undefined values are NaN.
    """
    s, h = _Side(sim), _Side(human)
    ks = _ks_components(s, h)
    score, n_ks = _score(ks)
    ratios = {f"rate_ratio_{m}": _ratio(s.counts[m], h.counts[m]) for m in MODALITIES}
    ratios["rate_ratio_interventions"] = _ratio(
        s.counts["demonstration"] + s.counts["feedback"], h.counts["demonstration"] + h.counts["feedback"]
    )
    return {
        "n_sim": s.n,
        "n_human": h.n,
        "n_done_sim": int(s.time_to_completion.size),
        "n_done_human": int(h.time_to_completion.size),
        **ks,
        **ratios,
        "ratio_time_to_completion": _ratio(s.time_to_completion, h.time_to_completion),
        "ratio_attempts": _ratio(s.attempts, h.attempts),
        "n_ks": n_ks,
        "realism_score": score,
    }


def realism_score(sim: Sequence[Mapping[str, Any]], human: Sequence[Mapping[str, Any]]) -> float:
    """1 − mean of the defined KS components (1 = indistinguishable from the human sessions)."""
    return _realism(_Side(sim), _Side(human))


def _prepare_score(sim: Sequence[Mapping[str, Any]], human: Sequence[Mapping[str, Any]]):
    """``realism_score`` of resamples given as index arrays, ``f(i_sim, i_human)``: the same value
    as ``realism_score([sim[i] for i in i_sim], [human[j] for j in i_human])``, each session's
    numbers extracted once (``hirlbench.report.stats.bootstrap_ci_two_sample`` uses it)."""
    s, h = _Sessions(sim), _Sessions(human)

    def score(i_sim: np.ndarray, i_human: np.ndarray) -> float:
        return _realism(s.side(i_sim), h.side(i_human))

    return score


realism_score.prepare = _prepare_score  # type: ignore[attr-defined]


def realism_ci(
    sim: Sequence[Mapping[str, Any]],
    human: Sequence[Mapping[str, Any]],
    *,
    confidence: float = 0.95,
    n_resamples: int = 200,
    seed: int = 0,
) -> dict[str, Any]:
    """Bootstrap CI of ``realism_score``, resampling sessions on both sides, as the leaderboard does.

    The percentile interval is centred on the estimate and clipped to [0, 1]: resampling
    duplicates sessions, which inflates every KS statistic, so the plain percentile interval
    would sit below the score it is meant to bracket (``hirlbench.report.stats.bootstrap_ci_two_sample``).
    """
    from hirlbench.report.stats import bootstrap_ci_two_sample

    return bootstrap_ci_two_sample(
        sim, human, realism_score, confidence=confidence, n_resamples=n_resamples, seed=seed,
        centred=True, bounds=(0.0, 1.0),
    )


def _component(name: str):
    def fn(sim: Sequence[Mapping[str, Any]], human: Sequence[Mapping[str, Any]]) -> float:
        return _ks_components(_Side(sim), _Side(human))[name]

    fn.__name__ = name
    fn.__qualname__ = name
    fn.__doc__ = f"The {name} component of realism_report (KS statistic; 0 = identical distributions)."
    return fn


ks_count_demonstration = _component("ks_count_demonstration")
ks_count_feedback = _component("ks_count_feedback")
ks_timing_demonstration = _component("ks_timing_demonstration")
ks_timing_feedback = _component("ks_timing_feedback")
ks_time_to_completion = _component("ks_time_to_completion")
ks_attempts = _component("ks_attempts")
ks_feedback_gap = _component("ks_feedback_gap")
ks_positive_share = _component("ks_positive_share")


def human_ceiling(
    human: Sequence[Mapping[str, Any]], n_sim: int, *, n_splits: int = 200, seed: int = 0, confidence: float = 0.95
) -> dict[str, Any]:
    """The realism people reach against other people, at a teacher's sample sizes.

    The ``human`` sessions (one task) are split ``n_splits`` times at random into two disjoint
    halves; each split's KS components are computed between the halves and rescaled from the
    halves' sizes ``(a, b)`` to a teacher's ``(n_sim, n_human)`` by the null scaling of the KS
    statistic, ``sqrt((1/n_sim + 1/n_human) / (1/a + 1/b))`` (capped at 1); the split's ceiling is
    1 − the mean of the defined rescaled components. The estimate is the mean over splits, the
    interval their central ``confidence`` share. A perfect generator of these people, run for
    ``n_sim`` sessions, scores about this much.
    """
    n = len(human)
    if n < 4 or n_sim < 1:
        return {"estimate": NAN, "low": NAN, "high": NAN, "n_human": n, "n_sim": n_sim, "n_splits": 0}
    a = n // 2
    scale = math.sqrt((1.0 / n_sim + 1.0 / n) / (1.0 / a + 1.0 / (n - a)))
    rng = np.random.default_rng(seed)
    people = _Sessions(human)
    values = []
    for _ in range(n_splits):
        perm = rng.permutation(n)
        ks = _ks_components(people.side(perm[:a]), people.side(perm[a:]))
        defined = [min(1.0, ks[k] * scale) for k in KS_COMPONENTS if not math.isnan(ks[k])]
        if defined:
            values.append(1.0 - sum(defined) / len(defined))
    if not values:
        return {"estimate": NAN, "low": NAN, "high": NAN, "n_human": n, "n_sim": n_sim, "n_splits": 0}
    tail = (1.0 - confidence) / 2.0 * 100.0
    return {
        "estimate": float(np.mean(values)),
        "low": float(np.percentile(values, tail)),
        "high": float(np.percentile(values, 100.0 - tail)),
        "n_human": n,
        "n_sim": n_sim,
        "n_splits": len(values),
    }


def rank_confidence(
    teachers: Sequence[Sequence[Mapping[str, Any]]],
    human: Sequence[Mapping[str, Any]],
    *,
    n_resamples: int = 200,
    seed: int = 0,
    confidence: float = 0.95,
) -> list[dict[str, Any]]:
    """Per teacher (sessions lists, in any order): how sure its realism rank is.

    Every resample draws the human sessions and each teacher's sessions with replacement, scores
    every teacher and ranks them (1 = most realistic). Returns per teacher ``rank`` (the point
    rank), ``rank_low`` / ``rank_high`` (the central ``confidence`` share of the resampled ranks)
    and ``p_rank`` (the share of resamples in which the teacher holds its point rank).
    """
    k = len(teachers)
    if k == 0:
        return []
    sims, people = [_Sessions(t) for t in teachers], _Sessions(human)
    whole = people.side()
    point = np.array([_realism(t.side(), whole) for t in sims], dtype=float)
    point_rank = _ranks(point)
    rng = np.random.default_rng(seed)
    ranks = np.empty((n_resamples, k), dtype=int)
    for b in range(n_resamples):
        h = people.side(rng.integers(people.n, size=people.n))
        scores = [_realism(t.side(rng.integers(t.n, size=t.n)), h) if t.n else NAN for t in sims]
        ranks[b] = _ranks(np.array(scores, dtype=float))
    tail = (1.0 - confidence) / 2.0 * 100.0
    return [
        {
            "rank": int(point_rank[j]),
            "rank_low": int(np.floor(np.percentile(ranks[:, j], tail))),
            "rank_high": int(np.ceil(np.percentile(ranks[:, j], 100.0 - tail))),
            "p_rank": float(np.mean(ranks[:, j] == point_rank[j])),
        }
        for j in range(k)
    ]


def _ranks(scores: np.ndarray) -> np.ndarray:
    """1-based ranks, highest score first; NaN last; ties by position."""
    order = sorted(range(len(scores)), key=lambda j: (math.isnan(scores[j]), -scores[j] if not math.isnan(scores[j]) else 0.0, j))
    ranks = np.empty(len(scores), dtype=int)
    for r, j in enumerate(order, start=1):
        ranks[j] = r
    return ranks
