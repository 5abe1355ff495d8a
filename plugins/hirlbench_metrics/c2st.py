"""Conditional realism: a classifier two-sample test between people's and a teacher's intervention events.

docs/metrics-and-leaderboard.md ("Realism", "Why the headline is what it is"). Each session dict
(a simulated session, or one of a ``human`` record's) carries ``events``: its rows of
:func:`hirlbench.data.events.event_table` (one per intervention event, state-conditioned features)
as a float array, and ``fold``: the cross-fitting fold of its participant (people) or of its
session index (simulated: ``i % folds``, the fold whose model played it).

The test (:func:`c2st_scores`): a scikit-learn ``HistGradientBoostingClassifier`` learns to tell
a teacher's events (1) from people's (0). Cross-validation is **by fold**: fold k's sessions of
both sides are scored by a classifier fitted on the other folds' sessions, so every session is
scored out of sample and no person or simulated session is in both. Events are weighted so every
session weighs 1 and both sides weigh the same. A session's score is the mean log-odds of its
events. ``c2st_auc`` is the AUC of those scores over sessions, counting only **pairs of one
person and one simulated session of the same fold** (held-out judging: a learned teacher's
fold-k sessions are compared with fold-k's people, whom its model never saw; a fold-wide shift
of one classifier's scores cannot move it either). 0.5 = indistinguishable, 1 = always told
apart. The headline ``realism_score = clip(2 (1 − AUC), 0, 1)``.

Intervals resample sessions of both sides (within folds) with the classifier's scores fixed
(the classifier is fitted once per row: refitting per resample would cost 200 fits).

A test's fold fits are kept in the ``c2st/`` cache (``hirlbench.fit.cache``) under a digest of its
events, weights, folds, seed, the classifier's parameters and the code: a leaderboard rebuilt
from the same records (``hirlbench leaderboard``, a resumed run's unchanged rows) loads them.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Mapping, Sequence

import numpy as np

NAN = float("nan")
#: people-vs-people splits of the ceiling (each is one classifier fit per fold)
CEILING_SPLITS = 10
_PARAMS = dict(max_iter=100, learning_rate=0.1, max_leaf_nodes=15, min_samples_leaf=10, l2_regularization=1.0)
_CACHE: dict[str, dict] = {}


def _events(s: Mapping[str, Any]) -> np.ndarray | None:
    ev = s.get("events")
    return None if ev is None else np.asarray(ev, dtype=float)


def _folds(sessions: Sequence[Mapping[str, Any]]) -> np.ndarray:
    """The fold of each session: its recorded ``fold`` (an int, or ``{"index": k}``), -1 when unknown."""
    out = np.full(len(sessions), -1, dtype=np.int64)
    for i, s in enumerate(sessions):
        f = s.get("fold")
        if isinstance(f, Mapping):
            f = f.get("index")
        if f is not None:
            out[i] = int(f)
    return out


def c2st_scores(sim: Sequence[Mapping[str, Any]], human: Sequence[Mapping[str, Any]], seed: int = 0) -> dict[str, np.ndarray]:
    """Out-of-fold scores of every session with events: ``{"human": (scores, folds, positions),
    "sim": (...)}`` as arrays; a session's score is the mean log-odds "simulated" of its events.

    Cached by content (:func:`_content_key`: the two sides' events and folds, and the seed) for the
    life of the process: a leaderboard asks for the point estimate, the interval, the AUC column
    and the rank confidence of one row, each with its own copy of the session lists, and the
    scores depend only on what the key digests.
    """
    key = _content_key(sim, human, seed)
    hit = _CACHE.get(key)
    if hit is not None:
        return hit
    out = _fit(sim, human, seed)
    if len(_CACHE) > 256:
        _CACHE.clear()
    _CACHE[key] = out
    return out


def _content_key(sim: Sequence[Mapping[str, Any]], human: Sequence[Mapping[str, Any]], seed: int) -> str:
    """A digest of what :func:`_fit` reads: each side's sessions in order (events and fold), and the seed."""
    import hashlib

    h = hashlib.sha256(repr((seed, len(sim), len(human))).encode())
    for side in (sim, human):
        h.update(b"|side|")
        for s, f in zip(side, _folds(side).tolist()):
            ev = _events(s)
            if ev is None:
                h.update(repr((f, None)).encode())
                continue
            ev = np.ascontiguousarray(ev, dtype=np.float64)
            h.update(repr((f, ev.shape)).encode())
            h.update(ev.tobytes())
    return h.hexdigest()


def _side(sessions, label: float):
    folds = _folds(sessions)
    X, sess, pos = [], [], []
    for i, s in enumerate(sessions):
        ev = _events(s)
        if ev is None or len(ev) == 0 or folds[i] < 0:
            continue
        X.append(ev)
        sess.append(np.full(len(ev), len(pos)))
        pos.append(i)
    if not X:
        return None
    X = np.concatenate(X)
    sess = np.concatenate(sess)
    return X, sess, np.asarray(pos, dtype=np.int64), folds[np.asarray(pos, dtype=np.int64)], label


def _fold_logit(X: np.ndarray, y: np.ndarray, w: np.ndarray, X_test: np.ndarray, seed: int) -> np.ndarray:
    """One fold of the test: the classifier fitted on the other folds, the held-out events' log-odds."""
    from sklearn.ensemble import HistGradientBoostingClassifier
    from threadpoolctl import threadpool_limits

    from hirlbench_metrics.binning import weighted_binning

    # one core per process: a worker pool shares the machine; scikit-learn's bin edges, one
    # weighted-percentile call a column (hirlbench_metrics.binning)
    with threadpool_limits(1), weighted_binning():
        clf = HistGradientBoostingClassifier(random_state=seed, **_PARAMS)
        clf.fit(X, y, sample_weight=w / w.mean())
        p = np.clip(clf.predict_proba(X_test)[:, 1], 1e-6, 1 - 1e-6)
    return np.log(p / (1 - p))


def _design(sim, human) -> dict[str, Any] | None:
    """The test's events of both sides, their weights and the held-out folds to fit (None: a side has none)."""
    h, s = _side(human, 0.0), _side(sim, 1.0)
    if h is None or s is None:
        return None
    Xh, sh, ph, fh, _ = h
    Xs, ss, ps, fs, _ = s
    X = np.concatenate([Xh, Xs])
    y = np.r_[np.zeros(len(Xh)), np.ones(len(Xs))]
    sess = np.r_[sh, ss + len(ph)]
    fold = np.r_[fh, fs][sess]
    counts = np.bincount(sess)
    side_sessions = np.r_[np.full(len(ph), len(ph)), np.full(len(ps), len(ps))]
    w = 1.0 / (counts[sess] * side_sessions[sess])  # every session weighs 1, both sides the same in total
    tests = [fold == k for k in np.unique(fold)]
    tests = [t for t in tests if len(np.unique(y[t])) >= 2 and len(np.unique(y[~t])) >= 2]
    return {"X": X, "y": y, "w": w, "sess": sess, "counts": counts, "tests": tests,
            "ph": ph, "fh": fh, "ps": ps, "fs": fs}


def _fold_calls(d: dict[str, Any], seed: int) -> list[Any]:
    from joblib import delayed

    X, y, w = d["X"], d["y"], d["w"]
    return [delayed(_fold_logit)(X[~t], y[~t], w[~t], X[t], seed) for t in d["tests"]]


def _assemble(d: dict[str, Any] | None, fits: Sequence[np.ndarray]) -> dict[str, Any]:
    """Session scores (mean log-odds of their events) from the folds' fits."""
    if d is None:
        return {"human": (np.zeros(0), np.zeros(0, np.int64), np.zeros(0, np.int64)),
                "sim": (np.zeros(0), np.zeros(0, np.int64), np.zeros(0, np.int64))}
    sess, counts = d["sess"], d["counts"]
    logit = np.full(len(d["y"]), np.nan)
    for t, lg in zip(d["tests"], fits):
        logit[t] = lg
    total = np.bincount(sess, weights=np.nan_to_num(logit), minlength=len(counts))
    scored = np.bincount(sess, weights=~np.isnan(logit), minlength=len(counts))
    score = np.where(scored > 0, total / np.maximum(scored, 1), np.nan)
    ph, fh, ps, fs = d["ph"], d["fh"], d["ps"], d["fs"]
    nh = len(ph)
    keep_h, keep_s = ~np.isnan(score[:nh]), ~np.isnan(score[nh:])
    return {"human": (score[:nh][keep_h], fh[keep_h], ph[keep_h]),
            "sim": (score[nh:][keep_s], fs[keep_s], ps[keep_s])}


def _fit_many(pairs: Sequence[tuple[Any, Any, int]]) -> list[dict[str, Any]]:
    """:func:`_fit` of many ``(sim, human, seed)`` tests with all their fold fits in one joblib call:
    on the workers of an active ``joblib.parallel_config`` (the run's ``--jobs`` while its
    leaderboard is built), else in this process. Each fit is seeded alike, so the scores are the
    same whatever the number of workers."""
    from joblib import Parallel

    from hirlbench.fit import cache

    designs = [_design(sim, human) for sim, human, _ in pairs]
    keys = [None if d is None else _design_key(d, seed) for d, (_, _, seed) in zip(designs, pairs)]
    kept = [None if k is None else cache.load_entry("c2st", k, C2ST_CACHE_VERSION) for k in keys]
    todo = [i for i, d in enumerate(designs) if d is not None and kept[i] is None]
    calls = [c for i in todo for c in _fold_calls(designs[i], pairs[i][2])]
    fits = iter(Parallel()(calls) if calls else [])
    out = []
    for i, d in enumerate(designs):
        if d is None:
            out.append(_assemble(None, []))
            continue
        if kept[i] is not None:
            folds = kept[i]["fits"]
        else:
            folds = [next(fits) for _ in d["tests"]]
            cache.store_entry("c2st", keys[i], C2ST_CACHE_VERSION, {"fits": folds})
        out.append(_assemble(d, folds))
    return out


#: bump when what a kept test holds changes (:func:`_fit_many`'s ``c2st/`` cache entries)
C2ST_CACHE_VERSION = 1


def _design_key(d: dict[str, Any], seed: int) -> str:
    """The digest of a test's fold fits: its events, labels, weights and held-out folds, the seed,
    the classifier's parameters, and the code and library versions (``hirlbench.fit.cache``)."""
    import hashlib

    from hirlbench.fit import cache

    h = hashlib.sha256(repr((C2ST_CACHE_VERSION, int(seed), sorted(_PARAMS.items()),
                             cache.code_digest("hirlbench_metrics"))).encode())
    cache.update_with_arrays(h, *(np.asarray(a, dtype=np.float64) for a in (d["X"], d["y"], d["w"])),
                             *(np.asarray(t, dtype=bool) for t in d["tests"]))
    return h.hexdigest()


def _fit(sim, human, seed: int) -> dict[str, Any]:
    return _fit_many([(sim, human, seed)])[0]


def fold_auc(score_h: np.ndarray, fold_h: np.ndarray, score_s: np.ndarray, fold_s: np.ndarray) -> float:
    """AUC over (person, simulated session) pairs of the same fold: P(sim scored above person), ties ½."""
    correct, pairs = 0.0, 0.0
    for k in np.intersect1d(fold_h, fold_s):
        a, b = score_h[fold_h == k], score_s[fold_s == k]
        both = np.concatenate([a, b])
        ranks = _rankdata(both)
        correct += ranks[len(a):].sum() - len(b) * (len(b) + 1) / 2.0
        pairs += len(a) * len(b)
    return correct / pairs if pairs else NAN


def _rankdata(x: np.ndarray) -> np.ndarray:
    """Average ranks (1-based), as ``scipy.stats.rankdata``."""
    order = np.argsort(x, kind="mergesort")
    xs = x[order]
    ranks = np.empty(len(x))
    ranks[order] = np.arange(1, len(x) + 1)
    _, inv, cnt = np.unique(xs, return_inverse=True, return_counts=True)
    if (cnt > 1).any():
        sums = np.bincount(inv, weights=np.arange(1, len(x) + 1))
        ranks[order] = (sums / cnt)[inv]
    return ranks


def auc_to_realism(auc: float) -> float:
    """``clip(2 (1 − AUC), 0, 1)``: 1 when the classifier does no better than chance, 0 when it always wins."""
    return NAN if auc != auc else float(min(1.0, max(0.0, 2.0 * (1.0 - auc))))


def c2st_auc(sim: Sequence[Mapping[str, Any]], human: Sequence[Mapping[str, Any]]) -> float:
    """The classifier two-sample AUC between ``sim``'s and ``human``'s sessions (NaN without events)."""
    sc = c2st_scores(sim, human)
    return fold_auc(sc["human"][0], sc["human"][1], sc["sim"][0], sc["sim"][1])


def realism_score(sim: Sequence[Mapping[str, Any]], human: Sequence[Mapping[str, Any]]) -> float:
    """The headline realism: ``clip(2 (1 − c2st_auc), 0, 1)``."""
    return auc_to_realism(c2st_auc(sim, human))


def _prepare(sim: Sequence[Mapping[str, Any]], human: Sequence[Mapping[str, Any]]) -> Callable[[np.ndarray, np.ndarray], float]:
    """``f(idx_sim, idx_human)``: the realism of a resample of the two lists, the scores held fixed."""
    sc = c2st_scores(sim, human)
    return _resampler(sc)


def _resampler(sc: dict[str, Any]) -> Callable[[np.ndarray, np.ndarray], float]:
    score_h, fold_h, pos_h = sc["human"]
    score_s, fold_s, pos_s = sc["sim"]
    at_h = _position_map(pos_h)
    at_s = _position_map(pos_s)

    def f(idx_a: np.ndarray, idx_b: np.ndarray) -> float:
        ia = at_s(idx_a)
        ib = at_h(idx_b)
        return auc_to_realism(fold_auc(score_h[ib], fold_h[ib], score_s[ia], fold_s[ia]))

    return f


def _position_map(pos: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    """Session positions of a resample -> indices into the scored arrays (unscored sessions dropped)."""
    size = int(pos.max()) + 1 if len(pos) else 0
    lookup = np.full(size, -1, dtype=np.int64)
    lookup[pos] = np.arange(len(pos))

    def at(idx: np.ndarray) -> np.ndarray:
        idx = np.asarray(idx, dtype=np.int64)
        idx = idx[idx < size]
        got = lookup[idx]
        return got[got >= 0]

    return at


realism_score.prepare = _prepare  # type: ignore[attr-defined]


def human_ceiling(human: Sequence[Mapping[str, Any]], n_sim: int, *, n_splits: int = 200, seed: int = 0,
                  confidence: float = 0.95) -> dict[str, Any]:
    """The realism people reach against other people, at a teacher's sample sizes.

    ``min(n_splits, CEILING_SPLITS)`` times, the people of every fold are split at random into two
    halves and the halves are tested against each other by the same procedure (:func:`c2st_scores`);
    each split's AUC − ½ is rescaled from the halves' sizes ``(a, b)`` to ``(n_sim, n_human)`` by
    the null scaling of the AUC's standard deviation, ``sqrt((1/n_sim + 1/n_human) / (1/a + 1/b))``.
    ``sigma`` is the root mean square of those rescaled deviations (around ½, the null's centre):
    how far a perfect generator's AUC strays from ½ at these sizes. With AUC ~ N(½, sigma²) the
    realism ``clip(2 (1 − AUC), 0, 1)`` of a perfect generator has mean ``1 − 2 sigma / sqrt(2 pi)``
    (the estimate) and its central ``confidence`` interval is ``[1 − 2 z sigma, 1]`` (z the normal
    quantile): a perfect generator lands inside it that often. A normal model rather than the
    splits' own quantiles, because the splits re-use the same people: ten of them would give a
    falsely narrow interval.
    """
    people = [s for s in human if _events(s) is not None and len(_events(s)) and _folds([s])[0] >= 0]
    n = len(people)
    if n < 4 or n_sim <= 0:
        return {"estimate": NAN, "low": NAN, "high": NAN, "n_splits": 0}
    folds = _folds(people)
    rng = np.random.default_rng(seed)
    splits = []
    for _ in range(min(n_splits, CEILING_SPLITS)):
        side = np.zeros(n, dtype=bool)
        for k in np.unique(folds):
            members = rng.permutation(np.flatnonzero(folds == k))
            side[members[: len(members) // 2]] = True
        if rng.random() < 0.5:  # which half plays "people" is a coin flip too
            side = ~side
        a = [people[i] for i in np.flatnonzero(~side)]
        b = [people[i] for i in np.flatnonzero(side)]
        splits.append((b, a, int(rng.integers(2**31))))
    key = _ceiling_key(people, folds, seed, len(splits))
    aucs = _read_ceiling(key)
    if aucs is None:  # every split's fold fits in one parallel call
        aucs = [fold_auc(sc["human"][0], sc["human"][1], sc["sim"][0], sc["sim"][1]) for sc in _fit_many(splits)]
        _write_ceiling(key, aucs)
    devs = []
    for (b, a, _), auc in zip(splits, aucs):
        if auc != auc:
            continue
        scale = math.sqrt((1.0 / n_sim + 1.0 / n) / (1.0 / len(a) + 1.0 / len(b)))
        devs.append((auc - 0.5) * scale)
    if not devs:
        return {"estimate": NAN, "low": NAN, "high": NAN, "n_splits": 0}
    from scipy.stats import norm

    sigma = float(np.sqrt(np.mean(np.square(devs))))
    z = float(norm.ppf(1 - (1 - confidence) / 2))
    return {"estimate": 1.0 - 2.0 * sigma / math.sqrt(2.0 * math.pi), "low": max(0.0, 1.0 - 2.0 * z * sigma),
            "high": 1.0, "sigma_auc": sigma, "n_splits": len(devs)}


#: bump when the test's procedure changes: cached ceilings of another version are not read
CEILING_CACHE_VERSION = 1


def _ceiling_key(people: Sequence[Mapping[str, Any]], folds: np.ndarray, seed: int, n_splits: int) -> str:
    """A digest of everything the people-vs-people splits depend on: the people's events and folds,
    the seed, the number of splits, the classifier's settings and scikit-learn's version."""
    import hashlib

    import sklearn

    h = hashlib.sha256(repr((CEILING_CACHE_VERSION, seed, n_splits, sorted(_PARAMS.items()),
                             sklearn.__version__)).encode())
    for s, f in zip(people, folds.tolist()):
        ev = np.ascontiguousarray(_events(s), dtype=np.float64)
        h.update(repr((f, ev.shape)).encode())
        h.update(ev.tobytes())
    return h.hexdigest()


def _ceiling_dir() -> Any:
    """Where computed ceilings are kept: ``c2st-ceiling`` under :func:`hirlbench.fit.cache.cache_root`
    (``$HIRLBENCH_CACHE``, else ``~/.cache/hirlbench``), or None when ``HIRLBENCH_CACHE`` is ``off``."""
    from hirlbench.fit.cache import cache_root

    root = cache_root()
    return None if root is None else root / "c2st-ceiling"


def _read_ceiling(key: str) -> list[float] | None:
    """The split AUCs computed before for ``key`` (None when not cached or unreadable)."""
    import json

    folder = _ceiling_dir()
    if folder is None:
        return None
    try:
        data = json.loads((folder / f"{key}.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    aucs = data.get("aucs") if isinstance(data, dict) else None
    if not isinstance(aucs, list) or not all(isinstance(a, (int, float)) for a in aucs):
        return None
    return [float(a) for a in aucs]


def _write_ceiling(key: str, aucs: Sequence[float]) -> None:
    """Keep the split AUCs for the next leaderboard of the same people (:func:`hirlbench.fit.cache.write_entry`:
    atomic; a folder that cannot be written only means the next one computes them again)."""
    import json

    from hirlbench.fit.cache import write_entry

    folder = _ceiling_dir()
    if folder is not None:
        write_entry(folder, f"{key}.json", json.dumps({"aucs": [float(a) for a in aucs]}).encode())


def rank_confidence(sim_sets: Sequence[Sequence[Mapping[str, Any]]], human: Sequence[Mapping[str, Any]],
                    *, n_resamples: int = 200, seed: int = 0, confidence: float = 0.95) -> list[dict[str, Any]]:
    """Per teacher: the central ``confidence`` range of its rank by realism over resamples of the
    sessions (people shared by all teachers in a resample, each teacher's own sessions), and the
    share of resamples holding its point rank. Scores are fixed (one fit per teacher)."""
    fns = [_resampler(c2st_scores(s, human)) for s in sim_sets]
    point = np.array([f(np.arange(len(s)), np.arange(len(human))) for f, s in zip(fns, sim_sets)])
    rank_of = _ranks(point)
    rng = np.random.default_rng(seed)
    draws = np.empty((n_resamples, len(fns)))
    for r in range(n_resamples):
        ib = rng.integers(len(human), size=len(human)) if len(human) else np.zeros(0, np.int64)
        for j, (f, s) in enumerate(zip(fns, sim_sets)):
            ia = rng.integers(len(s), size=len(s)) if len(s) else np.zeros(0, np.int64)
            draws[r, j] = f(ia, ib)
    ranks = np.array([_ranks(d) for d in draws])
    lo_q, hi_q = (1 - confidence) / 2, 1 - (1 - confidence) / 2
    out = []
    for j in range(len(fns)):
        lo, hi = np.quantile(ranks[:, j], [lo_q, hi_q], method="nearest") if len(ranks) else (rank_of[j], rank_of[j])
        out.append({"rank": int(rank_of[j]), "rank_low": int(min(lo, rank_of[j])), "rank_high": int(max(hi, rank_of[j])),
                    "p_rank": float(np.mean(ranks[:, j] == rank_of[j])) if len(ranks) else 1.0})
    return out


def _ranks(values: np.ndarray) -> np.ndarray:
    """1 = highest; NaN last; ties share the better rank."""
    v = np.where(np.isnan(values), -np.inf, values)
    return np.array([1 + int(np.sum(v > x)) for x in v])
