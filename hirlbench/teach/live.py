"""The browser as a teacher: ``decide(step_context)`` shows the move and waits for the person.

:class:`Live` is the state one participant's worker thread and web requests share (under one
condition variable): the frame on screen, the person's pending answer, the tab that owns the
run. :class:`BrowserTeacher` is the teacher :func:`hirlbench.sim.session.run_session` calls.
At each decision point it publishes a frame — the camera image of the arm *before* the step,
with the learner's chosen move drawn as an arrow — and waits up to the pace for an answer:

- nothing: the learner's move runs (label ``none``);
- good / bad: the move runs and is judged (``Feedback``, label ``feedback`` on that row);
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
from dataclasses import dataclass, field
from typing import Any, Callable

from hirlbench.sim.teaching import Demonstration, Feedback, SessionContext, StepContext
from hirlbench.teach import view

#: answers a participant's page can send
KINDS = ("feedback", "takeover", "move", "handback")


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
    phase: str = "ready"  # ready | running | between | finished | stopped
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

    # --- tab ownership --------------------------------------------------------------------
    def seen(self, tab_key: str | None) -> None:
        """Check the request comes from the tab that owns the run; note it is alive."""
        if not tab_key or not secrets.compare_digest(tab_key, self.tab_key):
            raise Refused(409, "this session is open in another tab or window; keep using that one")
        self.last_seen = time.monotonic()
        self.cond.notify_all()

    def claim(self) -> str:
        """Give the run to a new tab if the owning tab has gone quiet; else refuse."""
        if time.monotonic() - self.last_seen < self.idle_pause_s:
            raise Refused(409, "this session is already open in another tab or window; close this one")
        self.tab_key = secrets.token_urlsafe(16)
        self.last_seen = time.monotonic()
        self.cond.notify_all()
        return self.tab_key

    def idle(self) -> bool:
        return time.monotonic() - self.last_seen > self.idle_pause_s

    # --- answers from the page ------------------------------------------------------------
    def submit(self, kind: str, value: int | None, frame: int) -> None:
        """Queue the person's answer to frame ``frame``, or raise :class:`Refused`."""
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
        self.pending = Answer(kind, value, time.monotonic())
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
            "paused": self.phase == "running" and self.idle(),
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

    def reset(self, session_context: SessionContext) -> None:
        self.ctx = session_context
        self.geometry = session_context.env.geometry()
        self.takeovers = 0
        with self.live.cond:
            self.live.mode = "watch"

    def demo_id(self) -> str:
        """The id of the take-over in progress: one demonstration per take-over."""
        return f"{self.ctx.session_id}-d{self.takeovers}"

    def _publish(self, sc: StepContext, image: bytes, overlay: dict | None) -> None:
        live = self.live
        sps = self.ctx.seconds_per_step
        t_session = (sc.session_step - 1) * sps
        live.version += 1
        live.image = image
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
            "demo_left": sc.demo_budget_left,
            "feedback_left": sc.feedback_budget_left,
            "demo_budget": self.ctx.demo_budget,
            "feedback_budget": self.ctx.feedback_budget,
            "learner_action": sc.learner_action,
            "learner_action_name": view.ACTION_NAMES[sc.learner_action],
            "distance_to_goal": round(sc.distance_to_goal, 4),
            "mode": live.mode,
            "pace_s": self.pace_s,
            "overlay": overlay,
            "geometry": _plan(self.geometry, sc.env),
        }
        live.awaiting = True
        live.pending = None
        live.cond.notify_all()

    def decide(self, step_context: StepContext):
        """Show this step and wait for the person (see the module docstring)."""
        sc = step_context
        live = self.live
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
                    if live.idle():  # nobody is watching: the study clock waits, then gives up
                        if now - live.last_seen > live.abandon_s:
                            live.stop_reason = "the participant's page was closed"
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
                        return None
                    live.cond.wait(timeout=0.05 if live.mode == "watch" else 0.25)
            finally:
                live.awaiting = False

    def _apply(self, answer: Answer, sc: StepContext, shown: float):
        live = self.live
        if answer.kind == "feedback":
            self.response_s = answer.received - shown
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
        self.response_s = answer.received - shown
        live.note = f"You moved the arm (attempt {sc.episode}, move {sc.step})."
        self._answered(answer, sc, int(answer.value))
        return Demonstration([int(answer.value)])

    def _answered(self, answer: Answer, sc: StepContext, action: int) -> None:
        n = (self.live.last_answer or {}).get("n", 0) + 1
        self.live.last_answer = {"n": n, "kind": answer.kind, "value": answer.value, "episode": sc.episode,
                                 "step": sc.step, "action": action}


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


def row_writer(teacher: BrowserTeacher, write: RowHook) -> RowHook:
    """``on_row`` for :func:`run_session`: one demo id per take-over, reaction delay, wall time."""

    def on_row(row: dict[str, Any]) -> None:
        row = dict(row)
        if row["label"] == "demonstration":
            row["demo_id"] = teacher.demo_id()
        delay = teacher.response_s if row["label"] == "feedback" else None
        row["reaction_delay_s"] = None if delay is None else max(round(delay, 3), 0.001)
        row["wall_time"] = round(time.time(), 3)
        write(row)

    return on_row
