"""A teaching study: its settings, its participants, one worker thread per running session.

Each participant runs the configured tasks in order; each task is one ordinary
:func:`hirlbench.sim.session.run_session` (pybullet backend, the study's budgets and time limit)
whose teacher is the participant's browser (:class:`~hirlbench.teach.live.BrowserTeacher`). The
worker thread of a session writes its rows as they happen and, when the session ends, validates
the data file with the dataset validator and derives the session's outcome from the rows on
disk, the same way ``hirlbench dataset info`` does.
"""

from __future__ import annotations

import re
import secrets
import sys
import threading
import time
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from hirlbench.data.errors import DatasetError
from hirlbench.data.summary import session_table
from hirlbench.sim.session import DEFAULT_DEMO_BUDGET, DEFAULT_FEEDBACK_BUDGET, SessionConfig, run_session
from hirlbench.teach.live import BrowserTeacher, Live, Refused, SessionStopped, row_writer
from hirlbench.teach.record import Recorder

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

    def __init__(self, config: StudyConfig, registry: Any) -> None:
        self.config = config
        self.registry = registry
        self.recorder = Recorder(config.out, registry.names("tasks"))
        self.runs: dict[str, Run] = {}
        self._instructions: dict[str, str] = {}
        self._lock = threading.Lock()
        self.started = time.time()
        self.recorder.log({"event": "study_started", "time": self.started, "config": config.as_dict()})

    # --- participants ---------------------------------------------------------------------
    def new_run(self, participant_id: Any, consent: Any) -> Live:
        """Register a participant who consented; refuse ids in use or already recorded."""
        pid = check_participant_id(participant_id)
        if consent is not True:
            raise Refused(422, "the participant must give consent before the study starts")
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
            live = Live(run_id, pid, self.config.idle_pause_s, self.config.abandon_s)
            self.runs[run_id] = Run(live)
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

    def start_next(self, run: Run) -> None:
        """Start the participant's next task in a worker thread."""
        live = run.live
        if live.phase not in ("ready", "between"):
            raise Refused(409, f"cannot start a task now (the study is {live.phase})")
        index = len(live.sessions)
        if index >= len(self.config.tasks):
            raise Refused(409, "every task of the study is done")
        live.phase, live.task_index, live.note = "running", index, ""
        live.frame, live.awaiting, live.mode = None, False, "watch"
        thread = threading.Thread(target=self._session, args=(live, index), daemon=True,
                                  name=f"teach-{live.participant_id}-{index}")
        run.threads.append(thread)
        thread.start()

    def stop(self, reason: str = "the study server stopped", timeout: float = 10.0) -> None:
        """End every running session (their rows are kept) and wait for the workers."""
        for run in list(self.runs.values()):
            with run.live.cond:
                run.live.stop_reason = run.live.stop_reason or reason
                run.live.cond.notify_all()
        for run in list(self.runs.values()):
            for t in run.threads:
                t.join(timeout)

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
        task = cfg.tasks[index]
        pid = live.participant_id
        sid = self._session_id(pid, task)
        seed = self._seed(pid, index)
        env = None
        entry: dict[str, Any] = {"task": task, "session_id": sid, "index": index}
        try:
            env = self.registry.task(task).make(backend=BACKEND, render_mode="rgb_array")
            limit = cfg.time_limit_s if cfg.time_limit_s is not None else float(env.session_time_limit)
            session_cfg = SessionConfig(
                demo_budget=cfg.demo_budget, feedback_budget=cfg.feedback_budget,
                learner=cfg.learner, time_limit_s=cfg.time_limit_s,
            )
            teacher = BrowserTeacher(live, cfg.pace_s, index, len(cfg.tasks), limit)
            self.recorder.log({
                "event": "session_started", "time": time.time(), "participant_id": pid, "session_id": sid,
                "task": task, "task_version": env.task_version, "backend": BACKEND, "seed": seed,
                "learner": cfg.learner, "session_config": session_cfg.as_dict(), "pace_s": cfg.pace_s,
                "seconds_per_step": env.seconds_per_step,
            })
            outcome: dict[str, Any] = {}
            try:
                result = run_session(
                    env, teacher, seed, session_cfg, task_name=task, session_id=sid, participant_id=pid,
                    on_row=row_writer(teacher, self.recorder.append),
                )
                outcome = result.outcome
                entry["ended"] = "finished"
            except SessionStopped as stop:
                entry["ended"] = "stopped"
                entry["reason"] = stop.reason
            entry.update(self._summary(sid))
            if outcome:
                entry["greedy_success"] = outcome.get("greedy_success")
        except Exception as exc:  # a bug must not leave the page waiting forever
            entry["ended"] = "error"
            entry["error"] = f"{type(exc).__name__}: {exc}"
            print(f"hirlbench teach: session {sid} failed: {entry['error']}", file=sys.stderr, flush=True)
        finally:
            if env is not None:
                env.close()
        self.recorder.log({"event": "session_ended", "time": time.time(), "participant_id": pid, **entry})
        with live.cond:
            live.sessions.append(entry)
            live.awaiting = False
            if entry["ended"] != "finished":
                live.phase = "stopped"
                live.stop_reason = live.stop_reason or entry.get("reason") or entry.get("error")
            else:
                live.phase = "finished" if len(live.sessions) == len(cfg.tasks) else "between"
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
