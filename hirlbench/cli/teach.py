"""`hirlbench teach`: serve the browser teaching interface and record a study."""

from __future__ import annotations

import ipaddress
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
) -> None:
    """Serve the browser teaching interface; record every session in --out as a schema v1 dataset."""
    from hirlbench.plugin.registry import UnknownNameError
    from hirlbench.teach.live import Refused
    from hirlbench.teach.record import StudyFolderError
    from hirlbench.teach.study import BACKEND, Study, StudyConfig, check_participant_id
    from hirlbench.ui import registry

    reg = registry()
    tasks = tuple(t.strip() for item in task for t in item.split(",") if t.strip()) or tuple(reg.default_tasks()[:1])
    if not tasks:
        fail("no task is registered; `hirlbench plugins` shows what loaded")
    for name in tasks:
        spec = reg.task(name)  # an unknown name raises with a suggestion
        if BACKEND not in spec.backends:
            fail(f"task {name!r} has no {BACKEND} backend, which the teaching page shows; it has: {', '.join(spec.backends)}")
    learner = reg.learner(learner).name if learner else reg.default_learner()  # an unknown name raises with a suggestion
    if not pace > 0:
        fail(f"--pace must be a positive number of seconds, got {pace}")
    if time_limit is not None and not time_limit > 0:
        fail(f"--time-limit must be a positive number of seconds, got {time_limit}")
    if not abandon_after > 0:
        fail(f"--abandon-after must be a positive number of seconds, got {abandon_after}")
    if participant is not None:
        try:
            check_participant_id(participant)
        except Refused as exc:
            fail(f"--participant {participant!r}: {exc}")
    from hirlbench.errors import OutputFolderError
    from hirlbench.run.outdir import check_output_folder

    try:  # a file, a dangling link, a read-only place: one sentence before the server starts (as run, generate, tune)
        check_output_folder(out, force=True)
    except OutputFolderError as exc:
        fail(str(exc))
    loopback = _is_loopback(host)
    if token is not None and len(token) < 16:
        fail("--token must be at least 16 characters")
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
    config = StudyConfig(
        tasks=tasks, out=out, pace_s=pace, time_limit_s=time_limit, demo_budget=demo_budget,
        feedback_budget=feedback_budget, learner=learner, seed=seed, participant=participant,
        abandon_s=abandon_after,
    )
    try:
        study = Study(config, reg)
    except (StudyFolderError, UnknownNameError) as exc:
        sock.close()
        fail(str(exc))
    serve(study, sock, host, token=token, loopback=loopback)


def serve(study, sock: socket.socket, host: str, *, token: Optional[str], loopback: bool) -> None:
    """Run the app on the bound socket until interrupted; stop the sessions cleanly."""
    import uvicorn

    from hirlbench.teach.app import create_app

    app = create_app(study, token=token, loopback=loopback)
    port = sock.getsockname()[1]
    url = f"http://{host}:{port}/" + (f"?token={token}" if token else "")
    console.print(f"hirlbench teach: tasks {', '.join(study.config.tasks)}; recording to {study.recorder.path}",
                  highlight=False, soft_wrap=True)
    console.print(f"open {url}", highlight=False, soft_wrap=True)
    if not loopback:
        err_console.print(f"[yellow]note:[/] listening beyond loopback on {host}; only the link with the token opens the study",
                          highlight=False, soft_wrap=True)
    console.file.flush()
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", access_log=False, lifespan="off"))
    try:
        server.run(sockets=[sock])
    finally:
        study.stop()
        console.print(f"stopped; data in {study.recorder.path}", highlight=False)

