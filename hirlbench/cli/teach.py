"""`hirlbench teach`: serve the browser teaching interface and record a study."""

from __future__ import annotations

import ipaddress
import math
import signal
from urllib.parse import quote
import secrets
import socket
from pathlib import Path
from typing import List, Optional

import typer

from hirlbench.ui import console, err_console, fail


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def teach(
    ctx: typer.Context,
    task: List[str] = typer.Option([], "--task", help="A task to teach; repeat (or comma-separate) for several, run in this order (default: the first registered task)."),
    participant: Optional[str] = typer.Option(None, "--participant", help="Fixed participant ID (else the consent page asks for one)."),
    host: str = typer.Option("127.0.0.1", "--host", help="Address to listen on; beyond loopback a per-study token is required."),
    port: int = typer.Option(8765, "--port", min=0, max=65535, help="Port (0: any free port; the URL is printed)."),
    out: Path = typer.Option(Path("hirlbench-study"), "--out", help="Study folder: sessions.csv (schema v1) and sessions.jsonl."),
    pace: float = typer.Option(1.0, "--pace", help="Seconds the robot waits for an answer before each move."),
    time_limit: Optional[float] = typer.Option(None, "--time-limit", help="Session time limit in simulated seconds (default: the task's own)."),
    demo_budget: int = typer.Option(150, "--demo-budget", min=0, help="Demonstration steps per session."),
    feedback_budget: int = typer.Option(75, "--feedback-budget", min=0, help="Feedback signals per session."),
    learner: Optional[str] = typer.Option(None, "--learner", help="The learning robot: any registered learner (default: the first registered, `hirlbench list learners`)."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Root seed (default: a fresh seed per session; always recorded)."),
    token: Optional[str] = typer.Option(None, "--token", help="The study token (default: generated when --host is not loopback)."),
    abandon_after: float = typer.Option(300.0, "--abandon-after", help="End a session whose page has been closed this many seconds."),
    credit: str = typer.Option("past", "--credit", help="What a judgement refers to: 'past' (the move just made, credited after the person's measured reaction delay) or 'next' (the announced next move, run at once)."),
    practice_moves: int = typer.Option(10, "--practice-moves", min=0, max=100, help="Moves of the practice block that measures each participant's reaction delay (0: none, the default delay model)."),
    practice_gap: str = typer.Option("2.2,3.6", "--practice-gap", help="LOW,HIGH: practice moves come at uniform gaps in this range of seconds (unforeseeable, so a press measures a reaction)."),
    study_file: Optional[Path] = typer.Option(None, "--study", help="A study file (`hirlbench teach init` writes a template): texts, tasks, counterbalancing, practice, pace, limits, breaks, end code, learner, participant IDs. Replaces the study options above; --out overrides its folder."),
    max_live: int = typer.Option(4, "--max-live", min=1, max=64, help="Sessions running at once (each holds a pybullet scene, ~100 MB); a participant who would exceed it is asked to wait."),
) -> None:
    """Serve the browser teaching interface; record every session in --out as a schema v1 dataset.

    `hirlbench teach pilot` runs simulated participants through the same study first."""
    if ctx.invoked_subcommand is not None:
        return
    from hirlbench.errors import OutputFolderError
    from hirlbench.plugin.registry import UnknownNameError
    from hirlbench.teach.record import StudyFolderError
    from hirlbench.teach.study import Study
    from hirlbench.ui import registry

    reg = registry()
    if study_file is not None:
        source = ctx.get_parameter_source("out")  # typer's own click: compare by name
        explicit_out = source is not None and source.name != "DEFAULT"
        config = _config_from_file(reg, study_file, out if explicit_out else None, max_live, abandon_after)
    else:
        config = _config(reg, task, out, pace, time_limit, demo_budget, feedback_budget, learner, seed, participant,
                         abandon_after, credit, practice_moves, max_live, _practice_gap(practice_gap))
    from hirlbench.run.outdir import check_output_folder

    try:  # a file, a dangling link, a read-only place: one sentence before the server starts (as run, generate, tune)
        check_output_folder(config.out, force=True)
    except OutputFolderError as exc:
        fail(str(exc))
    loopback = _is_loopback(host)
    if token is not None and not (16 <= len(token) <= 200 and all(33 <= ord(c) < 127 for c in token)):
        fail("--token must be 16-200 printable ASCII characters (no spaces)")
    if not loopback and token is None:
        token = secrets.token_urlsafe(18)
    if ":" in host:
        fail(f"--host {host}: IPv6 addresses are not supported; use 127.0.0.1 or an IPv4 address")
    try:
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
        sock.listen(128)  # connections wait in the backlog from the moment the URL is printed
    except OSError as exc:
        fail(f"cannot listen on {host}:{port}: {exc.strerror or exc}")
    try:
        study = Study(config, reg, on_event=_progress)
    except (StudyFolderError, UnknownNameError, OutputFolderError) as exc:
        sock.close()
        fail(str(exc))
    serve(study, sock, host, token=token, loopback=loopback)


def _progress(text: str) -> None:
    """One line of the server console's progress."""
    import time as _time

    console.print(f"{_time.strftime('%H:%M:%S')} {text}", highlight=False, soft_wrap=True)
    console.file.flush()


def _practice_gap(text: str) -> tuple[float, float]:
    """``--practice-gap LOW,HIGH`` as two floats (one sentence and exit 2 if wrong)."""
    from hirlbench.teach.studyfile import PRACTICE_GAP_RULE, practice_gap_ok

    try:
        gap = tuple(float(v) for v in text.split(","))
    except ValueError:
        gap = None
    if not practice_gap_ok(gap):
        fail(f"--practice-gap must be {PRACTICE_GAP_RULE}, got {text!r}")
    return gap


def _config(reg, task, out, pace, time_limit, demo_budget, feedback_budget, learner, seed, participant,
            abandon_after, credit, practice_moves, max_live, practice_gap):
    """The StudyConfig of the command's options, each checked (one sentence and exit 2 if wrong)."""
    from hirlbench.teach.live import Refused
    from hirlbench.teach.study import BACKEND, StudyConfig, check_participant_id

    tasks = tuple(t.strip() for item in task for t in item.split(",") if t.strip()) or tuple(reg.default_tasks()[:1])
    if not tasks:
        fail("no task is registered; `hirlbench plugins` shows what loaded")
    for name in tasks:
        spec = reg.task(name)  # an unknown name raises with a suggestion
        if BACKEND not in spec.backends:
            fail(f"task {name!r} has no {BACKEND} backend, which the teaching page shows; it has: {', '.join(spec.backends)}")
    learner = reg.learner(learner).name if learner else reg.default_learner()  # an unknown name raises with a suggestion
    from hirlbench.teach.live import CREDIT_MODES

    if credit not in CREDIT_MODES:
        fail(f"--credit must be one of {', '.join(CREDIT_MODES)}, got {credit!r}")
    if not (math.isfinite(pace) and 0 < pace <= 60):
        fail(f"--pace must be a number of seconds in (0, 60], got {pace}")
    if time_limit is not None and not (math.isfinite(time_limit) and 0 < time_limit <= 24 * 3600):
        fail(f"--time-limit must be a number of seconds in (0, 86400], got {time_limit}")
    if not (math.isfinite(abandon_after) and 0 < abandon_after <= 24 * 3600):
        fail(f"--abandon-after must be a number of seconds in (0, 86400], got {abandon_after}")
    if participant is not None:
        try:
            check_participant_id(participant)
        except Refused as exc:
            fail(f"--participant {participant!r}: {exc}")
    return StudyConfig(
        tasks=tasks, out=out, pace_s=pace, time_limit_s=time_limit, demo_budget=demo_budget,
        feedback_budget=feedback_budget, learner=learner, seed=seed, participant=participant,
        abandon_s=abandon_after, credit=credit, practice_moves=practice_moves, max_live=max_live,
        practice_gap_s=practice_gap,
    )


def _config_from_file(reg, path: Path, out: Optional[Path], max_live: int, abandon_after: float):
    """The StudyConfig of a study file (checked field by field; one sentence and exit 2 if wrong)."""
    from dataclasses import replace

    from hirlbench.teach.studyfile import StudyFileError, load_study_file

    try:
        sf = load_study_file(path)
    except StudyFileError as exc:
        fail(str(exc))
    base = _config(reg, [",".join(sf.tasks)], out or sf.out, sf.pace_s, sf.time_limit_s, sf.demo_budget,
                   sf.feedback_budget, sf.learner, sf.seed, None, abandon_after, sf.credit, sf.practice_moves, max_live,
                   sf.practice_gap_s)
    return replace(base, counterbalance=sf.counterbalance, participant_ids=sf.participant_ids, ids=sf.ids,
                   break_s=sf.break_s, title=sf.title, consent_text=sf.consent_text,
                   instructions_text=sf.instructions_text, end_code=sf.end_code, end_link=sf.end_link)


def init(
    path: Path = typer.Argument(Path("study.toml"), help="Where to write the study file template."),
) -> None:
    """Write a commented study file template (consent and instructions, tasks, counterbalancing,
    practice, pace, limits, breaks, end code, learner, participant IDs) for `hirlbench teach --study`."""
    from hirlbench.teach.studyfile import TEMPLATE

    if path.exists():
        fail(f"{str(path)!r} already exists; choose another name or remove it")
    try:
        path.write_text(TEMPLATE, encoding="utf-8")
    except OSError as exc:
        fail(f"cannot write {str(path)!r}: {exc.strerror or exc}")
    console.print(f"wrote {path}: edit it, then `hirlbench teach pilot --study {path}` and `hirlbench teach --study {path}`",
                  highlight=False, soft_wrap=True)


def pilot(
    participants: int = typer.Option(3, "--participants", min=1, max=20, help="Simulated participants, run side by side."),
    task: List[str] = typer.Option([], "--task", help="Tasks, as for `hirlbench teach`."),
    out: Path = typer.Option(Path("hirlbench-pilot"), "--out", help="The pilot's study folder (a new one: it is recorded like a real study)."),
    pace: float = typer.Option(1.0, "--pace", help="Seconds between the robot's moves."),
    time_limit: Optional[float] = typer.Option(None, "--time-limit", help="Session time limit in simulated seconds."),
    credit: str = typer.Option("past", "--credit", help="'past' or 'next', as for `hirlbench teach`."),
    practice_moves: int = typer.Option(10, "--practice-moves", min=0, help="Moves of the practice block."),
    practice_gap: str = typer.Option("2.2,3.6", "--practice-gap", help="LOW,HIGH: practice moves come at uniform gaps in this range of seconds (unforeseeable, so a press measures a reaction)."),
    feedback_budget: int = typer.Option(75, "--feedback-budget", min=0, help="Feedback signals per session."),
    learner: Optional[str] = typer.Option(None, "--learner", help="The learning robot (default: the first registered)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the simulated participants (personas, presses) and the sessions."),
    as_json: bool = typer.Option(False, "--json", help="Print the report as one JSON object."),
    study_file: Optional[Path] = typer.Option(None, "--study", help="Pilot a study file (its tasks, pace, limits, texts); --out is still the pilot's folder."),
) -> None:
    """Simulated participants teach in the real page (headless Chromium), pressing after persona reaction
    delays: how often a press is credited to the move it judged, the fixed-delay bound, latencies and
    the recorded folder's validation."""
    import json

    from hirlbench.plugin.registry import UnknownNameError
    from hirlbench.teach.pilot import PilotError, describe, run_pilot
    from hirlbench.teach.record import StudyFolderError
    from hirlbench.teach.study import Study
    from hirlbench.ui import registry

    reg = registry()
    if study_file is not None:
        config = _config_from_file(reg, study_file, out, max(participants, 4), 300.0)
    else:
        config = _config(reg, task, out, pace, time_limit, 150, feedback_budget, learner, seed, None, 300.0, credit,
                         practice_moves, max(participants, 4), _practice_gap(practice_gap))
    from hirlbench.errors import OutputFolderError

    if out.exists() and any(out.iterdir()):
        fail(f"--out {str(out)!r} is not empty; the pilot records into a new folder")
    try:
        study = Study(config, reg)
    except (StudyFolderError, UnknownNameError, OutputFolderError) as exc:
        fail(str(exc))
    try:
        report = run_pilot(study, participants, seed=seed)
    except PilotError as exc:
        fail(str(exc))
    if as_json:
        print(json.dumps(report, indent=2, default=str))
    else:
        console.print(describe(report), highlight=False, soft_wrap=True)


def serve(study, sock: socket.socket, host: str, *, token: Optional[str], loopback: bool) -> None:
    """Run the app on the bound socket until interrupted; stop the sessions cleanly."""
    import uvicorn

    from hirlbench.teach.app import create_app

    status_token = secrets.token_urlsafe(12)
    app = create_app(study, token=token, loopback=loopback, status_token=status_token, host=host)
    port = sock.getsockname()[1]
    base = f"http://{'127.0.0.1' if host == '0.0.0.0' else host}:{port}/"
    url = base + (f"?token={quote(token, safe='')}" if token else "")
    status_url = f"{base}status?status={status_token}" + (f"&token={quote(token, safe='')}" if token else "")
    console.print(f"hirlbench teach: tasks {', '.join(study.config.tasks)}; recording to {study.recorder.path}",
                  highlight=False, soft_wrap=True)
    console.print(f"open {url}", highlight=False, soft_wrap=True)
    if not loopback:
        err_console.print(f"[yellow]note:[/] listening beyond loopback on {host}; only the link with the token opens the study",
                          highlight=False, soft_wrap=True)
    console.print(f"study status (for you, not participants): {status_url}", highlight=False, soft_wrap=True)
    console.file.flush()
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", access_log=False, lifespan="off"))

    def terminated(signum, frame):  # uvicorn re-raises SIGTERM after its shutdown: end like Ctrl-C
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, terminated)
    try:
        server.run(sockets=[sock])
    finally:
        study.stop()
        console.print(f"stopped; data in {study.recorder.path}", highlight=False)

