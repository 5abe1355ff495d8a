"""Teaching sessions: one teacher, one learner, one task, a sequence of episodes.

:func:`run_sessions` runs one session per seed through the one engine (:mod:`hirlbench.sim.engine`):
on a batch env (a task's ``batch_factory``) all of them in lock-step, on any single env one at a
time through :class:`SingleEnvBatch`. :func:`run_session` is the one-session form.

At each step the learner picks its action; the teacher (unless it is playing a demonstration)
then decides from the current features: ``None`` lets the learner's action run;
:class:`~hirlbench.sim.teaching.Feedback` lets it run and judges it;
:class:`~hirlbench.sim.teaching.Demonstration` replaces it with the teacher's moves, one per step.
The session is *Done* at the first episode whose goal is reached by a learner-chosen action and
*Time* when the session's time limit is reached first. Afterwards the learner's greedy policy is
evaluated without a teacher.
"""

from __future__ import annotations

import gc
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import pandas as pd

from hirlbench.sim.engine import Engine, run_engine
from hirlbench.sim.learner import LearnerView, ScalarLearners, params_dict
from hirlbench.sim.teaching import SessionContext

DEFAULT_DEMO_BUDGET = 150
DEFAULT_FEEDBACK_BUDGET = 75
DEFAULT_EVAL_EPISODES = 3
#: sessions per lock-step batch by default (memory of a batched learner: batch x states x 6 x 8 bytes per table)
DEFAULT_BATCH_SIZE = 1000


@dataclass(frozen=True)
class SessionConfig:
    """Per-session settings (recorded in every result).

    ``learner``: a registered learner's name or a :class:`~hirlbench.plugin.registry.LearnerSpec`
    (default: the registry's :meth:`~hirlbench.plugin.registry.Registry.default_learner`);
    ``learner_params`` override its defaults.
    """

    demo_budget: int = DEFAULT_DEMO_BUDGET
    feedback_budget: int = DEFAULT_FEEDBACK_BUDGET
    eval_episodes: int = DEFAULT_EVAL_EPISODES
    learner: Any = None
    learner_params: Mapping[str, Any] = field(default_factory=dict)
    time_limit_s: float | None = None  #: None: the task's own session time limit
    #: seconds one call of a plugin's learner may take per session it serves (``--decision-time-limit``;
    #: None: :class:`~hirlbench.sim.guard.GuardedLearners`' default); not recorded, it changes no number
    plugin_time_limit_s: float | None = None

    def learner_spec(self):
        """The learner's :class:`~hirlbench.plugin.registry.LearnerSpec`."""
        if self.learner is None or isinstance(self.learner, str):
            from hirlbench.plugin.manager import get_registry

            reg = get_registry()
            return reg.learner(self.learner or reg.default_learner())
        return self.learner

    def resolved_learner_params(self) -> dict[str, Any]:
        """The learner's params as it reports them (``params`` of a learner built with them)."""
        spec = self.learner_spec()
        return params_dict(spec.build(rng=np.random.default_rng(0), **dict(self.learner_params)).params)

    def as_dict(self, learner: dict[str, Any] | None = None) -> dict[str, Any]:
        """The budgets and the learner's params as recorded (``learner``: those params if already
        resolved, so no learner is built for them)."""
        return {
            "demo_budget": self.demo_budget,
            "feedback_budget": self.feedback_budget,
            "eval_episodes": self.eval_episodes,
            "learner": self.resolved_learner_params() if learner is None else learner,
            "time_limit_s": self.time_limit_s,
        }


@dataclass
class SessionResult:
    """What one session produced: its outcome summary and (optionally) its rows in schema v1."""

    outcome: dict[str, Any]
    rows: pd.DataFrame | None
    trace: dict[str, Any] | None = None
    content_sources: dict[str, int] | None = None


def session_seeds(seed: int | np.random.SeedSequence) -> dict[str, np.random.SeedSequence]:
    """Independent seed streams of one session (env, learner, teacher, evaluation, learner view)."""
    if isinstance(seed, np.random.SeedSequence):  # a copy: spawning must not use the caller's up
        ss = np.random.SeedSequence(seed.entropy, spawn_key=seed.spawn_key, pool_size=seed.pool_size,
                                    n_children_spawned=seed.n_children_spawned)
    else:
        ss = np.random.SeedSequence(seed)
    env_ss, learner_ss, teacher_ss, eval_ss, view_ss = ss.spawn(5)
    return {"env": env_ss, "learner": learner_ss, "teacher": teacher_ss, "eval": eval_ss, "view": view_ss}


_STREAMS = ("env", "learner", "teacher", "eval", "view")  # session_seeds' spawn order


class _SessionStreams(Mapping):
    """:func:`session_seeds` of one seed, each stream's SeedSequence made only when asked for.

    The same SeedSequences (``spawn`` makes child k as ``SeedSequence(entropy, spawn_key=key +
    (n_children_spawned + k,), pool_size=pool_size)``); a batch env without randomness never
    asks for ``env``, and most sessions never need ``view`` or ``eval`` (see :class:`_LazyRng`).
    """

    def __init__(self, seed: int | np.random.SeedSequence):
        ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        self._entropy, self._key, self._pool, self._base = ss.entropy, tuple(ss.spawn_key), ss.pool_size, ss.n_children_spawned
        self._rngs: dict[str, np.random.Generator] = {}
        self._words: dict[str, np.ndarray] = {}  #: PCG64 seed words of streams hashed in a batch, generator not made yet

    def rng(self, name: str) -> np.random.Generator:
        """``default_rng(self[name])`` (made in a batch by :func:`_seed_batch` where it was)."""
        rng = self._rngs.get(name)
        if rng is None:
            words = self._words.pop(name, None)
            if words is None:
                rng = np.random.default_rng(self[name])
            else:
                from hirlbench.sim.rng import seeded_generator

                rng = seeded_generator(self._entropy, self._key + (self._base + _STREAMS.index(name),), self._pool, words)
            self._rngs[name] = rng
        return rng

    def fresh_words(self, name: str) -> np.ndarray | None:
        """Stream ``name``'s PCG64 seed words (``self[name].generate_state(4, uint64)``) while its generator is not made, else None."""
        return self._words.get(name) if name not in self._rngs else None

    def __getitem__(self, name: str) -> np.random.SeedSequence:
        k = _STREAMS.index(name)
        return np.random.SeedSequence(self._entropy, spawn_key=self._key + (self._base + k,), pool_size=self._pool)

    def __iter__(self):
        return iter(_STREAMS)

    def __len__(self) -> int:
        return len(_STREAMS)


def _seed_batch(streams: list[_SessionStreams], names: Sequence[str] = ("learner", "teacher"),
                words_of: Sequence[str] = ("eval",)) -> None:
    """The generators of streams ``names`` of every session, seeded in one array computation
    (:func:`hirlbench.sim.rng.batch_generators`: NumPy's SeedSequence hash, the same states), and
    the seed words of streams ``words_of`` (:func:`~hirlbench.sim.rng.batch_seed_words`), their
    generators made when first asked for (the evaluation's tie-breaks replay fresh streams from
    the words, see :class:`~hirlbench.sim.rng.TieBreaker`)."""
    from hirlbench.sim.rng import batch_seed_words, seeded_generator

    parents = [(st._entropy, st._key, st._pool) for st in streams]
    base = {st._base for st in streams}
    if base != {0}:  # a seed that had spawned children already: NumPy's own path
        return
    children = [_STREAMS.index(name) for name in (*names, *words_of)]
    for name, c, words in zip((*names, *words_of), children, batch_seed_words(parents, children)):
        for st, w in zip(streams, words):
            if name in names:
                st._rngs[name] = seeded_generator(st._entropy, st._key + (c,), st._pool, w)
            elif w is not None:
                st._words[name] = w


class _LazyRng:
    """``default_rng(streams[name])``, made on first use (a learner view's tie-breaks)."""

    def __init__(self, streams: _SessionStreams, name: str):
        self._streams, self._name, self._rng = streams, name, None

    def __getattr__(self, attr: str) -> Any:
        if self._rng is None:
            self._rng = np.random.default_rng(self._streams[self._name])
        return getattr(self._rng, attr)


class _LazyRngs(Sequence):
    """The sessions' ``default_rng(streams[i][name])``, each made on first use (evaluation tie-breaks)."""

    all_pcg64 = True  #: every generator is NumPy's default (PCG64), without making them to check

    def __init__(self, streams: list, name: str):
        self._streams, self._name = streams, name
        self._made: list[Any] = [None] * len(streams)

    def __len__(self) -> int:
        return len(self._made)

    def fresh_seed_words(self) -> np.ndarray | None:
        """(n, 4) PCG64 seed words of every session's stream while none of the generators is made (no draw
        taken yet), else None: who replays the streams from them owns the streams from then on."""
        words = [None if made is not None else st.fresh_words(self._name) for st, made in zip(self._streams, self._made)]
        return np.stack(words) if words and all(w is not None for w in words) else None

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[k] for k in range(*i.indices(len(self)))]
        rng = self._made[i]
        if rng is None:
            rng = self._made[i] = self._streams[i].rng(self._name)
        return rng


def _seed_int(ss: np.random.SeedSequence) -> int:
    return int(ss.generate_state(1, dtype=np.uint32)[0])


_BOOL = {False: np.zeros(1, bool), True: np.ones(1, bool)}  # read only: never written by the engine


def _ONE_FLOAT(x: float) -> np.ndarray:
    return np.array([x])


class SingleEnvBatch:
    """One gymnasium task env seen as a batch of one (the engine's interface; n = 1).

    Episode ``e`` starts with ``env.reset(seed=env_seed + e)``, evaluation episode ``k`` with
    ``env.reset(seed=env_seed - 1 - k)``; state keys are numbered as they are first seen.
    """

    n = 1

    def __init__(self, env: Any, env_seed: int, task_name: str | None = None):
        self.env, self.env_seed = env, int(env_seed)
        self.task_name = task_name or getattr(env, "task_name", "task")
        self.seconds_per_step = float(env.seconds_per_step)
        self.max_episode_steps = int(env.max_episode_steps)
        self.session_time_limit = float(env.session_time_limit)
        self.state_keys: list[str] = []
        self._ids: dict[str, int] = {}

    def _id(self, key: str) -> int:
        i = self._ids.get(key)
        if i is None:
            i = self._ids[key] = len(self.state_keys)
            self.state_keys.append(key)
        return i

    def state_ids(self, idx: np.ndarray) -> np.ndarray:
        key = self.env.state_key
        i = self._ids.get(key)
        return np.array([self._id(key) if i is None else i])

    def distance_to_goal(self, idx: np.ndarray) -> np.ndarray:
        return np.array([float(self.env.distance_to_goal())])

    def reset_index(self, idx: np.ndarray, seed_offsets: np.ndarray) -> None:
        if len(idx):
            self.env.reset(seed=self.env_seed + int(seed_offsets[0]))

    def step_index(self, idx: np.ndarray, actions: np.ndarray):
        _, reward, terminated, truncated, _info = self.env.step(int(actions[0]))
        return _ONE_FLOAT(float(reward)), _BOOL[bool(terminated)], _BOOL[bool(truncated)]

    def optimal_path_length(self) -> int:
        return self.env.optimal_path_length()

    def view(self, i: int) -> Any:
        return self.env


def _learners(spec, params: Mapping[str, Any], env: Any, streams: list[dict], time_limit_s: float | None = None) -> Any:
    """The batched implementation where the learner has one and the env has a fixed state set, else scalar ones."""
    rngs = [ss.rng("learner") for ss in streams]
    index = getattr(env, "state_index_of", None)

    def build() -> Any:
        if index is not None and spec.batch_factory is not None:
            return spec.build_batch(len(streams), index, rngs, **dict(params))
        return ScalarLearners([spec.build(rng=r, **dict(params)) for r in rngs], env.state_keys)

    from hirlbench.plugin.manager import DEFAULT_PLUGINS

    if getattr(spec, "plugin", "") in DEFAULT_PLUGINS:  # built-ins are tested here: no wrapper on the hot path
        return build()
    from hirlbench.sim.guard import GuardedLearners

    # a plugin's learner (its factory included) fails its own sessions, never the run
    return GuardedLearners.build(build, spec, len(streams), time_limit_s)


def resolve_teachers(teachers: Any, n: int, extra: Mapping[str, Any]) -> Callable[[int], Any]:
    """``k -> teacher of session k`` from a teacher name, spec, run plan, learned plan, list or factory."""
    from hirlbench.fit.deploy import DeployedTeacher

    t = teachers
    if isinstance(t, str):
        from hirlbench.plugin.manager import get_registry

        t = get_registry().teacher(t)
    if getattr(t, "predictor", None) is not None:  # a learned plan or a deployed teacher
        policy = getattr(t, "policy", None) or extra.get("content_policy")
        if policy is None:
            raise ValueError("a learned teacher needs a content policy (LearnedPlan.policy or extra['content_policy'])")
        return lambda k: DeployedTeacher(t.predictor, policy, getattr(t, "decision", "argmax"))
    if getattr(t, "family", None) == "learned":
        raise ValueError(f"teacher {t.name!r} is learned: fit and compile it first and pass a LearnedPlan")
    if getattr(t, "family", None) == "scripted" and hasattr(t, "name") and hasattr(t, "params") and not hasattr(t, "build"):
        from hirlbench.plugin.manager import get_registry  # a run's TeacherPlan

        spec, params = get_registry().teacher(t.name), dict(t.params)
        return lambda k: spec.build(**params)
    if hasattr(t, "build") and getattr(t, "family", None) is not None:  # a TeacherSpec
        return lambda k: t.build()
    if isinstance(t, (list, tuple)):
        if len(t) != n:
            raise ValueError(f"got {len(t)} teachers for {n} sessions: pass one per session, or a factory")
        return lambda k: t[k]
    if hasattr(t, "decide"):
        if n == 1:
            return lambda k: t
        raise ValueError("one teacher object cannot serve many sessions: pass one per session, or a factory")
    if callable(t):
        return lambda k: t()
    raise TypeError(f"cannot run {t!r} as a teacher: expected a LearnedPlan, teachers, a factory or a teacher name")


def _engine(env, teacher_of, ks, streams, config: SessionConfig, ids, participant_id, extra, record_rows,
            on_row=None) -> Engine:
    """Build the learners, views and reset teachers of one batch."""
    spec = config.learner_spec()
    n = env.n
    learner = _learners(spec, config.learner_params, env, streams, config.plugin_time_limit_s)
    views = [env.view(i) for i in range(n)]
    lviews = [LearnerView(learner.source(i), learner.params_of(i), _LazyRng(ss, "view"), spec.name)
              for i, ss in enumerate(streams)]
    sps = float(env.seconds_per_step)
    time_limit = config.time_limit_s if config.time_limit_s is not None else env.session_time_limit
    teachers = []
    for i, k in enumerate(ks):
        t = teacher_of(k)
        t.reset(SessionContext(
            task_name=env.task_name, env=views[i], learner=lviews[i], demo_budget=config.demo_budget,
            feedback_budget=config.feedback_budget, seconds_per_step=sps,
            rng=streams[i].rng("teacher"), session_id=ids[i], participant_id=participant_id,
            extra=dict(extra),
        ))
        teachers.append(t)
    return Engine(
        env=env, learner=learner, env_views=views, teachers=teachers, learner_views=lviews,
        eval_rngs=_LazyRngs(streams, "eval"), ids=list(ids), participant_id=participant_id,
        demo_budget=int(config.demo_budget), feedback_budget=int(config.feedback_budget),
        eval_episodes=int(config.eval_episodes), max_steps=int(round(time_limit / sps)), record_rows=record_rows,
        on_row=on_row,
    )


def run_sessions(
    env: Any,
    teachers: Any,
    seeds: Sequence[int | np.random.SeedSequence],
    config: SessionConfig | None = None,
    *,
    task_name: str | None = None,
    record_rows: bool = False,
    session_ids: Sequence[str] | None = None,
    participant_id: str = "",
    extra: Mapping[str, Any] | None = None,
    batch_size: int | None = DEFAULT_BATCH_SIZE,
    on_row: Callable[[dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """Run one session per seed of ``teachers`` on ``env``; one result dict per seed, in order.

    ``env``: a task name or :class:`~hirlbench.plugin.registry.TaskSpec` (batched when the task has a
    ``batch_factory``), a callable ``n -> batch env``, or one task env (sessions one after the
    other on it). ``teachers``: a registry name, a ``TeacherSpec``, a run's ``TeacherPlan``, a
    learned plan (``predictor`` + ``policy``), a factory called once per session, or a list of one
    teacher per session. Each result has ``outcome``, ``trace``, ``content_sources``,
    ``session_id`` and ``rows`` (schema v1 when ``record_rows``). Results do not depend on
    ``batch_size`` or on how sessions are grouped. ``on_row``, if given (needs ``record_rows``), is
    called with each schema v1 row (a dict keyed by column) as soon as its step has run.
    """
    if on_row is not None and not record_rows:
        raise ValueError("on_row needs record_rows=True")
    config = config or SessionConfig()
    extra = dict(extra or {})
    seeds = list(seeds)
    n = len(seeds)
    ids = list(session_ids) if session_ids is not None else [f"session-{k}" for k in range(n)]
    if len(ids) != n:
        raise ValueError(f"got {len(ids)} session ids for {n} seeds")
    teacher_of = resolve_teachers(teachers, n, extra)
    make_batch = _batch_maker(env)
    size = n if (make_batch is None or not batch_size) else int(batch_size)
    out: list[dict[str, Any]] = []
    for start in range(0, n, max(size, 1) if make_batch is not None else 1):
        stop = min(start + (size if make_batch is not None else 1), n)
        with _collector_paused():
            streams = [_SessionStreams(s) for s in seeds[start:stop]]  # the caller's seeds are not spawned from
            _seed_batch(streams)
            if make_batch is not None:
                batch_env = make_batch(stop - start)
            else:
                batch_env = SingleEnvBatch(env, _seed_int(streams[0]["env"]), task_name)
            eng = _engine(batch_env, teacher_of, range(start, stop), streams, config, ids[start:stop],
                          participant_id, extra, record_rows, on_row)
            out.extend(run_engine(eng))
    return out


@contextmanager
def _collector_paused():
    """Python's cyclic garbage collector off while one batch runs, on again after (if it was on).

    A batch allocates tens of thousands of objects (generators, teachers, results), enough for
    several automatic collections, and every few batches one of them is a full collection that
    walks the whole heap (a fitted model's objects included: about 0.1 s, as much as a batch of
    1000 scripted sessions). The engine makes no reference cycles of its own; anything cyclic a
    plugin makes is collected by the first automatic collection after the batch. No number changes.
    """
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def _batch_maker(env: Any) -> Callable[[int], Any] | None:
    """``n -> batch env`` for a task name / spec / callable; None for a single env."""
    if isinstance(env, str):
        from hirlbench.plugin.manager import get_registry

        env = get_registry().task(env)
    if hasattr(env, "make_batch"):
        return env.make_batch
    if callable(env) and not hasattr(env, "step"):
        return env
    return None


def run_session(
    env: Any,
    teacher: Any,
    seed: int | np.random.SeedSequence,
    config: SessionConfig | None = None,
    *,
    task_name: str | None = None,
    session_id: str = "session",
    participant_id: str = "",
    record_rows: bool = True,
    extra: dict[str, Any] | None = None,
    on_row: Callable[[dict[str, Any]], None] | None = None,
) -> SessionResult:
    """Run one teaching session of ``teacher`` on ``env`` and return its outcome (and rows).

    ``on_row``, if given, is called with each schema v1 row (a dict keyed by column) as soon as
    its step has run, so a caller can write rows while the session goes on.
    """
    (res,) = run_sessions(env, [teacher], [seed], config, task_name=task_name, record_rows=record_rows,
                          session_ids=[session_id], participant_id=participant_id, extra=extra, on_row=on_row)
    return SessionResult(outcome=res["outcome"], rows=res["rows"], trace=res["trace"],
                         content_sources=res["content_sources"])
