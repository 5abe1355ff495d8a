"""`hirlbench teach pilot`: simulated participants run a study in the real page, in headless Chromium.

Before recruiting anyone, a lab can see how well presses are credited at its pace: the study is
served as `hirlbench teach` serves it (the same :class:`~hirlbench.teach.study.Study`, app and
page), and each simulated participant is a script inside its own browser page (``pilot.js``)
that consents, does the practice and teaches every task, pressing good/bad after reaction delays
drawn from the persona model (``hirlbench_teachers.persona``: a per-person median from
:func:`~hirlbench_teachers.persona.sample_persona`, log-normal within a person, shorter with
practice). Each press is logged with the move it judged; the report says where the page
credited it:

- ``credit_accuracy``: the share of presses credited to the move they judged (a refused press
  counts as wrong);
- ``fixed_delay_bound``: the best share one fixed delay per person could reach with these
  presses (:func:`~hirlbench.teach.credit.fixed_delay_bound`), the ceiling of any fixed rule;
- latency percentiles (press -> the page's confirmation; the interval between moves on screen);
- the recorded folder's validation (``hirlbench dataset validate``'s rules) and its summary.
"""

from __future__ import annotations

import math
import shutil
import socket
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from hirlbench.teach.credit import fixed_delay_bound

PILOT_JS = Path(__file__).with_name("pilot.js")
#: the share of moves a simulated participant judges when it is not already reacting to one
P_JUDGE = 0.35


class PilotError(Exception):
    """The pilot cannot run (no browser, no Playwright); one sentence."""


def _percentiles(values: list[float], qs=(10, 50, 90), digits: int = 3) -> dict[str, float] | None:
    if not values:
        return None
    arr = np.asarray(values, dtype=float)
    return {f"p{q}": round(float(np.percentile(arr, q)), digits) for q in qs}


def _chromium() -> str:
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        raise PilotError("the pilot needs headless Chromium: install it (Debian: apt-get install -y chromium)")
    return path


def run_pilot(study: Any, participants: int, seed: int = 0, timeout_s: float | None = None) -> dict[str, Any]:
    """Serve ``study`` on loopback and run ``participants`` simulated participants through it; the report."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        raise PilotError("the pilot needs Playwright for Python: pip install 'hirlbench[pilot]'") from None
    import uvicorn

    from hirlbench.teach.app import create_app
    from hirlbench_teachers.persona import DELAY_LOG_SD_WITHIN, DELAY_PRACTICE, sample_persona

    cfg = study.config
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.bind(("127.0.0.1", 0))
    sock.listen(128)
    port = sock.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(create_app(study), log_level="warning", access_log=False, lifespan="off"))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True, name="pilot-server")
    thread.start()
    url = f"http://127.0.0.1:{port}/"
    limit = float(cfg.time_limit_s or 600.0)
    budget = timeout_s if timeout_s is not None else 120.0 + len(cfg.tasks) * (limit * (cfg.pace_s + 1.0) + 60.0)
    people = []
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=_chromium(), headless=True,
                                         args=["--no-sandbox", "--disable-gpu"])
            pages = []
            for n in range(participants):
                persona = sample_persona(int(np.random.SeedSequence([seed, n]).generate_state(1)[0]))
                page = browser.new_context(viewport={"width": 1024, "height": 640}).new_page()
                page.set_default_timeout(180_000)  # a loaded machine serves slowly; the pilot's own budget still holds
                page.goto(url)
                page.evaluate(PILOT_JS.read_text(encoding="utf-8"), {
                    "seed": int(seed * 1000 + n), "median_s": persona.delay_median_s, "log_sd": DELAY_LOG_SD_WITHIN,
                    "practice": DELAY_PRACTICE, "time_limit": limit, "p_judge": P_JUDGE,
                })
                pid = f"pilot{n + 1:02d}"
                page.wait_for_selector("#consent:not([hidden])")
                if not page.input_value("#pid"):
                    page.fill("#pid", pid)
                page.check("#agree")
                page.click("#begin")
                pages.append(page)
                people.append({"participant_id": page.input_value("#pid"), "delay_median_s": round(persona.delay_median_s, 3)})
            deadline = time.monotonic() + budget
            finished = [False] * participants
            while not all(finished):
                if time.monotonic() > deadline:
                    raise PilotError(f"the pilot did not finish within {budget:.0f} s")
                for i, page in enumerate(pages):
                    if finished[i]:
                        continue
                    for button in ("#start-practice", "#start-task"):
                        if page.is_visible(button):
                            page.click(button)
                    if page.is_visible("#done") or page.is_visible("#stopped"):
                        finished[i] = True
                        people[i]["log"] = page.evaluate("window.__pilot.log")
                        people[i]["shown"] = page.evaluate("window.__pilot.shown")
                        people[i]["practice_delays"] = page.evaluate("window.__pilot.practice")
                        people[i]["delay_model"] = page.evaluate("S.state && S.state.delay_model")
                        people[i]["stopped"] = page.is_visible("#stopped")
                time.sleep(0.25)
            browser.close()
    finally:
        server.should_exit = True
        thread.join(10)
        study.stop()
    return _report(study, people)


def _report(study: Any, people: list[dict[str, Any]]) -> dict[str, Any]:
    from hirlbench.data.errors import DatasetError
    from hirlbench.data.summary import summarize
    from hirlbench.data.validate import load_dataset

    presses = right = refused = 0
    bounds, confirm_ms, intervals, delays = [], [], [], []
    per_person = []
    for p in people:
        shown = {s["version"]: s["at"] for s in p.get("shown", [])}
        order = sorted(shown)
        nxt = {v: shown[order[i + 1]] for i, v in enumerate(order[:-1])}
        intervals += [(shown[order[i + 1]] - shown[v]) / 1000 for i, v in enumerate(order[:-1])]
        log = [e for e in p.get("log", []) if "pressed_at" in e]
        ok = sum(1 for e in log if e["error"] is None and e["credited"] == e["judged"])
        bound = fixed_delay_bound([(e["pressed_at"] / 1000, e["shown_at"] / 1000,
                                    nxt[e["judged"]] / 1000 if e["judged"] in nxt else None) for e in log])
        presses += len(log)
        right += ok
        refused += sum(1 for e in log if e["error"] is not None)
        if bound is not None:
            bounds.append((bound, len(log)))
        confirm_ms += [e["confirmed_at"] - e["pressed_at"] for e in log]
        delays += [(e["pressed_at"] - e["shown_at"]) / 1000 for e in log]
        per_person.append({
            "participant_id": p["participant_id"], "persona_delay_median_s": p["delay_median_s"],
            "calibrated": p.get("delay_model"), "presses": len(log),
            "credit_accuracy": round(ok / len(log), 4) if log else None,
            "fixed_delay_bound": None if bound is None else round(bound, 4), "stopped": p.get("stopped"),
        })
    weighted_bound = sum(b * n for b, n in bounds) / sum(n for _, n in bounds) if bounds else None
    try:
        rows = load_dataset(study.recorder.path, known_tasks=study.registry.names("tasks"))
        validation: dict[str, Any] = {"valid": True, "rows": int(len(rows))}
        summary = summarize(rows)
        validation["sessions"] = summary.get("sessions")
        validation["reaction_delay_s"] = summary.get("reaction_delay_s")
    except DatasetError as exc:
        validation = {"valid": False, "error": str(exc)}
    cfg = study.config
    return {
        "credit": cfg.credit,
        "pace_s": cfg.pace_s,
        "tasks": list(cfg.tasks),
        "time_limit_s": cfg.time_limit_s,
        "participants": len(people),
        "presses": presses,
        "credit_accuracy": round(right / presses, 4) if presses else None,
        "refused": refused,
        "fixed_delay_bound": None if weighted_bound is None else round(weighted_bound, 4),
        "reaction_delay_s": _percentiles(delays),
        "press_to_confirmation_ms": _percentiles(confirm_ms, (50, 90, 99), 1),
        "frame_interval_s": _percentiles(intervals),
        "per_participant": per_person,
        "folder": str(cfg.out),
        "validation": validation,
    }


def describe(report: dict[str, Any]) -> str:
    """The report in two lines for the console."""
    acc, bound = report["credit_accuracy"], report["fixed_delay_bound"]
    fmt = lambda v: "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.2f}"  # noqa: E731
    lat = report["press_to_confirmation_ms"] or {}
    return (f"{report['participants']} simulated participants, {report['presses']} presses at pace {report['pace_s']} s "
            f"({report['credit']} credit): credit accuracy {fmt(acc)} (fixed-delay bound {fmt(bound)}), "
            f"{report['refused']} refused; press -> confirmation p50 {lat.get('p50', 'n/a')} ms\n"
            f"recording {report['folder']}: " + ("valid" if report["validation"]["valid"] else report["validation"]["error"]))
