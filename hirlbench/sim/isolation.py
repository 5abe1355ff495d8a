"""Plugin teachers in a process of their own: they cannot end, hang or falsify a run (issue 25, item 4).

In-process, a plugin's ``decide`` can call ``sys.exit`` or ``os._exit`` (the run ends, or exits
0 with no records), raise ``KeyboardInterrupt`` (the run stops as if the user pressed Ctrl-C),
print into ``run --json``'s stdout, or spin in C code past ``--decision-time-limit`` (a signal
handler runs only between bytecodes). :class:`IsolatedTeacher` runs the plugin's teacher in a
child process instead (a fresh interpreter, no inherited locks or threads) and talks to it over
a socket pair:

* every call has the time limit; past it the child is killed (``SIGKILL``), so a C busy loop
  costs the limit, not its own length;
* whatever the child raises — ``SystemExit``, ``KeyboardInterrupt`` included — and the child's
  death (``os._exit``, a crash) are a :class:`~hirlbench.errors.PluginError` for that teacher's
  sessions, like any other plugin failure;
* the child's stdout is its stderr, and it ignores ``SIGINT`` (Ctrl-C is the run's).

The teacher sees the same contexts as in-process: plain fields are copied, the live objects
(``env``, ``learner`` and anything they return that cannot be copied) are proxies whose
attribute reads and method calls are answered by the run's process while it waits for the
answer. The session's ``rng`` is copied once at ``reset`` and lives in the child (it is the
teacher's own stream), so the decisions are the ones the teacher makes in-process. A proxy from
an earlier step's context is not kept: using it after its call returned is a ``ReferenceError``.

One child serves every teacher of one (plugin, teacher, params) in a run's process; a child that
is killed or died is started afresh for the next session. :func:`isolation_for` says which
teachers and learners are isolated: ``"auto"`` (the default) isolates every plugin that is not
built in.

A plugin's **learner** is called at every step, too often for a round trip per call: its
sessions run whole in a child (:class:`SessionRunner`: the engine, the guarded learner and the
teacher there; one round trip per job). The child publishes the deadline of each guarded call
in a :class:`_DeadlineSlot` the run's process reads while it waits, and is killed past it.
"""

from __future__ import annotations

import atexit
import dataclasses
import itertools
import math
import os
import pickle
import signal
import sys
import threading
import time
import weakref
from typing import Any

from hirlbench.errors import PluginError
from hirlbench.sim.teaching import InvalidDecision, SessionContext, StepContext, validate_decision

#: ``--plugin-isolation`` values: auto (plugins not built in), process (every scripted plugin), none
ISOLATION_MODES = ("auto", "process", "none")
#: seconds a child may take to start and build its first teacher (imports of numpy and the plugin)
START_TIMEOUT_S = 120.0
#: seconds past the deadline a session child published before it is killed (its own watchdog goes first)
SLOT_GRACE_S = 2.0
#: the payload of a child that runs sessions (:class:`SessionRunner`) rather than serving teachers
_SESSIONS = "sessions"
#: in a session child: the slot its plugin calls publish their deadlines in (:func:`hirlbench.sim.guard.timed_call`)
SLOT: "_DeadlineSlot | None" = None


def isolation_for(spec: Any, mode: str = "auto") -> bool:
    """Whether ``spec``'s teacher runs in a child process under ``mode`` (see :data:`ISOLATION_MODES`)."""
    from hirlbench.plugin.manager import DEFAULT_PLUGINS

    if mode not in ISOLATION_MODES:
        raise ValueError(f"plugin isolation must be one of {', '.join(ISOLATION_MODES)}, got {mode!r}")
    if mode == "none":
        return False
    return mode == "process" or getattr(spec, "plugin", "") not in DEFAULT_PLUGINS


# --- the wire ------------------------------------------------------------------------------------


class _DeadlineSlot:
    """Two doubles in a file both processes map: until when (``time.monotonic``, 0 for no call) the
    plugin call a session child runs now may run, and its limit in seconds.

    The child writes them around every guarded call (two stores, no round trip); the run's process
    reads them while it waits for the child's answer and kills the child :data:`SLOT_GRACE_S`
    past the deadline: a call spinning in C code, where the child's own watchdog cannot interrupt it.
    """

    SIZE = 16

    def __init__(self, fd: int):
        import mmap

        self.fd = fd
        self._map = mmap.mmap(fd, self.SIZE)
        self._view = memoryview(self._map).cast("d")

    @classmethod
    def create(cls) -> "_DeadlineSlot":
        import tempfile

        with tempfile.TemporaryFile() as f:  # unlinked at once: only the two processes hold it
            fd = os.dup(f.fileno())
        os.ftruncate(fd, cls.SIZE)
        return cls(fd)

    def set(self, deadline: float, limit: float) -> None:
        self._view[1] = limit
        self._view[0] = deadline

    def clear(self) -> None:
        self._view[0] = 0.0

    def overdue(self, now: float) -> float | None:
        """The running call's limit when it is more than the grace past its deadline, else None."""
        deadline = self._view[0]
        return self._view[1] if 0.0 < deadline and deadline + SLOT_GRACE_S < now else None

    def close(self) -> None:
        if self._view is None:
            return
        self._view.release()
        self._map.close()
        os.close(self.fd)
        self._view = None


@dataclasses.dataclass(frozen=True)
class _Handle:
    """A live object of the run's process, named by number, standing in a message."""

    hid: int


class _ChildFailed(Exception):
    """The child did not answer: it died, or it was killed past the time limit (``reason``)."""


class _Raised(Exception):
    """The plugin's code raised in the child: ``kind`` (the exception's class name) and ``text``."""

    def __init__(self, kind: str, text: str):
        super().__init__(kind, text)
        self.kind, self.text = kind, text


def _one_line(text: str) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= 200 else text[:197] + "..."


# --- the run's side ------------------------------------------------------------------------------


class _Host:
    """One child process serving the teachers of one spec (or running sessions, :class:`SessionRunner`),
    and the live objects it may reach.

    ``payload``: what the child loads first (cloudpickle: a plugin's class defined anywhere, lambdas
    too). ``shared``: also share a :class:`_DeadlineSlot` with the child, through which it says
    until when its current plugin call may run (the run's process kills it past that).
    """

    def __init__(self, payload: bytes, shared: bool = False):
        import socket
        import subprocess
        from multiprocessing.connection import Connection

        # a fresh interpreter (not multiprocessing's spawn: a loky worker's start method is 'loky',
        # which a spawned child cannot set up); its stdout is this process's stderr
        ours, theirs = socket.socketpair()
        self.slot = _DeadlineSlot.create() if shared else None
        fds = (theirs.fileno(),) + ((self.slot.fd,) if self.slot is not None else ())
        code = f"from hirlbench.sim.isolation import _child_entry; _child_entry({', '.join(map(str, fds))})"
        self.proc = subprocess.Popen([sys.executable, "-c", code], pass_fds=fds, stdin=subprocess.DEVNULL,
                                     stdout=sys.__stderr__.fileno() if sys.__stderr__ else subprocess.DEVNULL,
                                     close_fds=True)
        theirs.close()
        self.conn = Connection(ours.detach())
        self.conn.send((list(sys.path), payload))  # the plugin's modules import there as here
        self.objects: dict[int, Any] = {}
        self.pinned: dict[int, set[int]] = {}  # teacher -> handles it keeps for its session (reset's)
        self.ids = itertools.count(1)
        self.lock = threading.Lock()
        self.started = False

    def alive(self) -> bool:
        return self.proc.poll() is None and not self.conn.closed

    def _wait(self, seconds: float) -> int | None:
        import subprocess

        try:
            return self.proc.wait(seconds)
        except subprocess.TimeoutExpired:
            return None

    def kill(self) -> None:
        """End the child at once (it may be stuck in C code: SIGKILL)."""
        try:
            self.proc.kill()
            self._wait(5)
        except (OSError, ValueError, AttributeError):
            pass
        try:
            self.conn.close()
        except OSError:
            pass
        if self.slot is not None:
            self.slot.close()

    def handle(self, obj: Any, keep: set[int] | None) -> _Handle:
        """``obj`` as a handle the child can reach; kept in ``keep`` (or for the current call)."""
        hid = next(self.ids)
        self.objects[hid] = obj
        if keep is not None:
            keep.add(hid)
        return _Handle(hid)

    def request(self, message: tuple, limit: float | None, call_handles: set[int]) -> Any:
        """Send ``message``, answer the child's questions about live objects, return its answer.

        Raises :class:`_Raised` when the plugin raised, :class:`_ChildFailed` when the child died
        or did not answer within ``limit`` seconds, or (with a :class:`_DeadlineSlot`) when a call
        it runs is :data:`SLOT_GRACE_S` past the deadline it published (it is then killed).
        """
        deadline = None if limit is None else time.monotonic() + limit
        try:
            self.conn.send(message)
        except (OSError, ValueError, pickle.PicklingError) as exc:
            raise _ChildFailed(self._death(f"could not be sent its call ({type(exc).__name__})")) from None
        tick = 1.0 if self.slot is None else 0.1
        while True:
            now = time.monotonic()
            wait = None if deadline is None else deadline - now
            if wait is not None and wait <= 0:
                self.kill()
                raise _ChildFailed("timeout")
            if self.slot is not None:
                late = self.slot.overdue(now)
                if late is not None:
                    self.kill()
                    raise _ChildFailed(f"slot timeout {late:g}")
            try:
                ready = self.conn.poll(tick if wait is None or wait > tick else wait)
            except (OSError, ValueError):
                raise _ChildFailed(self._death("closed its pipe")) from None
            if not ready:
                if self.proc.poll() is not None and not self.conn.poll(0):
                    raise _ChildFailed(self._death("ended"))
                continue
            try:
                reply = self.conn.recv()
            except (EOFError, OSError):
                raise _ChildFailed(self._death("ended")) from None
            except Exception as exc:  # an answer that cannot be unpickled here
                raise _Raised("UnpicklingError", f"its answer cannot be read by the run ({_one_line(exc)})") from None
            kind = reply[0]
            if kind == "ok":
                return reply[1]
            if kind == "raised":
                raise _Raised(reply[1], reply[2])
            if kind == "failed":  # a session child's guard already said what the plugin did
                raise reply[1]
            self._serve(reply, call_handles)

    def _serve(self, question: tuple, call_handles: set[int]) -> None:
        """Answer the child's read (``attr``) or call (``invoke``) on a live object."""
        kind, hid = question[0], question[1]
        obj = self.objects.get(hid)
        try:
            if obj is None:
                raise ReferenceError("a context object of an earlier call was used after that call returned")
            if kind == "attr":
                value = getattr(obj, question[2])
                if callable(value) and not isinstance(value, type):
                    self.conn.send(("callable",))
                    return
            else:
                _, _, name, args, kwargs = question
                value = getattr(obj, name)(*self._decode(args), **self._decode(kwargs))
            self._send_value(value, call_handles)
        except Exception as exc:  # noqa: BLE001 - the plugin's question failed: the plugin sees the error
            self.conn.send(("error", type(exc).__name__, _one_line(str(exc))))

    def _send_value(self, value: Any, call_handles: set[int]) -> None:
        try:
            data = pickle.dumps(("value", value), protocol=pickle.HIGHEST_PROTOCOL)
        except Exception:  # noqa: BLE001 - a live object: the child gets a proxy of it
            self.conn.send(("value", self.handle(value, call_handles)))
            return
        self.conn.send_bytes(data)

    def _decode(self, value: Any) -> Any:
        if isinstance(value, _Handle):
            return self.objects.get(value.hid)
        if isinstance(value, tuple):
            return tuple(self._decode(v) for v in value)
        if isinstance(value, list):
            return [self._decode(v) for v in value]
        if isinstance(value, dict):
            return {k: self._decode(v) for k, v in value.items()}
        return value

    def _death(self, what: str) -> str:
        code = self._wait(2)
        if code is None:
            self.kill()
            return f"its process {what}"
        how = f"was killed by signal {-code}" if code < 0 else f"exited with code {code}"
        return f"its process {how}"

    def forget(self, hids: set[int]) -> None:
        for hid in hids:
            self.objects.pop(hid, None)


_HOSTS: dict[tuple, _Host] = {}
atexit.register(lambda: shutdown())  # before multiprocessing's own exit handler joins its children


def _host_for(spec: Any, params: dict[str, Any] | None) -> _Host:
    """This process's child for ``spec``'s teachers with ``params``, or (``params`` None) for the
    sessions of ``spec``'s learner; started afresh when the last one was killed or died."""
    import json

    import cloudpickle

    what = "sessions" if params is None else json.dumps(params, sort_keys=True, default=repr)
    key = (type(spec).__name__, spec.plugin, spec.name, what, os.getpid())
    host = _HOSTS.get(key)
    if host is None or not host.alive():
        if host is not None:
            host.kill()
        payload = cloudpickle.dumps((_SESSIONS, None) if params is None else (spec, params))
        host = _HOSTS[key] = _Host(payload, shared=params is None)
    return host


def shutdown() -> None:
    """End every child of this process (a run calls it when its sessions are done)."""
    for host in list(_HOSTS.values()):
        host.kill()
    _HOSTS.clear()


class IsolatedTeacher:
    """A plugin's teacher built and run in a child process (see the module docstring).

    Same interface and failures as :class:`hirlbench.sim.guard.GuardedTeacher`: every failure
    is a :class:`~hirlbench.errors.PluginError` naming ``plugin`` and ``name``.
    """

    decide_batch = None  #: the engine asks each session's teacher on its own (one call per answer)

    def __init__(self, spec: Any, params: dict[str, Any], time_limit_s: float | None):
        self.plugin, self.name = spec.plugin, spec.name
        self.limit = time_limit_s if time_limit_s is not None and math.isfinite(time_limit_s) and time_limit_s > 0 else None
        self.calls = 0
        self._host = _host_for(spec, params)
        self._tid = next(self._host.ids)
        self._session: set[int] = set()
        first = not self._host.started
        self._call("building the teacher", ("new", self._tid), START_TIMEOUT_S if first else self._limit_or_start(), set())
        self._host.started = True
        weakref.finalize(self, _drop, self._host, self._tid, self._session)

    def _limit_or_start(self) -> float:
        return max(self.limit or 0.0, 30.0)

    def fail(self, reason: str) -> PluginError:
        return PluginError(self.plugin, self.name, reason)

    def _call(self, what: str, message: tuple, limit: float | None, handles: set[int], call_no: int | None = None) -> Any:
        nth = "" if call_no is None else f" (call {call_no})"
        host = self._host
        with host.lock:
            try:
                return host.request(message, limit, handles)
            except _ChildFailed as exc:
                if str(exc) == "timeout":
                    raise self.fail(f"{what} took longer than the time limit of {limit:g} s{nth}; its process was stopped") from None
                raise self.fail(f"{what} failed: {exc}{nth}") from None
            except _Raised as exc:
                if exc.kind == "SystemExit":
                    raise self.fail(f"{what} called sys.exit({exc.text or ''}){nth}") from None
                raise self.fail(f"{what} raised {exc.kind}{': ' + exc.text if exc.text else ''}{nth}") from None

    def reset(self, session_context: SessionContext) -> None:
        """Start the session in the child (the context's live objects stay here, as proxies there)."""
        self._host.forget(self._session)
        self._session.clear()
        wire = _wire_context(session_context, self._host, self._session)
        self._call("reset", ("call", self._tid, "reset", (wire,)), self._limit_or_start(), self._session)

    @property
    def sources(self) -> Any:
        """The teacher's ``sources`` (what its demonstrations were drawn from), read from the child."""
        try:
            return self._call("reading sources", ("call", self._tid, "__sources__", ()), self._limit_or_start(), set())
        except PluginError:
            return None

    def decide(self, step_context: StepContext) -> Any:
        """The teacher's answer to one step, checked like an in-process plugin's."""
        self.calls += 1
        step: set[int] = set()
        wire = _wire_context(step_context, self._host, step)
        try:
            decision = self._call("decide", ("call", self._tid, "decide", (wire,)), self.limit, step, call_no=self.calls)
        finally:
            self._host.forget(step)
        try:
            return validate_decision(decision)
        except InvalidDecision as exc:
            raise self.fail(f"{exc} (call {self.calls})") from None


class SessionRunner:
    """A plugin learner's sessions, run in a child process: the engine, the learner (guarded as in
    the run's process, :class:`hirlbench.sim.guard.GuardedLearners`) and the teacher go there
    whole, the results come back.

    One round trip per job (a lock-step chunk, or one session on a backend that runs sessions one
    at a time), not per learner call. :meth:`call` runs ``fn(*args)`` (``fn`` importable, the args
    cloudpickled) in this process's child for ``spec``; whatever ends, kills or hangs the child —
    ``sys.exit`` outside a guarded call, ``os._exit``, a crash, a call spinning in C past the
    deadline it published — is a :class:`~hirlbench.errors.PluginError` of the learner.
    """

    def __init__(self, spec: Any):
        self.spec, self.plugin, self.name = spec, spec.plugin, spec.name

    def fail(self, reason: str) -> PluginError:
        return PluginError(self.plugin, self.name, f"learner {self.name!r}: {reason}", kind="learner")

    def call(self, what: str, fn: Any, *args: Any) -> Any:
        import cloudpickle

        try:
            data = cloudpickle.dumps((fn, args))
        except Exception as exc:  # noqa: BLE001 - something of the job cannot cross to the child
            raise self.fail(f"{what}: the job cannot be sent to its process ({type(exc).__name__}: {_one_line(exc)})") from None
        host = _host_for(self.spec, None)
        with host.lock:
            try:
                return host.request(("run", data), None, set())
            except _ChildFailed as exc:
                text = str(exc)
                if text.startswith("slot timeout "):
                    limit = float(text.split()[-1])
                    raise self.fail(f"{what}: a call took longer than the time limit of {limit:g} s; "
                                    "its process was stopped") from None
                raise self.fail(f"{what} failed: {text}") from None
            except _Raised as exc:
                if exc.kind == "SystemExit":
                    raise self.fail(f"{what} called sys.exit({exc.text or ''})") from None
                raise self.fail(f"{what} raised {exc.kind}{': ' + exc.text if exc.text else ''}") from None


def _drop(host: _Host, tid: int, handles: set[int]) -> None:
    host.forget(handles)
    if host.alive() and not host.lock.locked():
        try:
            host.conn.send(("drop", tid))
        except (OSError, ValueError):
            pass


def _wire_context(context: Any, host: _Host, keep: set[int]) -> tuple[str, dict[str, Any]]:
    """A session or step context as (kind, fields): plain values copied, live objects as handles."""
    kind = "session" if isinstance(context, SessionContext) else "step"
    cls = SessionContext if kind == "session" else StepContext
    fields: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        value = getattr(context, f.name)
        if f.name in ("env", "learner"):
            value = host.handle(value, keep)
        elif f.name == "extra":
            value = {k: _copyable(v, host, keep) for k, v in dict(value).items()}
        fields[f.name] = value
    return kind, fields


def _copyable(value: Any, host: _Host, keep: set[int]) -> Any:
    try:
        pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL)
        return value
    except Exception:  # noqa: BLE001
        return host.handle(value, keep)


# --- the child's side ----------------------------------------------------------------------------


class _Remote:
    """In the child: a live object of the run's process; reads and calls go over the pipe."""

    __slots__ = ("_conn", "_hid", "_cache")

    def __init__(self, conn: Any, hid: int):
        object.__setattr__(self, "_conn", conn)
        object.__setattr__(self, "_hid", hid)

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__") and name.endswith("__"):
            raise AttributeError(name)
        reply = _ask(self._conn, ("attr", self._hid, name))
        if reply == "callable":
            return lambda *args, **kwargs: _ask(self._conn, ("invoke", self._hid, name, _encode(args), _encode(kwargs)))
        return reply

    def __reduce__(self):  # passed back to the run's process: the object itself there
        return (_Handle, (self._hid,))


_CHILD_CONN: Any = None


def _ask(conn: Any, question: tuple) -> Any:
    conn.send(question)
    reply = conn.recv()
    if reply[0] == "callable":
        return "callable"
    if reply[0] == "error":
        exc_type = {"AttributeError": AttributeError, "ReferenceError": ReferenceError, "TypeError": TypeError,
                    "ValueError": ValueError, "KeyError": KeyError, "IndexError": IndexError}.get(reply[1], RuntimeError)
        raise exc_type(reply[2])
    return _decode_child(conn, reply[1])


def _encode(value: Any) -> Any:
    return value  # _Remote pickles as its handle (__reduce__)


def _decode_child(conn: Any, value: Any) -> Any:
    if isinstance(value, _Handle):
        return _Remote(conn, value.hid)
    if isinstance(value, dict):
        return {k: _decode_child(conn, v) for k, v in value.items()}
    return value


def _context(conn: Any, wire: tuple[str, dict[str, Any]]) -> Any:
    kind, fields = wire
    fields = {k: _decode_child(conn, v) for k, v in fields.items()}
    return (SessionContext if kind == "session" else StepContext)(**fields)


def _die_with_parent() -> None:
    """Linux: the kernel kills this child when the run's process dies (no orphaned busy loops)."""
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _child_entry(fd: int, slot_fd: int | None = None) -> None:  # pragma: no cover - runs in the child process
    """The child's main (``python -c``): the connection on ``fd`` (and a session child's
    :class:`_DeadlineSlot` on ``slot_fd``), then :func:`_child_main`."""
    from multiprocessing.connection import Connection

    global SLOT
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the run's: it stops the child
    _die_with_parent()
    if slot_fd is not None:
        SLOT = _DeadlineSlot(slot_fd)
    conn = Connection(fd)
    try:
        path, payload = conn.recv()
    except (EOFError, OSError):
        return
    sys.path[:] = path
    _child_main(conn, payload)


def _child_main(conn: Any, payload: bytes) -> None:  # pragma: no cover - runs in the child process
    """The child's loop: build teachers, run their calls, report what they raise."""
    import cloudpickle

    sys.stdout.flush()
    os.dup2(2, 1)  # the plugin's prints (and C libraries') go to stderr, never into `run --json`
    sys.stdout = sys.stderr
    try:
        spec, params = cloudpickle.loads(payload)
    except BaseException as exc:  # noqa: BLE001 - the plugin's module cannot be imported here
        conn.send(("raised", type(exc).__name__, _one_line(str(exc))))
        return
    if spec == _SESSIONS:
        _serve_sessions(conn)
        return
    teachers: dict[int, Any] = {}
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):
            return
        kind = message[0]
        if kind == "drop":
            teachers.pop(message[1], None)
            continue
        try:
            if kind == "new":
                teachers[message[1]] = spec.build(**params)
                result: Any = None
            else:
                _, tid, method, args = message
                teacher = teachers[tid]
                if method == "__sources__":
                    sources = getattr(teacher, "sources", None)
                    result = None if sources is None else list(sources) if not isinstance(sources, dict) else dict(sources)
                else:
                    result = getattr(teacher, method)(*[_context(conn, a) for a in args])
            data = pickle.dumps(("ok", result), protocol=pickle.HIGHEST_PROTOCOL)
        except BaseException as exc:  # noqa: BLE001 - SystemExit and KeyboardInterrupt are the plugin's too
            conn.send(("raised", type(exc).__name__, _raised_text(exc)))
            continue
        conn.send_bytes(data)


def _raised_text(exc: BaseException) -> str:
    return "" if exc.args == () else _one_line(" ".join(map(str, exc.args)) if isinstance(exc, SystemExit) else str(exc))


def _serve_sessions(conn: Any) -> None:  # pragma: no cover - runs in the child process
    """A session child's loop: run each job ``fn(*args)`` (:meth:`SessionRunner.call`), send its result."""
    import cloudpickle

    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):
            return
        try:
            if SLOT is not None:  # loading the job imports the plugin's modules: bounded too
                SLOT.set(time.monotonic() + START_TIMEOUT_S, START_TIMEOUT_S)
            try:
                fn, args = cloudpickle.loads(message[1])
            finally:
                if SLOT is not None:
                    SLOT.clear()
            result = fn(*args)
            try:
                data = pickle.dumps(("ok", result), protocol=pickle.HIGHEST_PROTOCOL)
            except Exception:  # noqa: BLE001 - a plugin's object in the results: cloudpickle has it by value
                data = cloudpickle.dumps(("ok", result))
        except PluginError as exc:  # the guard's sentence, as it would be in the run's process
            conn.send(("failed", exc))
            continue
        except BaseException as exc:  # noqa: BLE001 - SystemExit and KeyboardInterrupt are the plugin's too
            conn.send(("raised", type(exc).__name__, _raised_text(exc)))
            continue
        conn.send_bytes(data)
