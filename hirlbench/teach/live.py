"""The browser as a teacher: ``decide(step_context)`` shows the robot and waits for the person.

:class:`Live` is the state one participant's worker thread and web requests share (under one
condition variable): the frame on screen, the person's pending answer, the tab that owns the
run. :class:`BrowserTeacher` is the teacher :func:`hirlbench.sim.session.run_session` calls.
At each decision point it publishes a frame — the camera image of the arm *before* the step —
and waits up to the pace for an answer. What a judgement refers to is the study's ``credit``:

- ``"past"`` (the default): the frame shows the move just made as a trail; the robot keeps
  moving at the pace whatever the person does, and a good / bad press is credited to the move
  that was on screen one reaction delay before it (the page applies the person's calibrated
  delay model, :mod:`hirlbench.teach.credit`, to its own clock, and names the frame). The
  teacher answers ``PastFeedback`` on that move's step (the engine's "feedback on a past step",
  docs/engine.md) at the end of the frame on screen; :data:`HOLD_STEPS` bounds how far back;
- ``"next"``: the frame shows the learner's chosen next move as an arrow; a press runs it at
  once and judges it (``Feedback``, label ``feedback`` on that row).

In both modes:

- nothing: the learner's move runs (label ``none``);
- take over: the robot waits for the person's moves; each move is one demonstration step
  (``Demonstration([move])``) until they hand back, the budget is spent or the episode ends.

Every answer names the frame it answers; an answer to a frame that is no longer on screen, or
one the rules forbid (no budget left, a move while not in control), is refused before it can
reach the session, so nothing is recorded for it. The engine applies budgets, Done/Time and the
time limit exactly as in simulated sessions.
"""

from __future__ import annotations

import secrets
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable

from hirlbench.sim.teaching import Demonstration, Feedback, PastFeedback, SessionContext, StepContext
from hirlbench.teach import view
from hirlbench.teach.credit import DEFAULT_MODEL, MAX_DELAY_S

#: why a session stops when its page is gone
PAGE_CLOSED = "the participant's page was closed"
#: answers a participant's page can send
KINDS = ("feedback", "takeover", "move", "handback", "practice")
#: credit modes: judge the move just made (default) or the announced next move
CREDIT_MODES = ("past", "next")
#: "past" mode: a press may judge one of the moves of the last HOLD_STEPS - 1 frames; rows are
#: written HOLD_STEPS steps late, so the judged row carries its feedback when it reaches the disk
HOLD_STEPS = 8


class Refused(Exception):
    """An answer the rules do not allow now; ``status`` is the HTTP status to answer with."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status


class SessionStopped(Exception):
    """The session ends early: the server is stopping or the participant left (``reason``)."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


@dataclass
class Answer:
    kind: str
    value: int | None = None  # feedback: +1 / -1; move: action 0-5
    received: float = 0.0
    delay_s: float | None = None  #: measured by the page: the judged frame shown -> the key press


@dataclass
class Credit:
    """A "past"-mode judgement waiting to reach the session: ``value`` on the move of ``session_step``."""

    session_step: int
    value: int
    delay_s: float | None
    version: int


@dataclass
class Live:
    """One participant run's shared state; every access holds :attr:`cond`."""

    run_id: str
    participant_id: str
    idle_pause_s: float
    abandon_s: float
    cond: threading.Condition = field(default_factory=threading.Condition)
    tab_key: str = field(default_factory=lambda: secrets.token_urlsafe(16))
    last_seen: float = field(default_factory=time.monotonic)
    credit: str = "past"  #: the study's credit mode (CREDIT_MODES)
    phase: str = "ready"  # ready | practice | running | between | finished | stopped
    task_index: int = 0
    version: int = 0
    frame: dict[str, Any] | None = None
    image: bytes = b""
    awaiting: bool = False  # the frame on screen waits for an answer
    mode: str = "watch"  # watch | takeover
    pending: Answer | None = None
    start_requested: bool = False
    stop_reason: str | None = None
    note: str = ""
    last_answer: dict[str, Any] | None = None  #: the last answer that reached the session
    sessions: list[dict[str, Any]] = field(default_factory=list)
    delay_model: dict[str, Any] = field(default_factory=lambda: dict(DEFAULT_MODEL))  #: the person's (credit.py)
    moves: dict[int, dict[str, Any]] = field(default_factory=dict)  #: frame version -> the move it shows ("past")
    credits: deque = field(default_factory=deque)  #: accepted "past" judgements not yet in the session
    credited: set = field(default_factory=set)  #: session steps judged in this session
    practice_delays: list[float] = field(default_factory=list)
    hidden: bool = False  #: the page reports its tab is hidden: the session pauses
    practiced: bool = False  #: the practice block is done (its delay model set)
    order: tuple[str, ...] = ()  #: this participant's task order (counterbalanced)
    ended_at: float = 0.0  #: monotonic time the last task ended (breaks)

    # --- tab ownership --------------------------------------------------------------------
    def seen(self, tab_key: str | None) -> None:
        """Check the request comes from the tab that owns the run; note it is alive."""
        if not tab_key or not secrets.compare_digest(tab_key.encode("utf-8", "surrogateescape"), self.tab_key.encode()):
            raise Refused(409, "this session is open in another tab or window; keep using that one")
        self.last_seen = time.monotonic()
        self.cond.notify_all()

    def claim(self) -> str:
        """Give the run to a new tab if the owning tab has gone quiet; else refuse."""
        if time.monotonic() - self.last_seen < self.idle_pause_s:
            raise Refused(409, "this session is already open in another tab or window; close this one")
        self.tab_key = secrets.token_urlsafe(16)
        self.hidden = False  # the old tab's last word (hidden as it closed) is not the new tab's
        self.last_seen = time.monotonic()
        self.cond.notify_all()
        return self.tab_key

    def idle(self) -> bool:
        """The owning page has gone quiet (no request for ``idle_pause_s``)."""
        return time.monotonic() - self.last_seen > self.idle_pause_s

    # --- answers from the page ------------------------------------------------------------
    def submit(self, kind: str, value: int | None, frame: int, delay_s: float | None = None) -> None:
        """Queue the person's answer to frame ``frame``, or raise :class:`Refused`."""
        if delay_s is not None and not 0.0 < delay_s <= 60.0:
            raise Refused(422, "'delay_s' must be the seconds from the judged frame to the key press (0-60)")
        if kind == "practice":
            self._practice_press(frame, delay_s)
            return
        if kind == "feedback" and self.credit == "past":
            self._credit(value, frame, delay_s)
            return
        if self.phase != "running" or not self.awaiting or self.frame is None:
            raise Refused(409, "the robot is not waiting for an answer right now")
        if frame != self.version:
            raise Refused(409, f"too late: frame {frame} is gone, the robot has moved on (frame {self.version} is on screen)")
        if self.pending is not None:
            raise Refused(409, "this move has already been answered")
        f = self.frame
        if kind == "feedback":
            if self.mode != "watch":
                raise Refused(409, "feedback judges the robot's moves; hand back control first")
            if f["feedback_left"] <= 0:
                raise Refused(409, "no feedback left in this session's budget")
        elif kind == "takeover":
            if self.mode != "watch":
                raise Refused(409, "you are already in control")
            if f["demo_left"] <= 0:
                raise Refused(409, "no demonstration steps left in this session's budget")
        elif kind == "move":
            if self.mode != "takeover":
                raise Refused(409, "take over first to move the arm yourself")
        elif kind == "handback":
            if self.mode != "takeover":
                raise Refused(409, "the robot is already in control")
        else:  # the web layer checks kinds; this keeps the rule in one place for other callers
            raise Refused(400, f"unknown answer {kind!r}; expected one of {', '.join(KINDS)}")
        self.pending = Answer(kind, value, time.monotonic(), delay_s)
        self.cond.notify_all()

    def _credit(self, value: int | None, frame: int, delay_s: float | None) -> None:
        """A "past"-mode judgement of the move frame ``frame`` showed (see the module docstring)."""
        if self.phase != "running" or self.frame is None:
            raise Refused(409, "the robot is not moving right now")
        if self.mode != "watch":
            raise Refused(409, "feedback judges the robot's moves; hand back control first")
        move = self.moves.get(frame)
        if move is None:
            raise Refused(409, f"too late: frame {frame} is no longer among the last moves (frame {self.version} is on screen)")
        if move["session_step"] is None:
            raise Refused(409, "no move had been made yet when you pressed; judge a move after it is made")
        if move["label"] != "none":
            raise Refused(409, "that move was yours (a demonstration); judge the robot's moves")
        if self.frame["session_step"] - move["session_step"] >= HOLD_STEPS:
            raise Refused(409, f"too late: move {move['step']} of attempt {move['episode']} is too far back")
        if move["session_step"] in self.credited:
            raise Refused(409, f"move {move['step']} of attempt {move['episode']} already has your judgement")
        if self.frame["feedback_left"] - len(self.credits) <= 0:
            raise Refused(409, "no feedback left in this session's budget")
        self.credits.append(Credit(move["session_step"], int(value), delay_s, frame))
        self.credited.add(move["session_step"])
        n = (self.last_answer or {}).get("n", 0) + 1
        word = "good" if value > 0 else "bad"
        self.last_answer = {"n": n, "kind": "feedback", "value": value, "episode": move["episode"], "step": move["step"],
                            "session_step": move["session_step"], "action": move["action"], "frame": frame}
        self.note = (f"Recorded: {word} for move {move['step']} of attempt {move['episode']} "
                     f"({view.ACTION_NAMES[move['action']]}).")
        self.cond.notify_all()

    def _practice_press(self, frame: int, delay_s: float | None) -> None:
        """A press in the practice block: its delay after the practice move it answers."""
        if self.phase != "practice" or self.frame is None:
            raise Refused(409, "the practice is not running")
        if delay_s is None:
            raise Refused(422, "a practice press needs 'delay_s'")
        move = self.moves.get(frame)
        if move is None or move.get("answered"):
            raise Refused(409, "that practice move has already been answered")
        move["answered"] = True
        if delay_s <= MAX_DELAY_S:
            self.practice_delays.append(round(float(delay_s), 3))
        self.note = f"{len(self.practice_delays)} of {self.frame.get('of', 0)} moves answered."
        self.cond.notify_all()

    # --- what the page polls --------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        """The run's state as JSON for the page (no image)."""
        return {
            "run_id": self.run_id,
            "participant_id": self.participant_id,
            "phase": self.phase,
            "task_index": self.task_index,
            "version": self.version,
            "awaiting": self.awaiting,
            "paused": self.phase == "running" and (self.idle() or self.hidden),
            "credit": self.credit,
            "delay_model": self.delay_model,
            "practiced": self.practiced,
            "order": list(self.order),
            "mode": self.mode,
            "frame": self.frame,
            "note": self.note,
            "last_answer": self.last_answer,
            "sessions": list(self.sessions),
            "stop_reason": self.stop_reason,
        }


class BrowserTeacher:
    """The participant as a hirlbench teacher (see the module docstring)."""

    def __init__(self, live: Live, pace_s: float, task_index: int, n_tasks: int, time_limit_s: float) -> None:
        self.live = live
        self.pace_s = pace_s
        self.task_index = task_index
        self.n_tasks = n_tasks
        self.time_limit_s = time_limit_s
        self.takeovers = 0
        self.response_s: float | None = None  # of the answer behind the last decision
        self.past = live.credit == "past"
        #: the engine keeps this many past steps for PastFeedback ("past" mode only)
        self.feedback_window = HOLD_STEPS if self.past else 0
        #: (session step judged, step it was given at, value, the press's delay), in order
        self.applied: list[tuple[int, int, int, float | None]] = []
        self.dropped: list[int] = []  #: judgements that could not reach the session (it ended, or a take-over)
        self.last_move: dict[str, Any] | None = None  #: the move just made, for the next frame's trail
        self._cell_before: Any = None

    def reset(self, session_context: SessionContext) -> None:
        self.ctx = session_context
        self.geometry = session_context.env.geometry()
        self.takeovers = 0
        self.last_move = None
        with self.live.cond:
            self.live.mode = "watch"
            self.live.moves.clear()
            self.live.credits.clear()
            self.live.credited.clear()

    def demo_id(self) -> str:
        """The id of the take-over in progress: one demonstration per take-over."""
        return f"{self.ctx.session_id}-d{self.takeovers}"

    def moved(self, row: dict[str, Any], session_step: int) -> None:
        """``on_row``'s news of the move just made (the env is after it): the next frame's trail."""
        env = self.ctx.env
        cell_after = tuple(getattr(env, "cell", ()) or ())
        self.last_move = {
            "session_step": session_step, "episode": int(row["episode"]), "step": int(row["step"]),
            "action": int(row["action"]), "action_name": view.ACTION_NAMES[int(row["action"])],
            "label": row["label"], "reached": bool(row["episode_success"]),
            "trail": view.trail(self.geometry, self._cell_before, cell_after) if self._cell_before else None,
        }

    def _publish(self, sc: StepContext, image: bytes, overlay: dict | None) -> None:
        live = self.live
        sps = self.ctx.seconds_per_step
        t_session = (sc.session_step - 1) * sps
        live.version += 1
        live.image = image
        move = self.last_move or {"session_step": None, "label": "none"}
        live.frame = {
            "version": live.version,
            "task": self.ctx.task_name,
            "task_index": self.task_index,
            "n_tasks": self.n_tasks,
            "episode": sc.episode,
            "step": sc.step,
            "session_step": sc.session_step,
            "t_session": t_session,
            "time_limit": self.time_limit_s,
            "time_left": max(self.time_limit_s - t_session, 0.0),
            "seconds_per_step": sps,
            "demo_left": sc.demo_budget_left,
            "feedback_left": sc.feedback_budget_left,
            "demo_budget": self.ctx.demo_budget,
            "feedback_budget": self.ctx.feedback_budget,
            "learner_action": sc.learner_action,
            "learner_action_name": view.ACTION_NAMES[sc.learner_action],
            "distance_to_goal": round(sc.distance_to_goal, 4),
            "mode": live.mode,
            "credit": live.credit,
            "pace_s": self.pace_s,
            "overlay": overlay,
            "move": move if self.past else None,
            "geometry": _plan(self.geometry, sc.env),
        }
        if self.past:
            live.moves[live.version] = move
            for v in [v for v in live.moves if v <= live.version - HOLD_STEPS]:
                del live.moves[v]
        live.awaiting = True
        live.pending = None
        live.cond.notify_all()

    def decide(self, step_context: StepContext):
        """Show this step and wait for the person (see the module docstring)."""
        sc = step_context
        live = self.live
        self._cell_before = tuple(getattr(sc.env, "cell", ()) or ()) or None
        image = view.png(sc.env.render())  # outside the lock: ~0.1 s of rendering
        overlay = view.overlay(sc.env, self.geometry)
        with live.cond:
            if live.mode == "takeover" and sc.step == 1:
                live.mode, live.note = "watch", f"Attempt {sc.episode}: the arm is back at the start and the robot is in control."
            elif live.mode == "takeover" and sc.demo_budget_left <= 0:
                live.mode, live.note = "watch", "No demonstration moves left: the robot is in control."
            self._publish(sc, image, overlay)
            shown = time.monotonic()
            deadline = shown + self.pace_s
            try:
                while True:
                    if live.stop_reason:
                        raise SessionStopped(live.stop_reason)
                    now = time.monotonic()
                    if live.idle() or live.hidden:  # nobody is watching: the study clock waits, then gives up
                        if now - live.last_seen > live.abandon_s:
                            live.stop_reason = PAGE_CLOSED
                            raise SessionStopped(live.stop_reason)
                        deadline = now + self.pace_s
                    answer, live.pending = live.pending, None
                    if answer is not None:
                        decision = self._apply(answer, sc, shown)
                        if decision is not _AGAIN:
                            return decision
                        self._publish(sc, image, overlay)  # same step, new mode: a new frame
                        shown = time.monotonic()
                        deadline = shown + self.pace_s
                        continue
                    if live.mode == "watch" and now >= deadline:
                        self.response_s = None
                        return self._past_credit(sc) if self.past else None
                    live.cond.wait(timeout=0.05 if live.mode == "watch" else 0.25)
            finally:
                live.awaiting = False

    def _past_credit(self, sc: StepContext) -> PastFeedback | None:
        """The oldest waiting "past" judgement still within reach, as this step's answer."""
        credits = self.live.credits
        while credits:
            c = credits.popleft()
            if 1 <= sc.session_step - c.session_step <= HOLD_STEPS:
                self.applied.append((c.session_step, sc.session_step, c.value, c.delay_s))
                return PastFeedback(c.value, c.session_step)
            self.dropped.append(c.session_step)
        return None

    def finish(self) -> None:
        """The session is over: judgements still waiting never reached it."""
        with self.live.cond:
            self.dropped.extend(c.session_step for c in self.live.credits)
            self.live.credits.clear()

    def _apply(self, answer: Answer, sc: StepContext, shown: float):
        live = self.live
        if answer.kind == "feedback":  # "next" mode: the move on screen runs now, judged
            self.response_s = answer.delay_s if answer.delay_s is not None else answer.received - shown
            word = "good" if answer.value > 0 else "bad"
            live.note = f"Recorded: {word} (attempt {sc.episode}, move {sc.step})."
            self._answered(answer, sc, sc.learner_action)
            return Feedback(int(answer.value))
        if answer.kind == "takeover":
            live.mode = "takeover"
            self.takeovers += 1
            live.note = "Take-over started: each key press moves the hand one step."
            return _AGAIN
        if answer.kind == "handback":
            live.mode = "watch"
            live.note = "The robot is in control again."
            return _AGAIN
        # move
        self.response_s = answer.delay_s if answer.delay_s is not None else answer.received - shown
        live.note = f"You moved the arm (attempt {sc.episode}, move {sc.step})."
        self._answered(answer, sc, int(answer.value))
        return Demonstration([int(answer.value)])

    def _answered(self, answer: Answer, sc: StepContext, action: int) -> None:
        n = (self.live.last_answer or {}).get("n", 0) + 1
        self.live.last_answer = {"n": n, "kind": answer.kind, "value": answer.value, "episode": sc.episode,
                                 "step": sc.step, "session_step": sc.session_step, "action": action}


_AGAIN = object()


def _plan(geometry: dict[str, Any], env: Any) -> dict[str, Any] | None:
    """The task geometry in cells, for the page's plan view (None when the task lacks it)."""
    try:
        obstacle = geometry.get("obstacle")
        return {
            "lo": geometry["bounds"]["lo"],
            "hi": geometry["bounds"]["hi"],
            "targets": geometry["targets"],
            "obstacle": None if not obstacle else {"lo": obstacle["lo"], "hi": obstacle["hi"]},
            "cell": list(env.cell),
            "subgoal": int(getattr(env, "subgoal", 0)),
        }
    except (KeyError, AttributeError, TypeError):
        return None


RowHook = Callable[[dict[str, Any]], None]


class RowWriter:
    """``on_row`` for :func:`run_session`: one demo id per take-over, reaction delay, wall time.

    In "past" mode rows are held back :data:`HOLD_STEPS` steps: a PastFeedback the teacher gave
    on step ``k`` (at step ``t``) makes row ``k`` a feedback row with the press's delay and adds
    one to ``cum_feedback`` of rows ``k+1 .. t-1`` (the engine counts it from row ``t`` on), so
    the rows on disk are those the engine's own record holds. :meth:`flush` writes the rest.
    """

    def __init__(self, teacher: BrowserTeacher, write: RowHook) -> None:
        self.teacher = teacher
        self.write = write
        self.held: deque[dict[str, Any]] = deque()
        self.session_step = 0
        self._applied = 0

    def __call__(self, row: dict[str, Any]) -> None:
        t = self.teacher
        self.session_step += 1
        row = dict(row)
        if row["label"] == "demonstration":
            row["demo_id"] = t.demo_id()
        delay = t.response_s if row["label"] == "feedback" else None
        row["reaction_delay_s"] = None if delay is None else max(round(delay, 3), 0.001)
        row["wall_time"] = round(time.time(), 3)
        row["_step"] = self.session_step
        t.moved(row, self.session_step)
        if not t.past:
            self._out(row)
            return
        for k, at, value, delay_s in t.applied[self._applied:]:
            self._relabel(k, at, value, delay_s, row)
        self._applied = len(t.applied)
        self.held.append(row)
        while self.held and self.held[0]["_step"] <= self.session_step - HOLD_STEPS:
            self._out(self.held.popleft())

    def _relabel(self, k: int, at: int, value: int, delay_s: float | None, row_at: dict[str, Any]) -> None:
        by_step = {r["_step"]: r for r in self.held}
        judged = by_step.get(k)
        if judged is None or judged["label"] != "none" or at != row_at["_step"]:
            raise RuntimeError(f"teach: PastFeedback on step {k} given at step {at} cannot be recorded (a bug)")
        judged["label"] = "feedback"
        judged["feedback_value"] = int(value)
        judged["reaction_delay_s"] = None if delay_s is None else max(round(delay_s, 3), 0.001)
        for s in range(k + 1, at):
            by_step[s]["cum_feedback"] += 1

    def _out(self, row: dict[str, Any]) -> None:
        row.pop("_step", None)
        self.write(row)

    def flush(self) -> None:
        """Write the rows still held back (the session has ended)."""
        while self.held:
            self._out(self.held.popleft())


def row_writer(teacher: BrowserTeacher, write: RowHook) -> RowWriter:
    """The :class:`RowWriter` of ``teacher``'s session, writing with ``write``."""
    return RowWriter(teacher, write)
