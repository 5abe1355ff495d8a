"""The session engine: n teaching sessions of one teacher on one task, advanced in lock-step.

One loop for every backend. Each step advances every session still running by one action; a
finished session is masked out. n = 1 is a single session on any env (the pybullet case, see
:class:`hirlbench.sim.session.SingleEnvBatch`); on a task that declares a batched backend
(``TaskSpec.batch_backends``) n sessions share one array env. Per step, for the running sessions:

1. a session playing a demonstration takes its next demonstrated move; the others' learners
   choose an action (``learner.act``);
2. the deciding sessions' teachers decide, from the features of the moment (the one feature
   function on a dict of arrays): one ``decide_batch(teachers, batch)`` call where the teacher's
   class has it, else ``decide(context)`` per session. ``Feedback`` judges the learner's action;
   a ``Demonstration`` replaces it and plays on, one move per step, until it ends or its
   episode does; a ``PastFeedback`` judges an earlier step's move (teachers that declare a
   ``feedback_window``); an answer over budget is ignored and counted;
3. the env moves; the learner observes the transition, then the feedback (or, optionally, the
   demonstrated move);
4. a session is *Done* at the first goal reached by a learner-chosen move, *Time* at its time
   limit. Afterwards every learner's greedy policy is evaluated without a teacher.

The semantics, the rows (schema v1), the outcome and the trace are those documented in
``docs/engine.md``; a session's numbers depend on its seed alone, not on its batch.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Sequence

import numpy as np
import pandas as pd

from hirlbench.data.features import FEATURES, compute_features
from hirlbench.data.schema import REQUIRED_COLUMNS
from hirlbench.data.summary import TRACE_DIGITS, make_trace
from hirlbench.sim.teaching import (
    DEMONSTRATION, FEEDBACK, LABELS, BatchAnswers, Demonstration, Feedback, PastFeedback, StepContext, batched_decide, check_answers,
    validate_decision,
)

I64 = np.int64
_any = np.count_nonzero  # a C call: ndarray.any() goes through Python, per step that adds up


@dataclass
class Engine:
    """Everything one lock-step run needs (built by :func:`hirlbench.sim.session.run_sessions`)."""

    env: Any  #: batch env: n copies (see docs/engine.md for the interface)
    learner: Any  #: batch learner (:class:`hirlbench.sim.learner.BatchLearner`)
    env_views: Sequence[Any]  #: the single-env task API of each session (``env.view(i)``)
    teachers: Sequence[Any]  #: one per session, already reset
    learner_views: Sequence[Any]  #: one :class:`hirlbench.sim.learner.LearnerView` per session
    eval_rngs: Sequence[np.random.Generator]
    ids: Sequence[str]
    participant_id: str
    demo_budget: int
    feedback_budget: int
    eval_episodes: int
    max_steps: int
    record_rows: bool = False
    on_row: Callable[[dict[str, Any]], None] | None = None  #: called with each schema row as its step runs
    decide_batch: Any = None  #: set by run_engine: the teachers' common ``decide_batch``, if any
    feedback_window: int = 0  #: set by run_engine: the teachers' largest ``feedback_window`` (PastFeedback)
    teacher_state: dict | None = None  #: per-run state of batched teachers (:meth:`StepBatch.run_state`)
    teacher_array: Any = None  #: set by run_engine: ``teachers`` as an object array (a step's subset in one index)


class _Book:
    """Per-session bookkeeping of the loop, as arrays of shape (n,)."""

    def __init__(self, n: int, max_steps: int):
        self.active = np.full(n, max_steps > 0)
        self.need_reset = self.active.copy()
        for name in ("episode", "step", "session_step", "cum_demo", "cum_fb", "n_demos", "n_fb_pos",
                     "ign_demo", "ign_fb", "attempts", "qpos", "qlen"):
            setattr(self, name, np.zeros(n, I64))
        self.cum_reward = np.zeros(n)
        self.total_reward = np.zeros(n)
        self.last_action = np.full(n, -1, I64)
        self.done = np.zeros(n, bool)
        self.queue = np.zeros((n, 16), I64)
        self.n_active = int(self.active.sum())
        self.any_reset = bool(self.n_active)  # some running session starts an episode this step
        self.any_demo = False  # some session has had a demonstration (queues to look at)
        self.demo_events: list[tuple[np.ndarray, np.ndarray]] = []  # (sessions, t_session) per chunk
        self.fb_events: list[tuple[np.ndarray, np.ndarray]] = []
        self.chunks: list[dict[str, np.ndarray]] = []
        self.past: _PastSteps | None = None  # the last steps' state, action, label (PastFeedback)

    def enqueue(self, i: int, moves: Sequence[int]) -> None:
        """The rest of a demonstration, played one move per following step."""
        rest = len(moves)
        if rest > self.queue.shape[1]:
            self.queue = np.concatenate([self.queue, np.zeros((len(self.queue), max(rest, self.queue.shape[1])), I64)], axis=1)
        self.queue[i, :rest] = moves
        self.qpos[i] = 0
        self.qlen[i] = rest


class _PastSteps:
    """The last ``window`` steps of every session (state, executed action, label), for PastFeedback."""

    def __init__(self, n: int, window: int):
        self.size = window + 1
        self.s = np.zeros((n, self.size), I64)
        self.a = np.zeros((n, self.size), I64)
        self.label = np.zeros((n, self.size), np.int8)
        self.credits: list[tuple[int, int, int]] = []  # (session, session step, value) in the order given

    def keep(self, act: np.ndarray, sst: np.ndarray, s: np.ndarray, action: np.ndarray, label: np.ndarray) -> None:
        col = sst % self.size
        self.s[act, col], self.a[act, col], self.label[act, col] = s, action, label


# --- what a teacher sees ------------------------------------------------------------------------


class StepBatch:
    """One step's values for the deciding sessions (positions ``w = 0..m-1``), as arrays.

    Attributes (arrays of length m unless said): ``features`` (m, 6), ``state`` (state numbers),
    ``learner_action``, ``last_action``, ``episode``, ``step``, ``session_step``,
    ``demo_budget_left``, ``feedback_budget_left``, ``distance_to_goal``, ``cum_reward``, and
    ``sessions`` (session positions in the run). ``state_keys`` maps state numbers to keys;
    ``envs[w]`` / ``learners[w]`` are the single-env task API and the learner view of position
    ``w``; :meth:`context` is the :class:`~hirlbench.sim.teaching.StepContext` of one position;
    :meth:`optimal_mask` the (m, 6) shortest-path moves. Columns are computed when first read
    (a teacher that reads nothing costs nothing) and valid during the decision call only.
    """

    def __init__(self, eng: "Engine", book: "_Book", sessions: np.ndarray, **columns: np.ndarray):
        self._eng, self._book = eng, book
        self._env, self._views, self._lviews = eng.env, eng.env_views, eng.learner_views
        self.batch_env = eng.env  #: the env of all n sessions (state numbers are its ``state_ids``)
        self.sessions = sessions
        self.state_keys = eng.env.state_keys
        self._lists: dict[str, list] = {}
        self.__dict__.update(columns)

    def __getattr__(self, name: str) -> Any:
        """A lazy column, computed on first read and kept (a plain attribute from then on)."""
        make = _LAZY_COLUMNS.get(name)
        if make is None:
            raise AttributeError(name)
        value = self.__dict__[name] = make(self)
        return value

    def __len__(self) -> int:
        return len(self.sessions)

    def col(self, name: str) -> list:
        """Column ``name`` as a Python list (made once)."""
        out = self._lists.get(name)
        if out is None:
            out = self._lists[name] = getattr(self, name).tolist()
        return out

    @property
    def envs(self) -> list[Any]:
        return [self._views[i] for i in self.col("sessions")]

    @property
    def learners(self) -> list[Any]:
        return [self._lviews[i] for i in self.col("sessions")]

    def env(self, w: int) -> Any:
        return self._views[self.col("sessions")[w]]

    def learner(self, w: int) -> Any:
        return self._lviews[self.col("sessions")[w]]

    def context(self, w: int) -> StepContext:
        return _LazyStepContext(self, w)

    def run_state(self, key: Any, make: Callable[[int], Any]) -> Any:
        """A batched teacher's state for the whole run: ``make(n)`` (n = the run's sessions) on the first call.

        Rows are indexed by ``sessions`` (the positions in the run), so a teacher keeps arrays of
        per-session state across steps while the deciding subset changes.
        """
        store = self._eng.teacher_state
        if store is None:
            store = self._eng.teacher_state = {}
        state = store.get(key)
        if state is None:
            state = store[key] = make(self._env.n)
        return state

    def optimal_mask(self) -> np.ndarray:
        """(m, 6) booleans: the moves on a shortest path from each position's state."""
        fast = getattr(self._env, "optimal_mask_of", None)
        if fast is not None:
            return fast(self.sessions)
        mask = np.zeros((len(self), 6), bool)
        for w in range(len(self)):
            mask[w, list(self.env(w).optimal_actions())] = True
        return mask


def _features(b: StepBatch) -> np.ndarray:
    return compute_features({
        "cum_demo_steps": b._book.cum_demo[b.sessions],
        "demo_budget": b._eng.demo_budget,  # broadcast: the same for every session
        "cum_feedback": b._book.cum_fb[b.sessions],
        "feedback_budget": b._eng.feedback_budget,
        "t_episode": b.t_episode,
        "t_session": b.t_session,
        "distance_to_goal": b.distance_to_goal,
        "cum_reward": b.cum_reward,
    })


#: StepBatch columns computed only when a teacher reads them
_LAZY_COLUMNS: dict[str, Callable[[StepBatch], Any]] = {
    "features": _features,
    "t_episode": lambda b: (b.step - 1) * float(b._env.seconds_per_step),
    "t_session": lambda b: (b.session_step - 1) * float(b._env.seconds_per_step),
    "last_action": lambda b: b._book.last_action[b.sessions],
    "episode": lambda b: b._book.episode[b.sessions],
    "cum_reward": lambda b: b._book.cum_reward[b.sessions],
    "demo_budget_left": lambda b: b._eng.demo_budget - b._book.cum_demo[b.sessions],
    "feedback_budget_left": lambda b: b._eng.feedback_budget - b._book.cum_fb[b.sessions],
}


class _Column:
    """A :class:`_LazyStepContext` field read on access: the step batch's column of the same name, at
    the session's position (read-only, as a property)."""

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name
        self.__doc__ = f"StepContext.{name}"

    def __get__(self, ctx: Any, owner: type | None = None) -> Any:
        return self if ctx is None else ctx._d.col(self.name)[ctx._w]

    def __set__(self, ctx: Any, value: Any) -> None:
        raise AttributeError(f"StepContext.{self.name} is read-only here")


class _LazyStepContext(StepContext):
    """A :class:`~hirlbench.sim.teaching.StepContext` of one session whose fields are read on access."""

    __slots__ = ("_d", "_w")

    def __init__(self, data: StepBatch, w: int):  # noqa: D107 - no dataclass __init__
        self._d, self._w = data, w

    @property
    def features(self) -> np.ndarray:
        return self._d.features[self._w]

    @property
    def feature_values(self) -> dict[str, float]:
        return dict(zip(FEATURES, self._d.col("features")[self._w]))

    @property
    def state_key(self) -> str:
        return self._d.state_keys[self._d.col("state")[self._w]]

    @property
    def learner(self) -> Any:
        return self._d.learner(self._w)

    @property
    def env(self) -> Any:
        return self._d.env(self._w)

    learner_action = _Column()
    last_action = _Column()
    episode = _Column()
    step = _Column()
    session_step = _Column()
    demo_budget_left = _Column()
    feedback_budget_left = _Column()
    distance_to_goal = _Column()
    cum_reward = _Column()


def _decisions(eng: Engine, batch: StepBatch) -> Any:
    """A :class:`BatchAnswers`, or an iterator of (position, decision) for every deciding session:
    one ``decide_batch`` call, else ``decide`` per session."""
    sessions = batch.sessions
    # one C loop: the whole run (the common case while every session runs) or the object array's rows
    group = list(eng.teachers) if len(sessions) == len(eng.teachers) else eng.teacher_array[sessions].tolist()
    if eng.decide_batch is not None:
        answers = eng.decide_batch(group, batch)
        if isinstance(answers, BatchAnswers):
            return answers
        items = answers.items() if isinstance(answers, dict) else enumerate(answers)
        return ((w, d) for w, d in items if d is not None)
    return _one_by_one(group, batch)


def _one_by_one(group: list, batch: StepBatch) -> Iterator[tuple[int, Any]]:
    for w, t in enumerate(group):
        decision = t.decide(_LazyStepContext(batch, w))
        if decision is not None:
            yield w, decision


# --- the loop -----------------------------------------------------------------------------------


def run_engine(eng: Engine) -> list[dict[str, Any]]:
    """Run the sessions to their end; one result dict per session (outcome, trace, sources, rows)."""
    n = eng.env.n
    eng.decide_batch = batched_decide(eng.teachers)
    eng.teacher_array = np.empty(len(eng.teachers), dtype=object)
    for i, t in enumerate(eng.teachers):  # one by one: a teacher that is a sequence stays one object
        eng.teacher_array[i] = t
    eng.feedback_window = max((int(getattr(t, "feedback_window", 0) or 0) for t in eng.teachers), default=0)
    book = _Book(n, eng.max_steps)
    if eng.feedback_window > 0:
        book.past = _PastSteps(n, eng.feedback_window)
    everyone = np.arange(n)
    while True:
        act = np.flatnonzero(book.active) if book.n_active < n else everyone
        if act.size == 0:
            break
        # while every session runs, the book is read and written through a slice (views, no copies)
        _advance(eng, book, act, slice(None) if act.size == n else act)
    greedy = _greedy_evaluation(eng)
    return _results(eng, book, greedy)


def _begin_episodes(eng: Engine, book: _Book, act: np.ndarray) -> None:
    r = act[book.need_reset[act]]
    book.any_reset = False
    book.episode[r] += 1
    eng.env.reset_index(r, book.episode[r])
    book.step[r] = 0
    book.cum_reward[r] = 0.0
    book.last_action[r] = -1
    book.qpos[r] = 0
    book.qlen[r] = 0
    book.need_reset[r] = False


def _advance(eng: Engine, book: _Book, act: np.ndarray, sel) -> None:
    """One step of every running session (``sel``: ``act``, or a slice over all sessions when all run)."""
    if book.any_reset:
        _begin_episodes(eng, book, act)
    env, sps = eng.env, float(eng.env.seconds_per_step)
    book.step[sel] += 1
    book.session_step[sel] += 1
    st, sst = book.step[act], book.session_step[act]
    s = env.state_ids(act)
    dist = env.distance_to_goal(act)
    m = act.size
    label = np.zeros(m, np.int8)
    fbval = np.zeros(m, I64)
    in_demo = book.qpos[sel] < book.qlen[sel] if book.any_demo else None
    if in_demo is not None and _any(in_demo):
        action = np.empty(m, I64)
        kd = np.flatnonzero(in_demo)
        d = act[kd]
        action[kd] = book.queue[d, book.qpos[d]]
        book.qpos[d] += 1
        label[kd] = DEMONSTRATION
        kk = np.flatnonzero(~in_demo)
    else:
        kk = None  # every running session decides
    if kk is None or kk.size:
        d = act if kk is None else act[kk]
        learner_action = eng.learner.act(d, s if kk is None else s[kk])
        if kk is None:
            # the executed actions: a position's entry changes (a demonstration) only after its own decision
            action = learner_action
            batch = StepBatch(eng, book, d, state=s, learner_action=learner_action, step=st, session_step=sst,
                              distance_to_goal=dist)
        else:
            action[kk] = learner_action
            batch = StepBatch(eng, book, d, state=s[kk], learner_action=learner_action, step=st[kk],
                              session_step=sst[kk], distance_to_goal=dist[kk])
        answers = _decisions(eng, batch)
        if isinstance(answers, BatchAnswers):
            if kk is None and _any(answers.kind == DEMONSTRATION):
                action = learner_action.copy()  # keep what the learner chose for the batch's readers
            _apply_answers(eng, book, d, kk, answers, batch, action, label, fbval, sst)
        else:
            for w, decision in answers:
                if kk is None and action is learner_action:
                    action = learner_action.copy()  # keep what the learner chose for the batch's readers
                _apply(eng, book, int(d[w]), w if kk is None else int(kk[w]), w, decision, batch, action, label, fbval, sst)
    rew, term, trunc = env.step_index(act, action)[:3]
    if book.past is not None:
        book.past.keep(act, sst, s, action, label)
    s2 = env.state_ids(act)
    eng.learner.observe(act, s, action, rew, s2, term)
    intervened = _any(label)
    if intervened:
        is_demo = label == DEMONSTRATION
        if _any(is_demo):
            eng.learner.receive_demonstration(act[is_demo], s[is_demo], action[is_demo])
    if eng.record_rows:
        book.chunks.append({
            "i": act, "episode": book.episode[act], "step": st, "t_episode": (st - 1) * sps, "t_session": (sst - 1) * sps,
            "s": s, "action": action, "reward": rew, "cum_reward": book.cum_reward[act], "dist": dist,
            "label": label, "fbval": fbval, "demo": book.n_demos[act],
            "cum_demo": book.cum_demo[act], "cum_fb": book.cum_fb[act], "success": term,
        })
        if eng.on_row is not None:
            _emit_rows(eng, book.chunks[-1])
    _account(eng, book, act, sel, s, action, rew, term, trunc, sst, label if intervened else None, fbval)


def _apply(eng: Engine, book: _Book, i: int, j: int, w: int, decision: Any, batch: StepBatch,
           action: np.ndarray, label: np.ndarray, fbval: np.ndarray, sst: np.ndarray) -> None:
    """Session ``i`` (position ``j`` among the running, ``w`` among the deciding) acts on ``decision``."""
    decision = validate_decision(decision)  # the one rule for what a teacher may answer
    if decision is None:
        return
    if isinstance(decision, Demonstration):
        left = batch.col("demo_budget_left")[w]
        if left > 0:
            book.n_demos[i] += 1
            acts = decision.actions[:left]
            action[j] = acts[0]
            book.enqueue(i, acts[1:])
            label[j] = DEMONSTRATION
            book.demo_events.append((np.array([i]), np.array([(sst[j] - 1) * float(eng.env.seconds_per_step)])))
        else:
            book.ign_demo[i] += 1
    elif isinstance(decision, Feedback):
        if batch.col("feedback_budget_left")[w] > 0:
            label[j] = FEEDBACK
            fbval[j] = decision.value
        else:
            book.ign_fb[i] += 1
    elif isinstance(decision, PastFeedback):
        _credit_past(eng, book, i, int(sst[j]), decision, batch.col("feedback_budget_left")[w] > 0)


def _credit_past(eng: Engine, book: _Book, i: int, now: int, decision: PastFeedback, budget_left: bool) -> None:
    """Session ``i``, deciding session step ``now``, judges the move of an earlier step (docs/engine.md)."""
    from hirlbench.sim.teaching import InvalidDecision

    k, past = decision.session_step, book.past
    if past is None or not 1 <= now - k <= eng.feedback_window:
        raise InvalidDecision(
            f"decide returned PastFeedback on session step {k} at step {now}; the teacher's feedback_window "
            f"({eng.feedback_window}) allows steps {max(now - eng.feedback_window, 1)}..{now - 1}"
        )
    col = k % past.size
    if past.label[i, col]:
        raise InvalidDecision(f"decide returned PastFeedback on session step {k}, which already carries a label")
    if not budget_left:
        book.ign_fb[i] += 1
        return
    past.label[i, col] = FEEDBACK
    one = np.array([i])
    eng.learner.receive_feedback(one, past.s[i, col:col + 1], past.a[i, col:col + 1], np.array([decision.value], I64))
    book.cum_fb[i] += 1  # the rows from step k + 1 on count it (the step's own row counts what came before)
    book.n_fb_pos[i] += decision.value > 0
    book.fb_events.append((one, np.array([(k - 1) * float(eng.env.seconds_per_step)])))
    past.credits.append((i, k, decision.value))
    if eng.record_rows:
        _relabel(book, i, k, now, decision.value)


def _relabel(book: _Book, i: int, k: int, now: int, value: int) -> None:
    """The recorded rows after PastFeedback on session ``i``'s step ``k``: that row carries it, the rows
    between count it. Every running session steps once per loop step, so step k is chunk k - 1."""
    for step in range(k, now):
        c = book.chunks[step - 1]
        w = int(np.searchsorted(c["i"], i))
        if step == k:
            c["label"][w], c["fbval"][w] = FEEDBACK, value
        else:
            c["cum_fb"][w] += 1


def _apply_answers(eng: Engine, book: _Book, d: np.ndarray, kk, ans: BatchAnswers, batch: StepBatch,
                   action: np.ndarray, label: np.ndarray, fbval: np.ndarray, sst: np.ndarray) -> None:
    """:func:`_apply` for every position of a :class:`BatchAnswers` at once."""
    _, fw, dw = check_answers(ans, len(d))
    if fw.size:
        ok = batch.feedback_budget_left[fw] > 0
        j = fw if kk is None else kk[fw]
        label[j[ok]] = FEEDBACK
        fbval[j[ok]] = np.asarray(ans.value)[fw[ok]]
        book.ign_fb[d[fw[~ok]]] += 1
    if dw.size:
        left = batch.demo_budget_left[dw]
        ok = left > 0
        book.ign_demo[d[dw[~ok]]] += 1
        if not _any(ok):
            return
        moves, use = np.asarray(ans.demo_moves, I64)[ok], np.minimum(np.asarray(ans.demo_lengths)[ok], left[ok])
        dw = dw[ok]
        i, j = d[dw], (dw if kk is None else kk[dw])
        book.n_demos[i] += 1
        action[j] = moves[:, 0]
        rest = moves[:, 1:]
        if rest.shape[1] > book.queue.shape[1]:
            book.queue = np.concatenate([book.queue, np.zeros((len(book.queue), rest.shape[1]), I64)], axis=1)
        book.queue[i, : rest.shape[1]] = rest
        book.qpos[i] = 0
        book.qlen[i] = use - 1
        label[j] = DEMONSTRATION
        book.demo_events.append((i, (sst[j] - 1) * float(eng.env.seconds_per_step)))


def _account(eng: Engine, book: _Book, act, sel, s, action, rew, term, trunc, sst, label, fbval) -> None:
    """After the move: feedback reaches the learner, counters, Done / Time, episode ends (``label`` None: no one intervened)."""
    goal = term
    if label is not None:
        kf = np.flatnonzero(label == FEEDBACK)
        if kf.size:
            f = act[kf]
            eng.learner.receive_feedback(f, s[kf], action[kf], fbval[kf])
            book.cum_fb[f] += 1
            book.n_fb_pos[f] += fbval[kf] > 0
            book.fb_events.append((f, (sst[kf] - 1) * float(eng.env.seconds_per_step)))
        is_demo = label == DEMONSTRATION
        if _any(is_demo):
            book.cum_demo[act[is_demo]] += 1
            book.any_demo = True
            goal = term & ~is_demo
    book.cum_reward[sel] += rew
    book.total_reward[sel] += rew
    book.last_action[sel] = action
    if _any(goal):
        g = act[goal]
        book.done[g] = True
        book.attempts[g] = book.episode[g]
    ended = term | trunc
    if _any(ended):
        book.need_reset[act[ended]] = True
        book.any_reset = True
    stop = goal | (sst >= eng.max_steps)
    if _any(stop):
        book.active[act[stop]] = False
        book.n_active = int(_any(book.active))


# --- after the sessions -------------------------------------------------------------------------


def _greedy_evaluation(eng: Engine) -> tuple[list[float], list[float | None]]:
    """The learners' greedy policies without a teacher: success rate and path-length ratio per session."""
    env, learner, episodes = eng.env, eng.learner, eng.eval_episodes
    n = env.n
    successes = np.zeros(n, I64)
    ratios: list[list[float]] = [[] for _ in range(n)]
    everyone = np.arange(n)
    learner.begin_evaluation(eng.eval_rngs)
    try:
        for k in range(episodes):
            env.reset_index(everyone, np.full(n, -1 - k, I64))  # reset seeds env_seed - 1 - k
            optimal = env.optimal_path_length()
            running = everyone
            for t in range(1, env.max_episode_steps + 1):
                if running.size == 0:
                    break
                a = learner.greedy(running, env.state_ids(running))
                _r, term, trunc = env.step_index(running, a)[:3]
                if _any(term):
                    hit = running[term]
                    successes[hit] += 1
                    for i in hit.tolist():
                        ratios[i].append(t / optimal)
                ended = term | trunc
                if _any(ended):
                    running = running[~ended]
    finally:
        learner.end_evaluation()
    success = [float(successes[i]) / episodes if episodes else float("nan") for i in range(n)]
    return success, [float(np.mean(r)) if r else None for r in ratios]


def _results(eng: Engine, book: _Book, greedy) -> list[dict[str, Any]]:
    n, sps = eng.env.n, float(eng.env.seconds_per_step)
    traces = _traces(n, book.session_step, sps, book.demo_events, book.fb_events,
                     by_time=book.past is not None and bool(book.past.credits))
    frames = _frames(eng, book.chunks) if eng.record_rows else [None] * n
    out = []
    for i in range(n):
        ok, steps = bool(book.done[i]), int(book.session_step[i])
        outcome = {
            "outcome": "Done" if ok else "Time",
            "success": ok,
            "attempts": int(book.attempts[i]) if ok else None,
            "time_to_completion": steps * sps if ok else None,
            "episodes": int(book.episode[i]),
            "steps": steps,
            "session_time": steps * sps,
            "total_reward": float(book.total_reward[i]),
            "demo_steps": int(book.cum_demo[i]),
            "demonstrations": int(book.n_demos[i]),
            "feedback": int(book.cum_fb[i]),
            "feedback_positive": int(book.n_fb_pos[i]),
            "ignored_over_budget": {"demonstration": int(book.ign_demo[i]), "feedback": int(book.ign_fb[i])},
            "greedy_success": greedy[0][i],
            "greedy_path_ratio": greedy[1][i],
        }
        sources = getattr(eng.teachers[i], "sources", None) or {}
        out.append({"session_id": eng.ids[i], "outcome": outcome, "trace": traces[i],
                    "content_sources": dict(Counter(sources)), "rows": frames[i]})
    return out


def _traces(n, session_step, sps, demo_events, fb_events, by_time: bool = False) -> list[dict[str, Any]]:
    """:func:`hirlbench.run.records.session_trace` from the loop's events (no rows needed).

    The rounding and differences run once over every session's events (element by element, so
    each value is what one session's own arrays give); the lists are then cut per session.
    """
    steps = np.asarray(session_step, dtype=I64)[:n]
    t_max = (steps - 1) * float(sps)
    length = np.where(t_max > 0, t_max, 1.0)
    d_who, d_when, d_cuts = _by_session(n, demo_events)
    f_who, f_when, f_cuts = _by_session(n, fb_events, by_time)
    demo = np.round(d_when / length[d_who], TRACE_DIGITS).tolist()
    fb = np.round(f_when / length[f_who], TRACE_DIGITS).tolist()
    gaps = np.round(np.diff(f_when), TRACE_DIGITS).tolist()  # across a session boundary too: those are never cut out
    d_cuts, f_cuts = d_cuts.tolist(), f_cuts.tolist()
    out = []
    for i in range(n):
        if steps[i] == 0:
            out.append(make_trace([], [], []))
            continue
        d0, d1, f0, f1 = d_cuts[i], d_cuts[i + 1], f_cuts[i], f_cuts[i + 1]
        out.append(make_trace(demo[d0:d1], fb[f0:f1], gaps[f0:max(f1 - 1, f0)]))
    return out


def _by_session(n: int, events: list[tuple[np.ndarray, np.ndarray]],
                by_time: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(session, time as float) of every event from (sessions, times) chunks, sorted by session and
    within it in the order they happened (``by_time``: by time, for PastFeedback's earlier steps),
    and where each session's events start (n + 1 cuts)."""
    if not events:
        return np.zeros(0, I64), np.zeros(0), np.zeros(n + 1, I64)
    who = np.concatenate([e[0] for e in events])
    when = np.concatenate([e[1] for e in events])
    order = np.lexsort((when, who)) if by_time else np.argsort(who, kind="stable")
    who, when = who[order], np.asarray(when[order], dtype=float)
    return who, when, np.searchsorted(who, np.arange(n + 1))


def _emit_rows(eng: Engine, c: dict[str, np.ndarray]) -> None:
    """Hand this step's rows to ``eng.on_row``, one dict per session, keyed by the schema's columns."""
    keys = eng.env.state_keys
    for w, i in enumerate(c["i"].tolist()):
        lab = int(c["label"][w])
        sid = eng.ids[i]
        eng.on_row(dict(zip(REQUIRED_COLUMNS, (
            eng.participant_id, sid, eng.env.task_name, int(c["episode"][w]), int(c["step"][w]),
            float(c["t_episode"][w]), float(c["t_session"][w]), keys[int(c["s"][w])], int(c["action"][w]),
            float(c["reward"][w]), float(c["cum_reward"][w]), float(c["dist"][w]), LABELS[lab],
            int(c["fbval"][w]) if lab == FEEDBACK else None,
            f"{sid}-d{int(c['demo'][w])}" if lab == DEMONSTRATION else None,
            int(c["cum_demo"][w]), int(c["cum_fb"][w]), eng.demo_budget, eng.feedback_budget, bool(c["success"][w]),
        ))))


def _frames(eng: Engine, chunks: list[dict[str, np.ndarray]]) -> list[pd.DataFrame]:
    """Rows in schema v1 per session."""
    n = eng.env.n
    if not chunks:
        return [pd.DataFrame.from_records([], columns=list(REQUIRED_COLUMNS)) for _ in range(n)]
    col = {k: np.concatenate([c[k] for c in chunks]) for k in chunks[0]}
    order = np.argsort(col["i"], kind="stable")
    col = {k: v[order] for k, v in col.items()}
    cuts = np.searchsorted(col["i"], np.arange(n + 1))
    keys_arr = np.asarray(eng.env.state_keys, dtype=object)
    return [_frame(eng, i, {k: v[cuts[i]:cuts[i + 1]] for k, v in col.items()}, keys_arr) for i in range(n)]


def _frame(eng: Engine, i: int, c: dict[str, np.ndarray], keys_arr: np.ndarray) -> pd.DataFrame:
    m = len(c["i"])
    if m == 0:
        return pd.DataFrame.from_records([], columns=list(REQUIRED_COLUMNS))
    lab = c["label"]
    is_fb, is_demo = lab == FEEDBACK, lab == DEMONSTRATION
    fbv = pd.array(np.where(is_fb, c["fbval"], 0), dtype="Int64")
    fbv[~is_fb] = pd.NA
    sid = eng.ids[i]
    demo_ids = pd.array([f"{sid}-d{k}" if dm else None for k, dm in zip(c["demo"].tolist(), is_demo.tolist())], dtype="string")
    return pd.DataFrame(
        {
            "participant_id": np.full(m, eng.participant_id, dtype=object),
            "session_id": np.full(m, sid, dtype=object),
            "task": np.full(m, eng.env.task_name, dtype=object),
            "episode": c["episode"],
            "step": c["step"],
            "t_episode": c["t_episode"].astype(float),
            "t_session": c["t_session"].astype(float),
            "state_key": keys_arr[c["s"]],
            "action": c["action"],
            "reward": c["reward"],
            "cum_reward": c["cum_reward"],
            "distance_to_goal": c["dist"],
            "label": np.asarray(LABELS, dtype=object)[lab],
            "feedback_value": fbv,
            "demo_id": demo_ids,
            "cum_demo_steps": c["cum_demo"],
            "cum_feedback": c["cum_fb"],
            "demo_budget": np.full(m, eng.demo_budget, dtype=np.int64),
            "feedback_budget": np.full(m, eng.feedback_budget, dtype=np.int64),
            "episode_success": c["success"].astype(bool),
        },
        columns=list(REQUIRED_COLUMNS),
    )
