"""Vectorised teaching sessions: many sessions of one teacher on one task, advanced in lock-step.

:func:`run_sessions_vectorised` runs n sessions over one
:class:`~hirlbench_panda.batch.BatchGridEnv` (the kinematic backend as arrays) with the n
learners' Q and feedback-delta tables as ``(n, n_states, 6)`` arrays. Each step advances every
session still running by one action; a finished session is masked out. The semantics are
those of :func:`hirlbench.session.run_session`, line by line:

- the teacher decides *before* the learner's action is executed, from the features of the
  moment (the one feature function, :func:`hirlbench.data.features.compute_features`, called on
  a dict of arrays for all deciding sessions at once);
- feedback judges the learner's action of this step; a demonstration replaces it and plays on
  one move per step (the teacher is not asked while it plays); a demonstration ends with its
  episode;
- budgets: an answer over budget is ignored and counted (``ignored_over_budget``);
- the session is *Done* at the first goal reached by a learner-chosen move, *Time* at its time
  limit; afterwards the greedy policy is evaluated without a teacher (vectorised too).

Randomness: every session gets the streams of :func:`hirlbench.session.session_seeds` from
its own seed (learner, teacher, evaluation); the learner's Boltzmann + Advise policy is sampled
by inverse CDF with one uniform per decision from the learner stream, which is exactly what
``Generator.choice(6, p=p)`` does in the scalar learner. Sessions are therefore independent of
how they are grouped into batches, and, because the vectorised arithmetic reproduces the
scalar one, a vectorised session equals the scalar kinematic session of the same seed (tested
on rows and outcomes).

Teachers: a *learned* teacher (a decision model + :class:`~hirlbench.deploy.ContentPolicy`:
a :class:`LearnedPlan`, a :class:`~hirlbench.deploy.DeployedTeacher`, or a run's learned
``TeacherPlan`` with ``extra["content_policy"]``) is answered with ONE ``predict_proba`` call per
step for the whole batch; the content policy is then asked only for the sessions that
intervene. Any other teacher is scripted: each session has its own teacher object whose
``decide(StepContext)`` is called in a Python loop, with a per-session view of the batch env
(:class:`~hirlbench_panda.batch.BatchEnvView`) as ``env`` and a per-session
:class:`LearnerView` as ``learner``.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np
import pandas as pd

from hirlbench.data.features import FEATURES, compute_features
from hirlbench.data.schema import REQUIRED_COLUMNS
from hirlbench.guard import validate_decision
from hirlbench.learner import N_ACTIONS, LearnerParams, advise_probabilities, shaped_policy
from hirlbench.session import SessionConfig, session_seeds
from hirlbench.teaching import DEMONSTRATION, FEEDBACK, LABELS, Demonstration, Feedback, SessionContext, StepContext

#: sessions per lock-step batch by default (memory: batch x states x 6 x 8 bytes per table)
DEFAULT_BATCH_SIZE = 1000
#: learner uniforms drawn per refill of a session's buffer
UNIFORM_BLOCK = 256
_GREEDY_TIE = 1e-12  # as AdviseQLearner.greedy_action


@dataclass
class LearnedPlan:
    """A learned teacher as the vectorised loop deploys it (the parts of a DeployedTeacher).

    ``predictor``: ``predict_proba(X) -> (m, 3)`` and ``predict_labels(proba, X) -> (m,)``
    (a :class:`hirlbench.compile.CompiledModel`; ``predict_label(proba, x)`` per row is accepted
    too). ``decision``: ``"argmax"`` (the fitted model's label) or ``"sample"``.
    """

    predictor: Any
    policy: Any
    decision: str = "argmax"


# --- the learners ------------------------------------------------------------------------------


class BatchLearner:
    """The Q and feedback-delta tables of n :class:`~hirlbench.learner.AdviseQLearner` s.

    ``q[i, s, a]`` and ``delta[i, s, a]`` for session ``i`` and state number ``s`` (cell +
    subgoal * n_cells). Every formula is the scalar learner's, applied to rows.
    """

    def __init__(self, params: LearnerParams, n: int, n_states: int, max_feedback: int):
        self.params = params
        self.n, self.n_states = n, n_states
        self.q = np.full((n, n_states, N_ACTIONS), params.initial_q)
        self.delta = np.zeros((n, n_states, N_ACTIONS), dtype=np.int32)
        self._q2 = self.q.reshape(n * n_states, N_ACTIONS)
        self._d2 = self.delta.reshape(n * n_states, N_ACTIONS)
        # P_F for every reachable delta (|delta| <= feedback budget): the same elementwise function
        self._offset = int(max(max_feedback, 0))
        self._advise = None
        if self._offset <= 100_000:
            self._advise = advise_probabilities(np.arange(-self._offset, self._offset + 1, dtype=float), params.consistency)

    def policy(self, idx: np.ndarray, s: np.ndarray) -> np.ndarray:
        """(m, 6) shaped policies ``pi(.|s)`` of sessions ``idx`` in states ``s`` (see ``shaped_policy``)."""
        rows = idx * self.n_states + s
        q = self._q2[rows]
        z = (q - q.max(axis=1, keepdims=True)) / self.params.tau
        boltz = np.exp(z)
        boltz /= boltz.sum(axis=1, keepdims=True)
        d = self._d2[rows]
        p = boltz * (self._advise[d + self._offset] if self._advise is not None else advise_probabilities(d, self.params.consistency))
        p /= p.sum(axis=1, keepdims=True)
        return p

    def sample(self, idx: np.ndarray, s: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Actions drawn from the shaped policies by inverse CDF with uniforms ``u`` (one per session)."""
        cdf = np.cumsum(self.policy(idx, s), axis=1)
        cdf /= cdf[:, -1:]
        return np.minimum((cdf <= u[:, None]).sum(axis=1), N_ACTIONS - 1)

    def greedy(self, idx: np.ndarray, s: np.ndarray, ties: "_TieBreaker") -> np.ndarray:
        """argmax of the shaped policy; ties broken at random from each session's evaluation stream."""
        p = self.policy(idx, s)
        best = p >= p.max(axis=1, keepdims=True) - _GREEDY_TIE
        actions = np.argmax(best, axis=1)
        count = best.sum(axis=1)
        tied = np.flatnonzero(count > 1)
        if tied.size:
            ranks = ties.integers(idx[tied], count[tied])
            actions[tied] = np.argmax(np.cumsum(best[tied], axis=1) > ranks[:, None], axis=1)
        return actions

    def observe(self, idx, s, a, r, s2, terminated) -> None:
        """One Q-learning update per session from (s, a, r, s2)."""
        rows = idx * self.n_states + s
        target = np.where(terminated, r, r + self.params.gamma * self._q2[idx * self.n_states + s2].max(axis=1))
        qa = self._q2[rows, a]
        self._q2[rows, a] = qa + self.params.alpha * (target - qa)

    def receive_feedback(self, idx, s, a, values) -> None:
        """delta[i, s, a] += value (+1 / -1)."""
        self._d2[idx * self.n_states + s, a] += values


class LearnerView:
    """One session's learner, seen through the :class:`~hirlbench.learner.AdviseQLearner` read API.

    ``q_values(state)`` is a view of the batch table, like the scalar learner's; teachers read it
    before this step's update, as in the scalar loop.
    """

    __slots__ = ("_b", "_i", "_index", "params")

    def __init__(self, batch: BatchLearner, i: int, state_index: dict[str, int]):
        self._b, self._i, self._index = batch, int(i), state_index
        self.params = batch.params

    def q_values(self, state: str) -> np.ndarray:
        return self._b.q[self._i, self._index[state]]

    def feedback_delta(self, state: str) -> np.ndarray:
        return self._b.delta[self._i, self._index[state]].astype(float)

    def action_probabilities(self, state: str) -> np.ndarray:
        return shaped_policy(self.q_values(state), self.feedback_delta(state), self.params.tau, self.params.consistency)


class _Uniforms:
    """Per-session uniform streams, drawn ahead in blocks (the same numbers as one draw at a time)."""

    def __init__(self, rngs: Sequence[np.random.Generator], block: int = UNIFORM_BLOCK):
        self.rngs, self.block = rngs, block
        self.buf = np.empty((len(rngs), block))
        self.pos = np.full(len(rngs), block)

    def draw(self, idx: np.ndarray) -> np.ndarray:
        pos = self.pos[idx]
        empty = pos >= self.block
        if empty.any():
            for i in idx[empty].tolist():
                self.rngs[i].random(out=self.buf[i])
            pos = np.where(empty, 0, pos)
        self.pos[idx] = pos + 1
        return self.buf[idx, pos]


class _StepData:
    """One step's values for the deciding sessions, as arrays; Python lists made on first use."""

    __slots__ = ("X", "keys", "learners", "envs", "sessions", "_raw", "_lists")

    def __init__(self, X, keys, learners, envs, sessions, **columns):
        self.X, self.keys, self.learners, self.envs, self.sessions = X, keys, learners, envs, sessions
        self._raw = columns
        self._lists: dict[str, list] = {}

    def col(self, name: str) -> list:
        out = self._lists.get(name)
        if out is None:
            raw = self.X if name == "X" else self.sessions if name == "sessions" else self._raw[name]
            out = self._lists[name] = raw.tolist()
        return out


def _field(name: str) -> property:
    return property(lambda self: self._d.col(name)[self._w], doc=f"StepContext.{name}")


class _LazyStepContext(StepContext):
    """A :class:`~hirlbench.teaching.StepContext` of one session whose fields are read on access.

    The same values as the scalar loop's context; building one costs a fraction of a
    microsecond, so a teacher that reads little (``none``) costs little.
    """

    __slots__ = ("_d", "_w")

    def __init__(self, data: _StepData, w: int):  # noqa: D107 - no dataclass __init__
        self._d, self._w = data, w

    @property
    def features(self) -> np.ndarray:
        return self._d.X[self._w]

    @property
    def feature_values(self) -> dict[str, float]:
        return dict(zip(FEATURES, self._d.col("X")[self._w]))

    @property
    def state_key(self) -> str:
        return self._d.keys[self._d.col("s")[self._w]]

    @property
    def learner(self) -> Any:
        return self._d.learners[self._d.col("sessions")[self._w]]

    @property
    def env(self) -> Any:
        return self._d.envs[self._d.col("sessions")[self._w]]

    learner_action = _field("learner_action")
    last_action = _field("last_action")
    episode = _field("episode")
    step = _field("step")
    session_step = _field("session_step")
    demo_budget_left = _field("demo_budget_left")
    feedback_budget_left = _field("feedback_budget_left")
    distance_to_goal = _field("distance_to_goal")
    cum_reward = _field("cum_reward")


class _TieBreaker:
    """``rngs[i].integers(0, k)`` for many sessions at once, the same numbers as the calls.

    ``Generator.choice(candidates)`` (the scalar learner's tie-break) is ``integers(0, k)``, which
    for ``k < 2**32`` is Lemire's multiply-shift on the bit generator's 32-bit outputs (PCG64:
    the low, then the high half of each 64-bit output). This replays it from blocks of
    ``random_raw`` outputs, vectorised; where that cannot be confirmed to equal NumPy's own
    calls (:func:`_lemire_is_exact`), it calls ``integers`` one by one.
    """

    def __init__(self, rngs: Sequence[np.random.Generator], block: int = 64):
        self.rngs = rngs
        self.exact_vectorised = _lemire_is_exact() and all(type(r.bit_generator).__name__ == "PCG64" for r in rngs)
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


_LEMIRE_EXACT: bool | None = None


def _lemire_is_exact() -> bool:
    """Whether :class:`_TieBreaker`'s replay equals ``Generator.integers`` on this NumPy (checked once)."""
    global _LEMIRE_EXACT
    if _LEMIRE_EXACT is None:
        ks = np.resize(np.array([2, 3, 4, 5, 6, 3, 2, 5], dtype=np.int64), 3000)
        ref = np.random.default_rng(20240611)
        want = np.array([ref.integers(0, k) for k in ks.tolist()])
        _LEMIRE_EXACT = True  # let the replay run once
        tb = _TieBreaker([np.random.default_rng(20240611)], block=7)
        got = np.concatenate([tb.integers(np.zeros(1, np.int64), ks[j : j + 1]) for j in range(len(ks))])
        _LEMIRE_EXACT = bool(np.array_equal(want, got))
    return _LEMIRE_EXACT


_HASH = np.array([0x9E3779B97F4A7C15, 0xC2B2AE3D27D4EB4F, 0x165667B19E3779F9,
                  0xD6E8FEB86659FD93, 0xFF51AFD7ED558CCD, 0xC4CEB9FE1A85EC53], dtype=np.uint64)


def _predict_unique(predictor: Any, X: np.ndarray) -> np.ndarray:
    """``predictor.predict_proba(X)`` in one call on the distinct rows of ``X`` only.

    Sessions in lock-step often share a feature row (same step, budgets, cell); a row's
    probabilities do not depend on the other rows of the call, so predicting each distinct row
    once and spreading the answers back gives exactly ``predict_proba(X)``. Rows are grouped by a
    hash of their bytes and the grouping is verified (no collision can merge different rows).
    """
    if len(X) < 8 or X.shape[1] != len(_HASH):
        return predictor.predict_proba(X)
    with np.errstate(over="ignore"):
        h = (np.ascontiguousarray(X).view(np.uint64) * _HASH).sum(axis=1)
    _, first, inverse = np.unique(h, return_index=True, return_inverse=True)
    if len(first) > 0.9 * len(X) or not np.array_equal(X[first][inverse], X):
        return predictor.predict_proba(X)
    return np.asarray(predictor.predict_proba(X[first]))[inverse]


# --- teachers ----------------------------------------------------------------------------------


def _resolve_teacher(teachers_or_plan: Any, n: int, extra: dict[str, Any]) -> tuple[str, Any]:
    """("learned", LearnedPlan) or ("scripted", factory(k) -> teacher of session k)."""
    from hirlbench.deploy import DECISION_MODES

    t = teachers_or_plan
    if isinstance(t, str):
        from hirlbench.plugins import get_registry

        spec = get_registry().teacher(t)
        if spec.family == "learned":
            raise ValueError(f"teacher {t!r} is learned: fit and compile it first and pass a LearnedPlan")
        return "scripted", lambda k: spec.build()
    if hasattr(t, "predictor") and getattr(t, "predictor", None) is not None:
        policy = getattr(t, "policy", None) or extra.get("content_policy")
        if policy is None:
            raise ValueError("a learned teacher needs a content policy (LearnedPlan.policy or extra['content_policy'])")
        decision = getattr(t, "decision", "argmax")
        if decision not in DECISION_MODES:
            raise ValueError(f"decision must be one of {DECISION_MODES}, got {decision!r}")
        return "learned", LearnedPlan(t.predictor, policy, decision)
    if getattr(t, "family", None) == "scripted" and hasattr(t, "name") and hasattr(t, "params") and not hasattr(t, "build"):
        from hirlbench.plugins import get_registry  # a run's TeacherPlan

        spec = get_registry().teacher(t.name)
        params = dict(t.params)
        return "scripted", lambda k: spec.build(**params)
    if hasattr(t, "build") and getattr(t, "family", None) is not None:  # a TeacherSpec
        if t.family == "learned":
            raise ValueError(f"teacher {t.name!r} is learned: fit and compile it first and pass a LearnedPlan")
        return "scripted", lambda k: t.build()
    if isinstance(t, (list, tuple)):
        if len(t) != n:
            raise ValueError(f"got {len(t)} teachers for {n} sessions: pass one per session, or a factory")
        return "scripted", lambda k: t[k]
    if hasattr(t, "decide"):
        raise ValueError("one teacher object cannot serve many sessions: pass one per session, or a factory")
    if callable(t):
        return "scripted", lambda k: t()
    raise TypeError(f"cannot run {t!r} as a teacher: expected a LearnedPlan, teachers, a factory or a teacher name")


def _fresh(seed: int | np.random.SeedSequence) -> int | np.random.SeedSequence:
    """A copy of a SeedSequence (spawning children mutates it; the caller's stays untouched)."""
    if isinstance(seed, np.random.SeedSequence):
        return np.random.SeedSequence(
            seed.entropy, spawn_key=seed.spawn_key, pool_size=seed.pool_size, n_children_spawned=seed.n_children_spawned
        )
    return seed


def _make_batch_env(task: Any, n: int):
    if isinstance(task, str):
        from hirlbench.plugins import get_registry

        return get_registry().task(task).make_batch(n)
    return task(n)


# --- the loop ----------------------------------------------------------------------------------


def run_sessions_vectorised(
    task: str | Callable[[int], Any],
    teachers_or_plan: Any,
    seeds: Sequence[int | np.random.SeedSequence],
    config: SessionConfig | None = None,
    *,
    record_rows: bool = False,
    session_ids: Sequence[str] | None = None,
    participant_id: str = "",
    extra: dict[str, Any] | None = None,
    batch_size: int | None = DEFAULT_BATCH_SIZE,
) -> list[dict[str, Any]]:
    """Run one session per seed of ``teachers_or_plan`` on ``task``, in lock-step batches.

    ``task``: a built-in task name (a :class:`~hirlbench_panda.batch.BatchGridEnv`), or a
    callable ``n -> batch env``. ``teachers_or_plan``: a :class:`LearnedPlan` /
    ``DeployedTeacher`` / learned ``TeacherPlan`` (needs ``extra["content_policy"]``), or a
    scripted teacher: a registry name, a ``TeacherSpec``, a run's scripted ``TeacherPlan``, a
    factory called once per session, or a list of one teacher object per session.

    Returns one dict per seed, in order: ``outcome`` (the keys of ``run_session``'s outcome),
    ``trace`` (the keys of :func:`hirlbench.results.session_trace`), ``content_sources`` (the
    learned teacher's content-policy counts; ``{}`` for scripted ones), ``session_id`` and
    ``rows`` (the schema v1 frame when ``record_rows``, else None). Results do not depend on
    ``batch_size`` or on how sessions are grouped.
    """
    config = config or SessionConfig()
    extra = dict(extra or {})
    seeds = list(seeds)
    n = len(seeds)
    ids = list(session_ids) if session_ids is not None else [f"session-{k}" for k in range(n)]
    if len(ids) != n:
        raise ValueError(f"got {len(ids)} session ids for {n} seeds")
    kind, teacher = _resolve_teacher(teachers_or_plan, n, extra)
    size = n if not batch_size else int(batch_size)
    out: list[dict[str, Any]] = []
    for start in range(0, n, max(size, 1)):
        stop = min(start + size, n)
        out.extend(
            _run_batch(
                task, kind, teacher, range(start, stop), seeds[start:stop], ids[start:stop], config,
                record_rows, participant_id, extra,
            )
        )
    return out


def _run_batch(task, kind, teacher, ks, seeds, ids, config: SessionConfig, record_rows, participant_id, extra):
    n = len(seeds)
    env = _make_batch_env(task, n)
    task_name = env.task_name
    sps = float(env.seconds_per_step)
    time_limit = config.time_limit_s if config.time_limit_s is not None else env.session_time_limit
    max_steps = int(round(time_limit / sps))
    demo_budget, fb_budget = int(config.demo_budget), int(config.feedback_budget)
    n_cells = env.n_cells
    distance = env.distance_by_state  # indexed by state number
    keys = env.state_keys

    streams = [session_seeds(_fresh(s)) for s in seeds]
    learner = BatchLearner(config.learner, n, env.n_states, fb_budget)
    uniforms = _Uniforms([np.random.default_rng(ss["learner"]) for ss in streams])
    teacher_rngs = [np.random.default_rng(ss["teacher"]) for ss in streams]
    views = [env.view(i) for i in range(n)]
    lviews = [LearnerView(learner, i, env.state_index_of) for i in range(n)]
    sources = [Counter() for _ in range(n)]
    teachers: list[Any] = []
    if kind == "scripted":
        for i, k in enumerate(ks):
            t = teacher(k)
            t.reset(
                SessionContext(
                    task_name=task_name, env=views[i], learner=lviews[i], demo_budget=demo_budget,
                    feedback_budget=fb_budget, seconds_per_step=sps, rng=teacher_rngs[i],
                    session_id=ids[i], participant_id=participant_id, extra=dict(extra),
                )
            )
            teachers.append(t)
    else:
        plan: LearnedPlan = teacher
        predictor = plan.predictor
        batch_labels = getattr(predictor, "predict_labels", None)
        from hirlbench.deploy import answer

    i64 = np.int64
    active = np.full(n, max_steps > 0)
    need_reset = active.copy()
    episode = np.zeros(n, i64)
    step = np.zeros(n, i64)
    session_step = np.zeros(n, i64)
    cum_reward = np.zeros(n)
    total_reward = np.zeros(n)
    cum_demo = np.zeros(n, i64)
    cum_fb = np.zeros(n, i64)
    n_demos = np.zeros(n, i64)
    n_fb_pos = np.zeros(n, i64)
    ign_demo = np.zeros(n, i64)
    ign_fb = np.zeros(n, i64)
    last_action = np.full(n, -1, i64)
    done = np.zeros(n, bool)
    attempts = np.zeros(n, i64)
    queue = np.zeros((n, 16), i64)
    qpos = np.zeros(n, i64)
    qlen = np.zeros(n, i64)
    demo_events: list[tuple[int, float]] = []
    fb_events: list[tuple[np.ndarray, np.ndarray]] = []
    chunks: list[dict[str, np.ndarray]] = []
    demo_budget_arr = np.full(n, demo_budget, i64)
    fb_budget_arr = np.full(n, fb_budget, i64)

    while True:
        act = np.flatnonzero(active)
        if act.size == 0:
            break
        r = act[need_reset[act]]
        if r.size:
            episode[r] += 1
            env.reset_index(r)
            step[r] = 0
            cum_reward[r] = 0.0
            last_action[r] = -1
            qpos[r] = 0
            qlen[r] = 0
            need_reset[r] = False
        step[act] += 1
        session_step[act] += 1
        st = step[act]
        sst = session_step[act]
        s = env.cell[act] + env.subgoal[act] * n_cells
        dist = distance[s]
        t_ep = (st - 1) * sps
        t_se = (sst - 1) * sps
        m = act.size
        label = np.zeros(m, np.int8)
        fbval = np.zeros(m, i64)
        action = np.empty(m, i64)
        in_demo = qpos[act] < qlen[act]
        kd = np.flatnonzero(in_demo)
        if kd.size:
            d = act[kd]
            action[kd] = queue[d, qpos[d]]
            qpos[d] += 1
            label[kd] = DEMONSTRATION
        kk = np.flatnonzero(~in_demo)
        if kk.size:
            d = act[kk]
            sd = s[kk]
            learner_action = learner.sample(d, sd, uniforms.draw(d))
            action[kk] = learner_action
            X = compute_features(
                {
                    "cum_demo_steps": cum_demo[d],
                    "demo_budget": demo_budget_arr[d],
                    "cum_feedback": cum_fb[d],
                    "feedback_budget": fb_budget_arr[d],
                    "t_episode": t_ep[kk],
                    "t_session": t_se[kk],
                    "distance_to_goal": dist[kk],
                    "cum_reward": cum_reward[d],
                }
            )
            step_data = _StepData(
                X=X, keys=keys, s=sd, learner_action=learner_action, last_action=last_action[d],
                episode=episode[d], step=st[kk], session_step=sst[kk], demo_budget_left=demo_budget - cum_demo[d],
                feedback_budget_left=fb_budget - cum_fb[d], distance_to_goal=dist[kk], cum_reward=cum_reward[d],
                learners=lviews, envs=views, sessions=d,
            )
            if kind == "learned":
                decide = getattr(predictor, "decide_labels", None)
                if plan.decision == "argmax" and decide is not None:
                    labels = np.asarray(decide(X))  # one call; stage 2 only where it matters
                elif plan.decision == "argmax":
                    proba = _predict_unique(predictor, X)
                    if batch_labels is not None:
                        labels = np.asarray(batch_labels(proba, X))
                    else:
                        labels = np.array([predictor.predict_label(proba[w : w + 1], X[w : w + 1]) for w in range(len(d))])
                else:
                    proba = _predict_unique(predictor, X)
                    p = proba / proba.sum(axis=1, keepdims=True)
                    cdf = np.cumsum(p, axis=1)
                    cdf /= cdf[:, -1:]
                    u = np.array([teacher_rngs[i].random() for i in d.tolist()])
                    labels = np.minimum((cdf <= u[:, None]).sum(axis=1), 2)
                ask = np.flatnonzero(
                    ((labels == DEMONSTRATION) & (demo_budget - cum_demo[d] > 0))
                    | ((labels == FEEDBACK) & (fb_budget - cum_fb[d] > 0))
                )
                calls = ((w, int(labels[w])) for w in ask.tolist())
            else:
                calls = ((w, None) for w in range(len(d)))
            d_l = d.tolist()
            for w, lab in calls:
                i = d_l[w]
                ctx = _LazyStepContext(step_data, w)
                if lab is None:
                    decision = teachers[i].decide(ctx)
                else:
                    decision = answer(lab, ctx, plan.policy, teacher_rngs[i], sources[i])
                decision = validate_decision(decision)  # the one rule, shared with the scalar loop
                if decision is None:
                    continue
                j = kk[w]
                if isinstance(decision, Demonstration):
                    left = step_data.col("demo_budget_left")[w]
                    if left > 0:
                        n_demos[i] += 1
                        acts = decision.actions[:left]
                        action[j] = acts[0]
                        rest = len(acts) - 1
                        if rest > queue.shape[1]:
                            queue = np.concatenate([queue, np.zeros((n, max(rest, queue.shape[1])), i64)], axis=1)
                        queue[i, :rest] = acts[1:]
                        qpos[i] = 0
                        qlen[i] = rest
                        label[j] = DEMONSTRATION
                        demo_events.append((i, float(t_se[j])))
                    else:
                        ign_demo[i] += 1
                elif isinstance(decision, Feedback):
                    if step_data.col("feedback_budget_left")[w] > 0:
                        label[j] = FEEDBACK
                        fbval[j] = decision.value
                    else:
                        ign_fb[i] += 1

        rew, term, trunc, _kind, _reached = env.step_index(act, action)
        s2 = env.cell[act] + env.subgoal[act] * n_cells
        learner.observe(act, s, action, rew, s2, term)
        is_demo = label == DEMONSTRATION
        if record_rows:
            chunks.append(
                {
                    "i": act, "episode": episode[act].copy(), "step": st, "t_episode": t_ep, "t_session": t_se,
                    "s": s, "action": action, "reward": rew, "cum_reward": cum_reward[act].copy(), "dist": dist,
                    "label": label, "fbval": fbval, "demo": n_demos[act].copy(),
                    "cum_demo": cum_demo[act].copy(), "cum_fb": cum_fb[act].copy(), "success": term,
                }
            )
        kf = np.flatnonzero(label == FEEDBACK)
        if kf.size:
            f = act[kf]
            learner.receive_feedback(f, s[kf], action[kf], fbval[kf])
            cum_fb[f] += 1
            n_fb_pos[f] += fbval[kf] > 0
            fb_events.append((f, t_se[kf]))
        cum_demo[act[is_demo]] += 1
        cum_reward[act] += rew
        total_reward[act] += rew
        last_action[act] = action
        goal = term & ~is_demo
        if goal.any():
            g = act[goal]
            done[g] = True
            attempts[g] = episode[g]
        need_reset[act[term | trunc]] = True
        active[act[goal | (sst >= max_steps)]] = False

    ties = _TieBreaker([np.random.default_rng(ss["eval"]) for ss in streams])
    greedy_success, greedy_ratio = _greedy_evaluation(env, learner, ties, config.eval_episodes)
    traces = _traces(n, session_step, sps, demo_events, fb_events)
    frames = _frames(chunks, n, ids, participant_id, task_name, keys, demo_budget, fb_budget) if record_rows else [None] * n
    results = []
    for i in range(n):
        ok = bool(done[i])
        steps = int(session_step[i])
        outcome = {
            "outcome": "Done" if ok else "Time",
            "success": ok,
            "attempts": int(attempts[i]) if ok else None,
            "time_to_completion": steps * sps if ok else None,
            "episodes": int(episode[i]),
            "steps": steps,
            "session_time": steps * sps,
            "total_reward": float(total_reward[i]),
            "demo_steps": int(cum_demo[i]),
            "demonstrations": int(n_demos[i]),
            "feedback": int(cum_fb[i]),
            "feedback_positive": int(n_fb_pos[i]),
            "ignored_over_budget": {"demonstration": int(ign_demo[i]), "feedback": int(ign_fb[i])},
            "greedy_success": greedy_success[i],
            "greedy_path_ratio": greedy_ratio[i],
        }
        results.append(
            {
                "session_id": ids[i],
                "outcome": outcome,
                "trace": traces[i],
                "content_sources": dict(sources[i]) if kind == "learned" else dict(getattr(teachers[i], "sources", None) or {}),
                "rows": frames[i],
            }
        )
    return results


def _greedy_evaluation(env, learner: BatchLearner, ties: _TieBreaker, episodes: int) -> tuple[list[float], list[float | None]]:
    """:func:`hirlbench.session.greedy_evaluation` for every session of the batch at once."""
    n = env.n
    successes = np.zeros(n, np.int64)
    ratios: list[list[float]] = [[] for _ in range(n)]
    optimal = env.optimal_path_length()
    for _ in range(episodes):
        env.reset()
        running = np.arange(n)
        for t in range(1, env.max_episode_steps + 1):
            if running.size == 0:
                break
            s = env.cell[running] + env.subgoal[running] * env.n_cells
            a = learner.greedy(running, s, ties)
            _r, term, trunc, _k, _g = env.step_index(running, a)
            if term.any():
                hit = running[term]
                successes[hit] += 1
                for i in hit.tolist():
                    ratios[i].append(t / optimal)
            running = running[~(term | trunc)]
    success = [float(successes[i]) / episodes if episodes else float("nan") for i in range(n)]
    return success, [float(np.mean(r)) if r else None for r in ratios]


def _traces(n, session_step, sps, demo_events, fb_events) -> list[dict[str, Any]]:
    """:func:`hirlbench.results.session_trace` from the loop's events (no rows needed)."""
    demo_t: list[list[float]] = [[] for _ in range(n)]
    fb_t: list[list[float]] = [[] for _ in range(n)]
    for i, t in demo_events:
        demo_t[i].append(t)
    if fb_events:
        who = np.concatenate([e[0] for e in fb_events])
        when = np.concatenate([e[1] for e in fb_events])
        order = np.argsort(who, kind="stable")
        who, when = who[order], when[order]
        cuts = np.searchsorted(who, np.arange(n + 1))
        for i in range(n):
            fb_t[i] = when[cuts[i] : cuts[i + 1]]
    out = []
    for i in range(n):
        steps = int(session_step[i])
        if steps == 0:
            out.append({"demo_progress": [], "feedback_progress": [], "feedback_gaps": [], "demonstrations": 0, "feedback": 0})
            continue
        t_max = (steps - 1) * sps
        length = float(t_max) if t_max > 0 else 1.0
        out.append(
            {
                "demo_progress": np.round(np.asarray(demo_t[i], dtype=float) / length, 4).tolist(),
                "feedback_progress": np.round(np.asarray(fb_t[i], dtype=float) / length, 4).tolist(),
                "feedback_gaps": np.round(np.diff(np.asarray(fb_t[i], dtype=float)), 4).tolist(),
                "demonstrations": len(demo_t[i]),
                "feedback": len(fb_t[i]),
            }
        )
    return out


def _frames(chunks, n, ids, participant_id, task_name, keys, demo_budget, fb_budget) -> list[pd.DataFrame]:
    """Rows in schema v1 per session, as ``run_session(record_rows=True)`` builds them."""
    if not chunks:
        return [pd.DataFrame.from_records([], columns=list(REQUIRED_COLUMNS)) for _ in range(n)]
    col = {k: np.concatenate([c[k] for c in chunks]) for k in chunks[0]}
    order = np.argsort(col["i"], kind="stable")
    col = {k: v[order] for k, v in col.items()}
    cuts = np.searchsorted(col["i"], np.arange(n + 1))
    keys_arr = np.asarray(keys, dtype=object)
    labels_arr = np.asarray(LABELS, dtype=object)
    frames = []
    for i in range(n):
        sl = slice(cuts[i], cuts[i + 1])
        m = cuts[i + 1] - cuts[i]
        if m == 0:
            frames.append(pd.DataFrame.from_records([], columns=list(REQUIRED_COLUMNS)))
            continue
        lab = col["label"][sl]
        is_fb, is_demo = lab == FEEDBACK, lab == DEMONSTRATION
        fbv = pd.array(np.where(is_fb, col["fbval"][sl], 0), dtype="Int64")
        fbv[~is_fb] = pd.NA
        sid = ids[i]
        demo_ids = pd.array(
            [f"{sid}-d{k}" if dm else None for k, dm in zip(col["demo"][sl].tolist(), is_demo.tolist())], dtype="string"
        )
        frame = pd.DataFrame(
            {
                "participant_id": np.full(m, participant_id, dtype=object),
                "session_id": np.full(m, sid, dtype=object),
                "task": np.full(m, task_name, dtype=object),
                "episode": col["episode"][sl],
                "step": col["step"][sl],
                "t_episode": col["t_episode"][sl].astype(float),
                "t_session": col["t_session"][sl].astype(float),
                "state_key": keys_arr[col["s"][sl]],
                "action": col["action"][sl],
                "reward": col["reward"][sl],
                "cum_reward": col["cum_reward"][sl],
                "distance_to_goal": col["dist"][sl],
                "label": labels_arr[lab],
                "feedback_value": fbv,
                "demo_id": demo_ids,
                "cum_demo_steps": col["cum_demo"][sl],
                "cum_feedback": col["cum_fb"][sl],
                "demo_budget": np.full(m, demo_budget, dtype=np.int64),
                "feedback_budget": np.full(m, fb_budget, dtype=np.int64),
                "episode_success": col["success"][sl].astype(bool),
            },
            columns=list(REQUIRED_COLUMNS),
        )
        frames.append(frame)
    return frames


# --- throughput --------------------------------------------------------------------------------


_LEARNED_CACHE: dict[tuple[str, str], tuple[LearnedPlan, float]] = {}


def learned_plan(name: str = "layered_rf", decision: str = "argmax", dataset: str | None = None) -> LearnedPlan:
    """Registry teacher ``name`` fitted on a dataset's frame (default: the bundled one), compiled, with its content policy."""
    key = (name, str(dataset))
    if key not in _LEARNED_CACHE:
        from hirlbench.compile import compile_model
        from hirlbench.data.catalog import open_dataset
        from hirlbench.deploy import ContentPolicy
        from hirlbench.evaluate import fit_teacher_model
        from hirlbench.plugins import get_registry

        started = time.perf_counter()
        frame = open_dataset(dataset).frame
        model = fit_teacher_model(get_registry().teacher(name), frame, seed=0)
        compiled = compile_model(model, X_check=compute_features(frame))
        policy = ContentPolicy.from_frame(frame)
        _LEARNED_CACHE[key] = (LearnedPlan(compiled, policy), time.perf_counter() - started)
    plan, _ = _LEARNED_CACHE[key]
    return LearnedPlan(plan.predictor, plan.policy, decision)


def _is_learned(teacher: Any) -> bool:
    if isinstance(teacher, str):
        from hirlbench.plugins import get_registry

        return get_registry().teacher(teacher).family == "learned"
    return getattr(teacher, "predictor", None) is not None


def measure_throughput(
    task: str = "reach",
    teacher: Any = "none",
    n_sessions: int = 1000,
    *,
    backends: Sequence[str] = ("vectorised", "kinematic", "pybullet"),
    scalar_sessions: dict[str, int] | None = None,
    config: SessionConfig | None = None,
    seed: int = 0,
    batch_size: int | None = DEFAULT_BATCH_SIZE,
) -> dict[str, Any]:
    """Sessions per second (one process) of ``teacher`` on ``task``: vectorised kinematic vs scalar loops.

    ``teacher``: a registry name (learned ones are fitted on the bundled dataset and compiled,
    see :func:`learned_plan`; fitting is not timed) or a :class:`LearnedPlan`. The vectorised
    loop runs ``n_sessions``; the scalar ``run_session`` loops (``"kinematic"``, ``"pybullet"``)
    run the first ``scalar_sessions[backend]`` of the same seeds (default: up to 100 and 20),
    env construction not timed. Seeds are ``hirlbench run``'s (``benchmark.session_seed``).
    Returns per backend sessions, seconds, sessions/s, steps/s and mean steps, plus the
    speed-ups of the vectorised loop.
    """
    from hirlbench.benchmark import session_seed
    from hirlbench.deploy import DeployedTeacher
    from hirlbench.plugins import get_registry
    from hirlbench.session import run_session

    config = config or SessionConfig()
    learned = _is_learned(teacher)
    name = teacher if isinstance(teacher, str) else type(teacher).__name__
    plan = (learned_plan(teacher) if isinstance(teacher, str) else teacher) if learned else None
    seeds = [session_seed(seed, task, i) for i in range(n_sessions)]
    limits = {"kinematic": min(n_sessions, 100), "pybullet": min(n_sessions, 20), **(scalar_sessions or {})}
    out: dict[str, Any] = {
        "task": task,
        "teacher": name,
        "n_sessions": n_sessions,
        "time_limit_s": config.time_limit_s,
        "batch_size": batch_size,
    }
    if learned and isinstance(teacher, str):
        out["fit_seconds"] = round(_LEARNED_CACHE[(teacher, "None")][1], 3)
    for backend in backends:
        if backend == "vectorised":
            started = time.perf_counter()
            res = run_sessions_vectorised(task, plan if learned else teacher, seeds, config, batch_size=batch_size)
            secs = time.perf_counter() - started
            steps = sum(r["outcome"]["steps"] for r in res)
            k = len(res)
        else:
            k = limits[backend]
            env = get_registry().task(task).make(backend=backend)
            spec = None if learned else get_registry().teacher(teacher) if isinstance(teacher, str) else None
            steps = 0
            started = time.perf_counter()
            for ss in seeds[:k]:
                if learned:
                    t = DeployedTeacher(plan.predictor, plan.policy, plan.decision)
                elif spec is not None:
                    t = spec.build()
                else:
                    t = teacher()
                steps += run_session(env, t, ss, config, task_name=task, record_rows=False).outcome["steps"]
            secs = time.perf_counter() - started
            env.close()
        out[backend] = {
            "sessions": k,
            "seconds": round(secs, 4),
            "sessions_per_s": round(k / secs, 2) if secs > 0 else float("inf"),
            "steps_per_s": round(steps / secs, 1) if secs > 0 else float("inf"),
            "mean_steps": round(steps / k, 2) if k else None,
        }
    if "vectorised" in out:
        for backend in ("pybullet", "kinematic"):
            if backend in out:
                out[f"speedup_vs_{backend}"] = round(out["vectorised"]["sessions_per_s"] / out[backend]["sessions_per_s"], 1)
    return out


def measure_scaling(
    task: str = "reach",
    teacher: Any = "none",
    sizes: Sequence[int] = (250, 500, 1000),
    time_limits: Sequence[float] = (150.0, 300.0, 600.0),
    seed: int = 0,
    repeats: int = 3,
) -> dict[str, Any]:
    """Wall time (best of ``repeats``) of the vectorised loop against sessions and session time limit.

    Runs ``sizes`` sessions at the task's own time limit, and ``max(sizes)`` sessions at each of
    ``time_limits``; reports seconds, session-steps and microseconds per session-step.
    """
    from hirlbench.benchmark import session_seed

    plan = learned_plan(teacher) if _is_learned(teacher) and isinstance(teacher, str) else teacher
    runs = [(n, None) for n in sizes] + [(max(sizes), float(t)) for t in time_limits]
    rows = []
    for n, limit in dict.fromkeys(runs):
        seeds = [session_seed(seed, task, i) for i in range(n)]
        config = SessionConfig(time_limit_s=limit)
        best = float("inf")
        for _ in range(max(repeats, 1)):
            started = time.perf_counter()
            res = run_sessions_vectorised(task, plan, seeds, config)
            best = min(best, time.perf_counter() - started)
        steps = sum(r["outcome"]["steps"] for r in res)
        rows.append({
            "sessions": n, "time_limit_s": limit, "seconds": round(best, 4), "session_steps": steps,
            "us_per_session_step": round(best / steps * 1e6, 3) if steps else None,
        })
    name = teacher if isinstance(teacher, str) else type(teacher).__name__
    return {"task": task, "teacher": name, "repeats": repeats, "runs": rows}


def main(argv: list[str] | None = None) -> None:
    """``python -m hirlbench.vector_session [--task reach] [--teacher none ...] [--sessions 1000] [--scaling]``

    Prints one JSON line per teacher (:func:`measure_throughput`), and with ``--scaling`` one
    more (:func:`measure_scaling`).
    """
    import argparse
    import json

    parser = argparse.ArgumentParser(description="Throughput of vectorised kinematic sessions vs the scalar loops")
    parser.add_argument("--task", default="reach")
    parser.add_argument("--teacher", nargs="+", default=["none", "oracle", "layered_rf"])
    parser.add_argument("--sessions", type=int, default=1000)
    parser.add_argument("--kinematic-sessions", type=int, default=100)
    parser.add_argument("--pybullet-sessions", type=int, default=20)
    parser.add_argument("--batch-size", type=int, default=DEFAULT_BATCH_SIZE, help="sessions per lock-step batch")
    parser.add_argument("--vectorised-only", action="store_true", help="skip the scalar loops")
    parser.add_argument("--scaling", action="store_true", help="also time 250/500/1000 sessions and 150/300/600 s limits")
    args = parser.parse_args(argv)
    for t in args.teacher:
        r = measure_throughput(
            args.task, t, args.sessions,
            backends=("vectorised",) if args.vectorised_only else ("vectorised", "kinematic", "pybullet"),
            scalar_sessions={"kinematic": args.kinematic_sessions, "pybullet": args.pybullet_sessions},
            batch_size=args.batch_size,
        )
        print(json.dumps(r))
        if args.scaling:
            print(json.dumps(measure_scaling(args.task, t)))


if __name__ == "__main__":
    main()
