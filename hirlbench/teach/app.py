"""The web layer of `hirlbench teach`: a Starlette app over a :class:`~hirlbench.teach.study.Study`.

Every request is checked before it touches a session: the study token (when the server is
exposed beyond loopback), the ``Host`` header (loopback names only on loopback, against DNS
rebinding), JSON bodies (content type, size, shape, known fields and values), the tab that owns
the run, and the session's own rules (:meth:`Live.submit`). A refused request is answered 4xx
with ``{"error": "<one sentence>"}`` and records nothing. The page is static HTML/JS/CSS from
``static/``; it loads nothing from anywhere else.
"""

from __future__ import annotations

import html
import json
import secrets
from pathlib import Path
from typing import Any, Callable

from starlette.applications import Starlette
from starlette.exceptions import HTTPException
from starlette.middleware import Middleware
from starlette.middleware.trustedhost import TrustedHostMiddleware
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles
from starlette.types import ASGIApp, Receive, Scope, Send

from hirlbench.teach.live import HOLD_STEPS, KINDS, Refused
from hirlbench.teach.study import Study
from hirlbench.teach.view import ACTION_NAMES

STATIC = Path(__file__).parent / "static"
MAX_BODY = 4096
TOKEN_COOKIE = "hirlbench_study"
TAB_HEADER = "x-tab-key"
NO_STORE = {"Cache-Control": "no-store"}
LOOPBACK_NAMES = ["127.0.0.1", "localhost"]


def same_secret(given: str, expected: str) -> bool:
    """Constant-time comparison of a client's secret with ours, whatever characters it holds."""
    return secrets.compare_digest(given.encode("utf-8", "surrogateescape"), expected.encode("utf-8"))


class TokenGate:
    """ASGI middleware: every request needs the study token (query, header or cookie)."""

    def __init__(self, app: ASGIApp, token: str) -> None:
        self.app = app
        self.token = token

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        request = Request(scope)
        given = request.query_params.get("token") or request.headers.get("x-study-token") \
            or request.cookies.get(TOKEN_COOKIE)
        if not given or not same_secret(given, self.token):
            response = JSONResponse(
                {"error": "this study needs its access token: open the full link printed by hirlbench teach"},
                status_code=403,
            )
            await response(scope, receive, send)
            return
        if request.query_params.get("token"):  # the link's token: keep it for the page's own requests

            async def send_with_cookie(message: dict) -> None:
                if message["type"] == "http.response.start":
                    cookie = f"{TOKEN_COOKIE}={self.token}; Path=/; HttpOnly; SameSite=Strict"
                    message.setdefault("headers", []).append((b"set-cookie", cookie.encode()))
                await send(message)

            await self.app(scope, receive, send_with_cookie)
            return
        await self.app(scope, receive, send)


async def _body(request: Request, allowed: tuple[str, ...]) -> dict[str, Any]:
    ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if ctype != "application/json":
        raise Refused(415, "send the request body as JSON (Content-Type: application/json)")
    too_big = Refused(413, f"the request body is larger than {MAX_BODY} bytes")
    length = request.headers.get("content-length", "")
    if length.strip().isdigit() and int(length) > MAX_BODY:
        raise too_big  # refused before a byte of it is read
    raw = bytearray()
    async for chunk in request.stream():  # counted as it arrives: a long body is never held whole
        raw += chunk
        if len(raw) > MAX_BODY:
            raise too_big
    try:
        data = json.loads(bytes(raw))
    except (ValueError, UnicodeDecodeError, RecursionError):
        raise Refused(400, "the request body is not valid JSON (or is nested too deeply)") from None
    if not isinstance(data, dict):
        raise Refused(400, "the request body must be a JSON object")
    unknown = sorted(set(data) - set(allowed))
    if unknown:
        raise Refused(400, f"unknown field {unknown[0]!r}; expected: {', '.join(allowed)}")
    return data


def _int(data: dict[str, Any], name: str) -> int:
    v = data.get(name)
    if isinstance(v, bool) or not isinstance(v, int):
        raise Refused(422, f"{name!r} must be an integer")
    return v


def create_app(study: Study, *, token: str | None = None, loopback: bool = True,
               status_token: str | None = None, host: str | None = None) -> Starlette:
    """The ASGI app serving ``study``; ``token`` (required when not on loopback) gates every request.

    ``/status`` (who is where) needs ``status_token`` (``?token=`` or the ``X-Status-Token``
    header) — the study lead's, not the participants' link; without one it answers 404.
    """
    if not loopback and not token:
        raise ValueError("a study served beyond loopback needs a token")

    async def status(request: Request) -> Response:
        given = request.query_params.get("status") or request.headers.get("x-status-token") or ""
        if not status_token:
            raise Refused(404, "this server has no status page")
        if not same_secret(given, status_token):
            raise Refused(403, "the status page needs the status link printed by hirlbench teach")
        rows = study.status()
        if "application/json" in request.headers.get("accept", "") or request.query_params.get("format") == "json":
            return JSONResponse({"participants": rows, "folder": str(study.config.out)}, headers=NO_STORE)
        cells = "".join(
            "<tr>" + "".join(f"<td>{html.escape(str(v))}</td>" for v in (
                r["participant_id"], r["phase"], f"{r['tasks_done']}/{r['tasks']}", r["task"] or "",
                "" if r["session_time_s"] is None else f"{r['session_time_s']:.0f} s", r["feedback_left"],
                r["demo_left"], "yes" if r["paused"] else "", r["seen_s_ago"], r["delay_model"].get("median_s"),
                r["stop_reason"] or "")) + "</tr>" for r in rows)
        page = ("<!doctype html><meta charset=utf-8><meta http-equiv=refresh content=5><title>study status</title>"
                "<style>body{font-family:system-ui,sans-serif}td,th{border:1px solid #ccc;padding:3px 8px}"
                "table{border-collapse:collapse}</style>"
                f"<h1>Study status</h1><p>{html.escape(str(study.config.out))} · refreshes every 5 s</p>"
                "<table><tr><th>participant</th><th>phase</th><th>tasks done</th><th>task</th><th>session time</th>"
                "<th>judgements left</th><th>demo moves left</th><th>paused</th><th>seen (s ago)</th>"
                f"<th>reaction delay (s)</th><th>stopped</th></tr>{cells}</table>")
        return Response(page, media_type="text/html", headers=NO_STORE)

    def run_of(request: Request):
        run = study.run(request.path_params["run_id"])
        with run.live.cond:
            run.live.seen(request.headers.get(TAB_HEADER))
        return run

    async def index(request: Request) -> Response:
        return FileResponse(STATIC / "index.html", headers=NO_STORE)

    async def study_info(request: Request) -> Response:
        cfg = study.config
        tasks = [{"name": name, "description": study.registry.task(name).description,
                  "instructions": study.instructions(name)} for name in cfg.tasks]
        return JSONResponse({
            "tasks": tasks,
            "pace_s": cfg.pace_s,
            "time_limit_s": cfg.time_limit_s,
            "demo_budget": cfg.demo_budget,
            "feedback_budget": cfg.feedback_budget,
            "participant": cfg.participant,
            "actions": list(ACTION_NAMES),
            "credit": cfg.credit,
            "practice_moves": cfg.practice_moves,
            "title": cfg.title,
            "consent_text": cfg.consent_text,
            "instructions_text": cfg.instructions_text,
            "participant_ids": cfg.participant_ids,
            "break_s": cfg.break_s,
            "hold_steps": HOLD_STEPS,
        }, headers=NO_STORE)

    async def new_run(request: Request) -> Response:
        data = await _body(request, ("participant_id", "consent"))
        live = study.new_run(data.get("participant_id"), data.get("consent"))
        return JSONResponse({"run_id": live.run_id, "tab_key": live.tab_key, "participant_id": live.participant_id},
                            status_code=201, headers=NO_STORE)

    async def claim(request: Request) -> Response:
        run = study.run(request.path_params["run_id"])
        with run.live.cond:
            key = run.live.claim()
        return JSONResponse({"run_id": run.live.run_id, "tab_key": key}, headers=NO_STORE)

    async def state(request: Request) -> Response:
        run = run_of(request)
        with run.live.cond:
            body = run.live.state()
            if body["phase"] == "between" and study.config.break_s and run.live.sessions:
                import time as _time

                body["break_left_s"] = max(0.0, round(study.config.break_s - (_time.monotonic() - run.live.ended_at), 1))
        if body["phase"] == "finished":  # the end-of-study code only once every task is done
            body["end"] = {"code": study.config.end_code, "link": study.config.end_link}
        return JSONResponse(body, headers=NO_STORE)

    async def resume(request: Request) -> Response:
        data = await _body(request, ("participant_id",))
        live = study.resume(data.get("participant_id"))
        return JSONResponse({"run_id": live.run_id, "tab_key": live.tab_key, "participant_id": live.participant_id},
                            headers=NO_STORE)

    async def frame(request: Request) -> Response:
        run = run_of(request)
        with run.live.cond:
            image, version = run.live.image, run.live.version
        if not image:
            raise Refused(404, "no camera image yet")
        return Response(image, media_type="image/png", headers={**NO_STORE, "X-Frame-Version": str(version)})

    def begins(what: Callable[[Any], None]) -> Callable[[Request], Any]:
        """A POST that starts something for the run (its next session, or the practice round)."""

        async def handler(request: Request) -> Response:
            run = run_of(request)
            await _body(request, ())
            with run.live.cond:
                what(run)
                body = run.live.state()
            return JSONResponse(body, headers=NO_STORE)

        return handler

    start, practice = begins(study.start_next), begins(study.start_practice)

    async def visibility(request: Request) -> Response:
        run = run_of(request)
        data = await _body(request, ("hidden",))
        hidden = data.get("hidden")
        if not isinstance(hidden, bool):
            raise Refused(422, "'hidden' must be true or false")
        with run.live.cond:
            run.live.hidden = hidden
            run.live.cond.notify_all()
        return JSONResponse({"hidden": hidden}, headers=NO_STORE)

    async def answer(request: Request) -> Response:
        run = run_of(request)
        data = await _body(request, ("kind", "value", "action", "frame", "delay_s"))
        kind = data.get("kind")
        if not isinstance(kind, str) or kind not in KINDS:
            raise Refused(400, f"unknown answer {kind!r}; expected one of {', '.join(KINDS)}")
        frame_id = _int(data, "frame")
        delay_s = data.get("delay_s")
        if delay_s is not None and (isinstance(delay_s, bool) or not isinstance(delay_s, (int, float))):
            raise Refused(422, "'delay_s' must be a number of seconds")
        value: int | None = None
        if kind == "feedback":
            if "action" in data:
                raise Refused(400, "feedback takes a 'value', not an 'action'")
            value = data.get("value")
            if isinstance(value, bool) or value not in (1, -1):
                raise Refused(422, "feedback 'value' must be 1 (good) or -1 (bad)")
        elif kind == "move":
            if "value" in data:
                raise Refused(400, "a move takes an 'action', not a 'value'")
            value = data.get("action")
            if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < len(ACTION_NAMES):
                raise Refused(
                    422, f"unknown move {value!r}; 'action' must be 0-5 ({', '.join(ACTION_NAMES)})"
                )
        elif "value" in data or "action" in data:
            raise Refused(400, f"{kind!r} takes no 'value' or 'action'")
        with run.live.cond:
            run.live.submit(kind, value, frame_id, None if delay_s is None else float(delay_s))
        return JSONResponse({"accepted": kind, "frame": frame_id}, status_code=202, headers=NO_STORE)

    async def refused(request: Request, exc: Exception) -> Response:
        assert isinstance(exc, Refused)
        return JSONResponse({"error": str(exc)}, status_code=exc.status, headers=NO_STORE)

    async def http_error(request: Request, exc: Exception) -> Response:
        assert isinstance(exc, HTTPException)
        return JSONResponse({"error": exc.detail}, status_code=exc.status_code, headers=NO_STORE)

    routes = [
        Route("/", index),
        Route("/status", status),
        Route("/api/study", study_info),
        Route("/api/runs", new_run, methods=["POST"]),
        Route("/api/resume", resume, methods=["POST"]),
        Route("/api/runs/{run_id}/claim", claim, methods=["POST"]),
        Route("/api/runs/{run_id}/state", state),
        Route("/api/runs/{run_id}/frame", frame),
        Route("/api/runs/{run_id}/start", start, methods=["POST"]),
        Route("/api/runs/{run_id}/practice", practice, methods=["POST"]),
        Route("/api/runs/{run_id}/visibility", visibility, methods=["POST"]),
        Route("/api/runs/{run_id}/input", answer, methods=["POST"]),
        Mount("/static", app=StaticFiles(directory=STATIC), name="static"),
    ]
    names = LOOPBACK_NAMES + ([host] if host and host not in LOOPBACK_NAMES else [])  # e.g. --host 127.0.0.2
    middleware = [Middleware(TrustedHostMiddleware, allowed_hosts=names if loopback else ["*"])]
    if token:
        middleware.append(Middleware(TokenGate, token=token))
    return Starlette(
        routes=routes,
        middleware=middleware,
        exception_handlers={Refused: refused, HTTPException: http_error},
    )
