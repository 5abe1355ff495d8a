"""A teaching study: its settings, its participants, one worker thread per running session.

Each participant runs the configured tasks in order; each task is one ordinary
:func:`hirlbench.sim.session.run_session` (pybullet backend, the study's budgets and time limit)
whose teacher is the participant's browser (:class:`~hirlbench.teach.live.BrowserTeacher`). The
worker thread of a session writes its rows as they happen and, when the session ends, validates
the data file with the dataset validator and derives the session's outcome from the rows on
disk, the same way ``hirlbench dataset info`` does.
"""

from __future__ import annotations

import math
import re
import secrets
import sys
import threading
import time
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pandas as pd

from hirlbench.errors import OutputFolderError
from hirlbench.run.outdir import FolderLock
from hirlbench.teach.record import StudyFolderError

from hirlbench.data.errors import DatasetError
from hirlbench.data.summary import session_table
from hirlbench.sim.session import DEFAULT_DEMO_BUDGET, DEFAULT_FEEDBACK_BUDGET, SessionConfig, run_session
from hirlbench.teach import view
from hirlbench.teach.credit import fit_delay
from hirlbench.teach.live import PAGE_CLOSED, BrowserTeacher, Live, Refused, SessionStopped, row_writer
from hirlbench.teach.studyfile import DEFAULT_PRACTICE_GAP_S, task_order
from hirlbench.teach.record import Recorder

#: pybullet clients are created and closed one at a time
_PYBULLET = threading.Lock()
PARTICIPANT_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,39}")
BACKEND = "pybullet"


@dataclass(frozen=True)
class StudyConfig:
    """A study's settings, recorded with every session it runs."""

    tasks: tuple[str, ...]
    out: Path
    pace_s: float = 1.0  #: wall-clock seconds the robot waits for an answer before each move
    time_limit_s: float | None = None  #: simulated session time limit; None: the task's own
    demo_budget: int = DEFAULT_DEMO_BUDGET
    feedback_budget: int = DEFAULT_FEEDBACK_BUDGET
    learner: str = "advise"
    seed: int | None = None  #: None: a fresh seed per session (recorded)
    participant: str | None = None  #: a fixed participant id (the page does not ask)
    idle_pause_s: float = 3.0  #: the page silent this long: the session pauses
    abandon_s: float = 300.0  #: paused this long: the session ends (its rows are kept)
    credit: str = "past"  #: "past": a press judges the move just made; "next": the announced next move
    practice_moves: int = 10  #: moves of the practice block that measures the reaction delay (0: none)
    practice_gap_s: tuple[float, float] = DEFAULT_PRACTICE_GAP_S  #: practice moves come at uniform gaps in this range (s)
    max_live: int = 4  #: sessions (practice or task) running at once; more wait (each holds a pybullet scene)
    counterbalance: str = "fixed"  #: "latin": a balanced Latin square of task orders over participants
    participant_ids: str = "typed"  #: "typed" (the consent page asks), "server" (issued P001, ...), "list"
    ids: tuple[str, ...] = ()  #: the IDs allowed with participant_ids = "list"
    break_s: float = 0.0  #: the shortest break between two tasks (s)
    title: str = "Teach the robot arm"
    consent_text: str = ""  #: the study file's consent text ("" : the page's built-in text)
    instructions_text: str = ""
    end_code: str = ""  #: shown on the last page
    end_link: str = ""

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["out"] = str(self.out)
        d["tasks"] = list(self.tasks)
        return d


def check_participant_id(pid: Any) -> str:
    """A participant id: 1-40 letters, digits, ``_ . -``, starting with a letter or digit."""
    if not isinstance(pid, str) or not PARTICIPANT_ID.fullmatch(pid):
        raise Refused(
            422, "participant ID must be 1-40 letters, digits, '_', '.' or '-', starting with a letter or digit"
        )
    return pid


@dataclass
class Run:
    """One participant working through the study's tasks."""

    live: Live
    threads: list[threading.Thread] = field(default_factory=list)


class Study:
    """Participants, their runs and the recorder of one study folder."""

    def __init__(self, config: StudyConfig, registry: Any, on_event: Callable[[str], None] | None = None) -> None:
        """Open (or continue) the study folder ``config.out``, locked for this study while it runs.

        Raises :class:`~hirlbench.errors.OutputFolderError` naming the holder when another
        ``hirlbench teach`` (or run) has the folder, :class:`StudyFolderError` when it cannot hold
        a study. ``on_event`` gets a line per participant event (the server console's progress).
        """
        self.config = config
        self.registry = registry
        self.on_event = on_event
        if config.out.exists() and not config.out.is_dir():
            raise StudyFolderError(f"--out {str(config.out)!r} is a file, not a folder")
        self.lock = FolderLock(config.out)
        try:
            self.lock.acquire()
        except OutputFolderError as exc:
            raise OutputFolderError(str(exc).replace("by another hirlbench run", "by another hirlbench teach or run")) from None
        try:
            self.recorder = Recorder(config.out, registry.names("tasks"))
        except BaseException:
            self.lock.release()
            raise
        self.runs: dict[str, Run] = {}
        self._instructions: dict[str, str] = {}
        self._lock = threading.Lock()
        self.started = time.time()
        self.recorder.log({"event": "study_started", "time": self.started, "config": config.as_dict()})

    # --- participants ---------------------------------------------------------------------
    def new_run(self, participant_id: Any, consent: Any) -> Live:
        """Register a participant who consented; refuse ids in use or already recorded.

        With ``participant_ids = "server"`` the server issues the next free ``P001``-style ID
        (the page sends none); with ``"list"`` the ID must be one of the study's.
        """
        if consent is not True:
            raise Refused(422, "the participant must give consent before the study starts")
        if self.config.participant_ids == "server":
            if participant_id not in (None, ""):
                raise Refused(422, "this study issues participant IDs itself; leave the ID empty")
            with self._lock:
                taken = self.recorder.participants | {r.live.participant_id for r in self.runs.values()}
                k = len(taken) + 1
                while f"P{k:03d}" in taken:
                    k += 1
                participant_id = f"P{k:03d}"
        pid = check_participant_id(participant_id)
        if self.config.participant_ids == "list" and pid not in self.config.ids:
            raise Refused(422, f"participant ID {pid!r} is not one of this study's; check the ID you were given")
        if self.config.participant is not None and pid != self.config.participant:
            raise Refused(409, f"this study was started for participant {self.config.participant!r} only")
        with self._lock:
            for rid, r in list(self.runs.items()):
                if r.live.participant_id != pid:
                    continue
                with r.live.cond:
                    abandoned = r.live.phase == "ready" and r.live.idle()
                if not abandoned:
                    raise Refused(409, f"participant {pid!r} has already started; each participant runs the study once")
                del self.runs[rid]  # consented but never started a task, and the page is gone
            if pid in self.recorder.participants:
                raise Refused(409, f"participant {pid!r} already has sessions in {self.config.out}; choose a new ID")
            run_id = secrets.token_urlsafe(12)
            number = len(self.recorder.participants | {r.live.participant_id for r in self.runs.values()})
            live = Live(run_id, pid, self.config.idle_pause_s, self.config.abandon_s, credit=self.config.credit,
                        order=task_order(self.config.tasks, self.config.counterbalance, number))
            self.runs[run_id] = Run(live)
        self.recorder.log({"event": "participant_joined", "time": time.time(), "participant_id": pid,
                           "order": list(live.order)})
        self._event(f"{pid}: joined (tasks {', '.join(live.order)})")
        return live

    def resume(self, participant_id: Any) -> Live:
        """The run of a participant who comes back with their ID (the page was closed or reloaded).

        The run goes to the new tab once the old one has gone quiet; a task that was stopped
        because the page was closed stays recorded as stopped, and the participant carries on
        with the next one.
        """
        pid = check_participant_id(participant_id)
        with self._lock:
            found = [r for r in self.runs.values() if r.live.participant_id == pid]
        if not found:
            raise Refused(404, f"no participant {pid!r} is in this study session; check the ID"
                               + (" (the server was restarted: ask the study lead)" if pid in self.recorder.participants else ""))
        live = found[-1].live
        with live.cond:
            live.claim()
            if live.phase == "stopped" and live.stop_reason == PAGE_CLOSED:
                live.phase = "finished" if len(live.sessions) >= len(live.order) else "between"
                live.stop_reason = None
                live.note = "Welcome back: the task that was interrupted is kept as it was; carry on with the next one."
            live.cond.notify_all()
        self.recorder.log({"event": "participant_resumed", "time": time.time(), "participant_id": pid})
        self._event(f"{pid}: came back")
        return live

    def instructions(self, task: str) -> str:
        """What a participant is told about ``task``, from its geometry (targets, obstacle)."""
        if task not in self._instructions:
            spec = self.registry.task(task)
            env = spec.make(backend=spec.fastest_backend)
            try:
                geo = env.geometry()
            finally:
                env.close()
            n = len(geo.get("targets", [])) or 1
            text = "Teach the robot to move its hand to the green target."
            if n > 1:
                text = (f"Teach the robot to visit {n} targets in turn: the one to reach now is green, the "
                        "ones still to come are pale blue; when the hand reaches the green one, the next turns green.")
            if geo.get("obstacle"):
                text += " A brown box stands in the way: the arm cannot pass through it."
            self._instructions[task] = text + " Each time the hand gets there, or after too many moves, the arm starts again from the same place."
        return self._instructions[task]

    def run(self, run_id: str) -> Run:
        run = self.runs.get(run_id)
        if run is None:
            raise Refused(404, "no such study session; start again from the first page")
        return run

    def start_practice(self, run: Run) -> None:
        """Start the practice block (reaction-delay calibration) in a worker thread."""
        live = run.live
        if live.phase != "ready" or live.sessions:
            raise Refused(409, "the practice comes before the first task")
        if self.config.practice_moves <= 0:
            raise Refused(409, "this study has no practice block")
        self._check_capacity()
        live.phase, live.note, live.frame, live.awaiting = "practice", "", None, False
        live.practice_delays.clear()
        thread = threading.Thread(target=self._practice, args=(live,), daemon=True, name=f"practice-{live.participant_id}")
        run.threads.append(thread)
        thread.start()

    def _practice(self, live: Live) -> None:
        """Moves at unforeseeable gaps; each press's delay after the move it answers fits the person's model."""
        cfg = self.config
        task = live.order[0]
        rng = np.random.default_rng()
        env = None
        try:
            env = self._make_env(task)
            env.reset(seed=int(rng.integers(2**31)))
            geometry = env.geometry()
            trail = None

            for m in range(cfg.practice_moves + 1):
                image = view.png(env.render())
                with live.cond:
                    if live.stop_reason:
                        raise SessionStopped(live.stop_reason)
                    live.version += 1
                    live.image = image
                    move = {"session_step": m or None, "label": "none", "practice": True,
                            "trail": trail if m else None}
                    live.moves = {live.version: move}
                    live.frame = {"version": live.version, "practice": True, "index": m, "of": cfg.practice_moves,
                                  "task": task, "move": move, "overlay": view.overlay(env, geometry),
                                  "geometry": None, "mode": "watch", "credit": live.credit}
                    live.awaiting = m > 0
                    live.cond.notify_all()
                    gap = float(rng.uniform(*cfg.practice_gap_s)) if m < cfg.practice_moves else cfg.practice_gap_s[0]
                    end = time.monotonic() + gap
                    while time.monotonic() < end:
                        if live.stop_reason:
                            raise SessionStopped(live.stop_reason)
                        if live.idle() or live.hidden:
                            if time.monotonic() - live.last_seen > live.abandon_s:
                                live.stop_reason = PAGE_CLOSED
                                raise SessionStopped(live.stop_reason)
                            end = time.monotonic() + gap  # paused: start the wait again
                        live.cond.wait(0.05)
                if m == cfg.practice_moves:
                    break
                before = tuple(env.cell)
                action = env.expert_action()
                if action is None:
                    env.reset()
                    before, action = tuple(env.cell), env.expert_action()
                env.step(int(action))
                trail = view.trail(geometry, before, tuple(env.cell))
                if env.distance_to_goal() == 0:
                    env.reset()
            with live.cond:
                live.delay_model = fit_delay(live.practice_delays)
                live.phase, live.frame, live.awaiting, live.moves = "ready", None, False, {}
                d = live.delay_model
                live.note = (f"Your reaction time: about {d['median_s']:.2f} s ({d['n']} presses)."
                             if d["source"] == "practice" else
                             f"Only {d['n']} presses were measured: the study uses the default reaction time "
                             f"of {d['median_s']:.2f} s.")
                live.practiced = True
                live.cond.notify_all()
            self.recorder.log({"event": "practice", "time": time.time(), "participant_id": live.participant_id,
                               "delays_s": list(live.practice_delays), "delay_model": dict(live.delay_model)})
        except SessionStopped as stop:
            with live.cond:
                live.phase = "stopped"
                live.cond.notify_all()
            self.recorder.log({"event": "practice_stopped", "time": time.time(), "participant_id": live.participant_id,
                               "reason": stop.reason})
        finally:
            if env is not None:
                with _PYBULLET:
                    env.close()

    def start_next(self, run: Run) -> None:
        """Start the participant's next task in a worker thread."""
        live = run.live
        if self.config.practice_moves > 0 and not live.practiced and not live.sessions:
            raise Refused(409, "do the practice first")
        if live.phase not in ("ready", "between"):
            raise Refused(409, f"cannot start a task now (the study is {live.phase})")
        index = len(live.sessions)
        if index >= len(live.order):
            raise Refused(409, "every task of the study is done")
        rest = self.config.break_s - (time.monotonic() - live.ended_at) if live.sessions else 0.0
        if rest > 0:
            raise Refused(409, f"a break: the next task can start in {math.ceil(rest)} s")
        self._check_capacity()
        live.phase, live.task_index, live.note = "running", index, ""
        live.frame, live.awaiting, live.mode = None, False, "watch"
        thread = threading.Thread(target=self._session, args=(live, index), daemon=True,
                                  name=f"teach-{live.participant_id}-{index}")
        run.threads.append(thread)
        thread.start()

    def stop(self, reason: str = "the study server stopped", timeout: float = 10.0) -> None:
        """End every running session (their rows are kept, their end logged as stopped), wait for
        the workers, and release the folder."""
        for run in list(self.runs.values()):
            with run.live.cond:
                run.live.stop_reason = run.live.stop_reason or reason
                run.live.cond.notify_all()
        for run in list(self.runs.values()):
            for t in run.threads:
                t.join(timeout)
        self.lock.release()

    def _make_env(self, task: str) -> Any:
        """A pybullet env of ``task``; one at a time (two connecting at once end the process: seen with
        two participants starting together)."""
        with _PYBULLET:
            return self.registry.task(task).make(backend=BACKEND, render_mode="rgb_array")

    def _check_capacity(self) -> None:
        live = sum(1 for r in list(self.runs.values()) if r.live.phase in ("practice", "running"))
        if live >= self.config.max_live:
            raise Refused(503, f"the study server already runs {live} sessions, its limit (--max-live); "
                               "please wait a minute and press start again")

    def _event(self, text: str) -> None:
        if self.on_event is not None:
            self.on_event(text)

    def status(self) -> list[dict[str, Any]]:
        """Who is where: one entry per participant run (for the token-protected /status page)."""
        out = []
        now = time.monotonic()
        for run in list(self.runs.values()):
            live = run.live
            with live.cond:
                f = live.frame or {}
                out.append({
                    "participant_id": live.participant_id, "phase": live.phase,
                    "task": live.order[live.task_index] if live.phase == "running" else None,
                    "task_index": live.task_index, "tasks_done": len(live.sessions), "tasks": len(live.order),
                    "session_time_s": f.get("t_session"), "feedback_left": f.get("feedback_left"),
                    "demo_left": f.get("demo_left"), "paused": live.phase == "running" and (live.idle() or live.hidden),
                    "hidden": live.hidden, "seen_s_ago": round(now - live.last_seen, 1),
                    "delay_model": dict(live.delay_model), "stop_reason": live.stop_reason,
                })
        return out

    # --- one session ----------------------------------------------------------------------
    def _session_id(self, pid: str, task: str) -> str:
        while True:
            sid = f"{pid}-{task}-{secrets.token_hex(3)}"
            if sid not in self.recorder.session_ids:
                return sid

    def _seed(self, pid: str, index: int) -> int:
        if self.config.seed is None:
            return secrets.randbits(32)
        ss = np.random.SeedSequence([self.config.seed, zlib.crc32(pid.encode()), index])
        return int(ss.generate_state(1, dtype=np.uint32)[0])

    def _session(self, live: Live, index: int) -> None:
        cfg = self.config
        task = live.order[index]
        pid = live.participant_id
        sid = self._session_id(pid, task)
        seed = self._seed(pid, index)
        env = None
        entry: dict[str, Any] = {"task": task, "session_id": sid, "index": index}
        try:
            env = self._make_env(task)
            limit = cfg.time_limit_s if cfg.time_limit_s is not None else float(env.session_time_limit)
            session_cfg = SessionConfig(
                demo_budget=cfg.demo_budget, feedback_budget=cfg.feedback_budget,
                learner=cfg.learner, time_limit_s=cfg.time_limit_s,
            )
            teacher = BrowserTeacher(live, cfg.pace_s, index, len(live.order), limit)
            writer = row_writer(teacher, self.recorder.append)
            self.recorder.log({
                "event": "session_started", "time": time.time(), "participant_id": pid, "session_id": sid,
                "task": task, "task_version": env.task_version, "backend": BACKEND, "seed": seed,
                "learner": cfg.learner, "session_config": session_cfg.as_dict(), "pace_s": cfg.pace_s,
                "seconds_per_step": env.seconds_per_step, "credit": cfg.credit, "delay_model": dict(live.delay_model),
            })
            self._event(f"{pid}: task {index + 1}/{len(live.order)} {task} started")
            outcome: dict[str, Any] = {}
            try:
                try:
                    result = run_session(
                        env, teacher, seed, session_cfg, task_name=task, session_id=sid, participant_id=pid,
                        on_row=writer,
                    )
                finally:
                    writer.flush()
                    teacher.finish()
                outcome = result.outcome
                entry["ended"] = "finished"
            except SessionStopped as stop:
                entry["ended"] = "stopped"
                entry["reason"] = stop.reason
            if cfg.credit == "past":
                entry["judgements_credited"] = len(teacher.applied)
                entry["judgements_dropped"] = len(teacher.dropped)
            entry.update(self._summary(sid))
            if outcome:
                entry["greedy_success"] = outcome.get("greedy_success")
        except Exception as exc:  # a bug must not leave the page waiting forever
            entry["ended"] = "error"
            entry["error"] = f"{type(exc).__name__}: {exc}"
            print(f"hirlbench teach: session {sid} failed: {entry['error']}", file=sys.stderr, flush=True)
        finally:
            if env is not None:
                with _PYBULLET:
                    env.close()
        self.recorder.log({"event": "session_ended", "time": time.time(), "participant_id": pid, **entry})
        self._event(f"{pid}: task {index + 1}/{len(live.order)} {task} {entry['ended']}"
                    + (f" ({entry.get('outcome')}, {entry.get('rows', 0)} moves)" if entry.get("outcome") else "")
                    + (f": {entry.get('reason') or entry.get('error')}" if entry["ended"] != "finished" else ""))
        with live.cond:
            live.sessions.append(entry)
            live.awaiting = False
            if entry["ended"] != "finished":
                live.phase = "stopped"
                live.stop_reason = live.stop_reason or entry.get("reason") or entry.get("error")
            else:
                live.phase = "finished" if len(live.sessions) == len(live.order) else "between"
            live.ended_at = time.monotonic()
            live.cond.notify_all()

    def _summary(self, sid: str) -> dict[str, Any]:
        """Validate the data file; the session's outcome derived from its rows on disk."""
        try:
            rows = self.recorder.session_rows(sid)
        except DatasetError as exc:
            print(f"hirlbench teach: recording invalid after session {sid}: {exc}", file=sys.stderr, flush=True)
            return {"valid": False, "validation_error": str(exc)}
        if rows.empty:
            return {"valid": True, "rows": 0}
        s = session_table(rows).iloc[0]
        done = s["outcome"] == "Done"  # attempts and time to completion exist for Done sessions only
        return {
            "valid": True,
            "rows": int(len(rows)),
            "outcome": str(s["outcome"]),
            **{k: _num(s[k]) if done else None for k in ("attempts", "time_to_completion")},
            **{k: _num(s[k]) for k in _SUMMARY_COUNTS},
        }


#: the session-table counts the summary reports
_SUMMARY_COUNTS = ("episodes", "interventions", "demonstrations", "demo_steps", "feedback", "feedback_positive")


def _num(v: Any) -> int | float | None:
    """A JSON number from a pandas cell (missing -> None, whole floats -> int)."""
    if pd.isna(v):
        return None
    f = float(v)
    return int(f) if f.is_integer() else f
