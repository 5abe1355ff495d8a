"""Plugins isolated at run time: one check of a teacher's answer, and a guard around its calls.

:func:`~hirlbench.sim.teaching.validate_decision` (the answer contract, in
:mod:`hirlbench.sim.teaching`) is the one rule of what ``decide`` may return; the engine calls it
for every answer and the guard for a plugin's, so every backend accepts and refuses exactly the
same answers — a ``Feedback(5)`` forged past the dataclass's own check (``object.__setattr__``)
is refused everywhere.

:class:`GuardedTeacher` wraps a plugin's teacher for ``hirlbench run``: an exception in its
``reset`` or ``decide``, an invalid answer, or a decision slower than the per-decision time
limit becomes a :class:`~hirlbench.errors.PluginError` naming the plugin, the teacher and the
reason. The run turns that into error records for the teacher's sessions and carries on with
the other teachers.
"""

from __future__ import annotations

import math
import signal
import threading
import time
from typing import Any

from hirlbench.errors import PluginError
from hirlbench.sim import isolation as _isolation
from hirlbench.sim.teaching import (
    BatchAnswers, InvalidDecision, batched_decide, check_answers, short_repr, validate_decision,
)

#: seconds one ``decide`` call may take before the teacher's session fails (``--decision-time-limit``)
DEFAULT_DECISION_TIME_LIMIT_S = 10.0


class _DecisionTimeout(BaseException):
    """Raised inside a ``decide`` call by the watchdog (a BaseException: plugins' ``except Exception`` cannot swallow it)."""


class _UserInterrupts:
    """Tells a Ctrl-C of the user from a ``KeyboardInterrupt`` a plugin raised itself.

    Installed (main thread only) with the watchdog: the SIGINT handler notes the signal, then
    does what the previous handler did (Python's raises ``KeyboardInterrupt``). A
    ``KeyboardInterrupt`` out of a plugin's call with no SIGINT noted is the plugin's own: a
    plugin failure, not the end of the run.
    """

    def __init__(self) -> None:
        self.seen = 0
        self.installed = False
        self.previous: Any = None

    def install(self) -> None:
        if self.installed or threading.current_thread() is not threading.main_thread():
            return
        previous = signal.getsignal(signal.SIGINT)
        if previous is None or previous == signal.SIG_IGN:
            return
        self.previous = previous
        signal.signal(signal.SIGINT, self._handler)
        self.installed = True

    def _handler(self, signum: int, frame: Any) -> None:
        self.seen += 1
        if callable(self.previous):
            self.previous(signum, frame)
        else:
            raise KeyboardInterrupt

    def the_users(self) -> bool:
        """Whether a KeyboardInterrupt now is the user's (or cannot be told apart: not installed).
        In a session child (:class:`hirlbench.sim.isolation.SessionRunner`, which ignores SIGINT) it never is."""
        return (self.seen > 0 or not self.installed) and _isolation.SLOT is None


_INTERRUPTS = _UserInterrupts()


def plugin_base_exception(exc: BaseException, what: str) -> str | None:
    """The failure sentence for ``SystemExit`` or a plugin's own ``KeyboardInterrupt`` out of ``what``;
    None when ``exc`` is the user's Ctrl-C (or any other BaseException), which must end the run."""
    if isinstance(exc, SystemExit):
        return f"{what} called sys.exit({'' if exc.code is None else exc.code!r})"
    if isinstance(exc, KeyboardInterrupt) and not _INTERRUPTS.the_users():
        return f"{what} raised KeyboardInterrupt (the plugin's own, not a Ctrl-C)"
    return None


class _Watchdog:
    """One thread per process that interrupts the main thread's ``decide`` call once it is past its deadline.

    A guarded call costs two attribute writes (the deadline, set and cleared); the thread polls
    it and, past the deadline, sends ``SIGALRM`` to the main thread, whose handler raises
    :class:`_DecisionTimeout` only while a guarded call is running (else it defers to the
    previous handler).
    """

    def __init__(self) -> None:
        self.deadline: float | None = None
        self.call = 0
        self.fired = -1
        self.poll = 0.05
        self.thread: threading.Thread | None = None
        self.previous: Any = None

    def start(self, limit: float) -> bool:
        if not hasattr(signal, "pthread_kill") or threading.current_thread() is not threading.main_thread():
            return False
        self.poll = min(self.poll, max(limit / 4, 0.005))
        _INTERRUPTS.install()
        if self.thread is None or not self.thread.is_alive():
            self.previous = signal.signal(signal.SIGALRM, self._handler)
            self.thread = threading.Thread(target=self._loop, name="hirlbench-decision-watchdog", daemon=True)
            self.thread.start()
        return True

    def _handler(self, signum: int, frame: Any) -> None:
        if self.deadline is not None and time.monotonic() >= self.deadline:
            raise _DecisionTimeout()
        if callable(self.previous):
            self.previous(signum, frame)

    def _loop(self) -> None:
        main = threading.main_thread().ident
        while True:
            time.sleep(self.poll)
            deadline, call = self.deadline, self.call
            if deadline is not None and call != self.fired and time.monotonic() >= deadline:
                self.fired = call
                signal.pthread_kill(main, signal.SIGALRM)


_WATCHDOG = _Watchdog()


class GuardedTeacher:
    """A plugin's teacher whose failures are :class:`PluginError` s naming ``plugin`` and ``name``.

    ``time_limit_s``: a ``decide`` that takes longer fails the session (None or inf: no limit).
    In the main thread of a Unix process a slow call is interrupted when the limit passes (a
    watchdog thread, see :class:`_Watchdog`); elsewhere (Dask worker threads) it is measured
    and failed when it returns.
    """

    def __init__(self, teacher: Any, plugin: str, name: str, time_limit_s: float | None = DEFAULT_DECISION_TIME_LIMIT_S):
        self.teacher, self.plugin, self.name = teacher, plugin, name
        self.limit = time_limit_s if time_limit_s is not None and math.isfinite(time_limit_s) and time_limit_s > 0 else None
        self.calls = 0
        self._watch = self.limit is not None and _WATCHDOG.start(self.limit)

    def __getattr__(self, attr: str) -> Any:  # e.g. ``sources``: the wrapped teacher's
        teacher = self.__dict__.get("teacher")
        if teacher is None:
            raise AttributeError(attr)
        return getattr(teacher, attr)

    def fail(self, reason: str) -> PluginError:
        return PluginError(self.plugin, self.name, reason)

    def reset(self, session_context: Any) -> None:
        try:
            self.teacher.reset(session_context)
        except Exception as exc:
            raise self.fail(f"reset raised {type(exc).__name__}: {_one_line(exc)}") from exc
        except BaseException as exc:  # sys.exit, a KeyboardInterrupt of the plugin's own
            reason = plugin_base_exception(exc, "reset")
            if reason is None:
                raise
            raise self.fail(reason) from None

    def _timed(self, what: str, limit: float | None, call: Any, *args: Any, call_no: int | None = None) -> Any:
        """``call(*args)`` within ``limit`` seconds (None: no limit): :func:`timed_call`."""
        return timed_call(what, limit, call, args, watch=self._watch, fail=self.fail, call_no=call_no)

    def decide(self, step_context: Any) -> Any:
        self.calls += 1
        decision = self._timed("decide", self.limit, self.teacher.decide, step_context, call_no=self.calls)
        try:
            return validate_decision(decision)
        except InvalidDecision as exc:
            raise self.fail(f"{exc}{_nth(self.calls)}") from None

    @staticmethod
    def decide_batch(teachers: "list[GuardedTeacher]", batch: Any) -> Any:
        """The wrapped teachers' own ``decide_batch`` under the same guard (its time limit x the sessions served),
        when they are all of one class that has one; else the guarded ``decide`` per session."""

        inner = [t.teacher for t in teachers]
        fn = batched_decide(inner)
        if fn is None:
            return [t.decide(batch.context(w)) for w, t in enumerate(teachers)]
        first = teachers[0]
        first.calls += 1
        limit = None if first.limit is None else first.limit * len(teachers)
        answers = first._timed("decide_batch", limit, fn, inner, batch)
        try:
            if isinstance(answers, BatchAnswers):
                check_answers(answers, len(teachers))
            else:
                for d in (answers.values() if isinstance(answers, dict) else answers):
                    validate_decision(d)
        except InvalidDecision as exc:
            raise first.fail(f"decide_batch: {exc}") from None
        return answers


def _nth(call_no: int | None) -> str:
    """`` (call N)`` after a failure's sentence, or nothing."""
    return "" if call_no is None else f" (call {call_no})"


class GuardedPredictor:
    """A learned teacher's fitted (or compiled) decision model whose failures name the plugin.

    ``predict_proba`` must give one row of 3 finite probabilities per input row; label methods
    (``predict_labels``, ``decide_labels``, ``predict_label``) codes 0, 1 or 2. An exception or
    any other answer is a :class:`~hirlbench.errors.PluginError`. Other attributes pass through.
    """

    METHODS = ("predict_proba", "predict_labels", "decide_labels", "predict_label")

    def __init__(self, predictor: Any, plugin: str, name: str):
        self.predictor, self.plugin, self.name = predictor, plugin, name

    def __getattr__(self, attr: str) -> Any:
        inner = self.__dict__.get("predictor")
        if inner is None:
            raise AttributeError(attr)
        value = getattr(inner, attr)
        if attr in self.METHODS and callable(value):
            return lambda *args: self._call(attr, value, args)
        return value

    def _call(self, attr: str, fn: Any, args: tuple) -> Any:
        import numpy as np

        try:
            out = fn(*args)
        except Exception as exc:
            raise PluginError(self.plugin, self.name, f"{attr} raised {type(exc).__name__}: {_one_line(exc)}") from exc
        except BaseException as exc:  # sys.exit, a KeyboardInterrupt of the plugin's own
            reason = plugin_base_exception(exc, attr)
            if reason is None:
                raise
            raise PluginError(self.plugin, self.name, reason) from None
        if attr == "predict_proba":
            arr = np.asarray(out, dtype=float) if _numeric(out) else None
            rows = len(args[0]) if args else None
            if arr is None or arr.ndim != 2 or arr.shape[1] != 3 or (rows is not None and arr.shape[0] != rows) \
                    or not np.isfinite(arr).all() or (arr < -1e-9).any() or (arr > 1 + 1e-9).any():
                raise PluginError(self.plugin, self.name,
                                  f"predict_proba returned {short_repr(out)}; expected one row of 3 probabilities per input row")
            return out
        arr = np.asarray(out) if _numeric(out) else None
        if arr is None or not np.isin(arr, (0, 1, 2)).all() or (attr == "predict_label" and arr.ndim != 0):
            raise PluginError(self.plugin, self.name, f"{attr} returned {short_repr(out)}; expected label codes 0, 1 or 2")
        return out


def _numeric(value: Any) -> bool:
    import numpy as np

    try:
        return np.asarray(value).dtype.kind in "biuf"
    except Exception:
        return False


def guarded_factory(spec: Any, params: dict[str, Any], time_limit_s: float | None, isolate: bool = False) -> Any:
    """``k -> GuardedTeacher`` building ``spec``'s teacher with ``params``; a failing build is a PluginError.

    ``isolate``: build and run the teacher in a child process instead
    (:class:`hirlbench.sim.isolation.IsolatedTeacher`: killable on the time limit; it cannot end the run).
    """

    def build(*_: Any) -> Any:
        if isolate:
            from hirlbench.sim.isolation import IsolatedTeacher

            return IsolatedTeacher(spec, params, time_limit_s)
        try:
            teacher = spec.build(**params)
        except Exception as exc:
            raise PluginError(spec.plugin, spec.name, f"building the teacher raised {type(exc).__name__}: {_one_line(exc)}") from exc
        return GuardedTeacher(teacher, spec.plugin, spec.name, time_limit_s)

    return build


def timed_call(what: str, limit: float | None, call: Any, args: tuple, *, watch: bool, fail: Any,
               call_no: int | None = None, passthrough: tuple[type[BaseException], ...] = ()) -> Any:
    """``call(*args)`` within ``limit`` seconds (None: no limit), for every guard of a plugin's calls.

    Where the watchdog runs (``watch``), a call past its deadline is interrupted; elsewhere it is
    measured when it returns. A timeout, an exception (other than ``passthrough`` ones) or an
    over-long call raises ``fail(reason)`` with a sentence naming ``what`` (and ``call_no``).
    """
    started = time.monotonic()
    slot = _isolation.SLOT  # in a session child: the run's process reads the deadline there
    try:
        if watch and limit is not None:
            _WATCHDOG.call += 1
            _WATCHDOG.deadline = started + limit
        if slot is not None and limit is not None:
            slot.set(started + limit, limit)
        try:
            result = call(*args)
        finally:
            _WATCHDOG.deadline = None
            if slot is not None:
                slot.clear()
    except _DecisionTimeout:
        raise fail(f"{what} took longer than the time limit of {limit:g} s{_nth(call_no)}") from None
    except passthrough:
        raise
    except Exception as exc:  # noqa: BLE001 - a plugin's failure is reported, not propagated
        raise fail(f"{what} raised {type(exc).__name__}: {_one_line(exc)}{_nth(call_no)}") from exc
    except BaseException as exc:  # sys.exit, a KeyboardInterrupt of the plugin's own (not a Ctrl-C)
        reason = plugin_base_exception(exc, what)
        if reason is None:
            raise
        raise fail(f"{reason}{_nth(call_no)}") from None
    if limit is not None:
        elapsed = time.monotonic() - started
        if elapsed > limit:
            raise fail(f"{what} took {elapsed:.3g} s, over the time limit of {limit:g} s{_nth(call_no)}")
    return result


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 200 else text[:197] + "..."


class GuardedLearners:
    """A plugin learner's batch (scalar learners adapted, or its own batched form), isolated.

    Whatever the learner's code raises, and any move outside 0..5 from ``act`` or ``greedy``,
    becomes a :class:`~hirlbench.errors.PluginError` naming the learner and its plugin, so the
    run fails that learner's sessions (error records) and the others go on, as for teachers.
    ``time_limit_s``: seconds one call may take per session it serves (``--decision-time-limit``;
    None: the class default).
    """

    _FORWARD = ("observe", "receive_feedback", "receive_demonstration", "begin_evaluation", "end_evaluation")
    #: seconds one learner call may take per session it serves (the teachers' decision default)
    time_limit_s: float = DEFAULT_DECISION_TIME_LIMIT_S

    def __init__(self, inner, spec, time_limit_s: float | None = None):
        self.inner, self.spec = inner, spec
        if time_limit_s is not None:
            self.time_limit_s = time_limit_s
        self._watch = math.isfinite(self.time_limit_s) and _WATCHDOG.start(self.time_limit_s)

    @classmethod
    def build(cls, make, spec, n: int, time_limit_s: float | None = None) -> "GuardedLearners":
        """``make()`` (building the n sessions' learners: the plugin's factory) under the same guard, then wrapped."""
        guard = cls(None, spec, time_limit_s)
        guard.inner = guard.timed("building the learner", n, make, ())
        return guard

    def _fail(self, reason: str) -> PluginError:
        return PluginError(self.spec.plugin, self.spec.name, f"learner {self.spec.name!r}: {reason}", kind="learner")

    def _call(self, name: str, *args):
        n = len(args[0]) if args and hasattr(args[0], "__len__") else 1
        return self.timed(name, n, getattr(self.inner, name), args)

    def timed(self, what: str, n: int, fn, args: tuple):
        """``fn(*args)`` under the guard, the time limit that of a call serving ``n`` sessions."""
        return timed_call(what, self.time_limit_s * max(n, 1), fn, args, watch=self._watch, fail=self._fail,
                          passthrough=(PluginError,))

    def _moves(self, name: str, idx, s):
        import numpy as np

        moves = self._call(name, idx, s)
        try:
            arr = np.asarray(moves)
            ok = arr.shape == (len(idx),) and np.issubdtype(arr.dtype, np.integer) and ((arr >= 0) & (arr <= 5)).all()
        except Exception:  # noqa: BLE001
            ok = False
        if not ok:
            raise self._fail(f"{name} returned {moves!r}; expected one move 0..5 per session")
        return arr

    def act(self, idx, s):
        return self._moves("act", idx, s)

    def greedy(self, idx, s):
        return self._moves("greedy", idx, s)

    def __getattr__(self, name: str):
        if name in GuardedLearners._FORWARD:
            return lambda *args: self._call(name, *args)
        return getattr(self.inner, name)
