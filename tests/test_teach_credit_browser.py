"""`hirlbench teach` in headless Chromium, the default "past" credit: practice -> a calibrated delay
model; a press credited to the move just made, confirmed on the page and recorded on that row.

Presses are scheduled inside the page (a `teach:shown` listener and a timer), so the delay from
frame shown to key press is the one set here plus the browser's timer slack, whatever the load.
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from playwright.sync_api import sync_playwright

from browser import launch
from hirlbench.data.validate import load_dataset

pytestmark = pytest.mark.browser

HIRLBENCH = [sys.executable, "-m", "hirlbench.cli"]

#: in-page presser: after each shown frame of the given phase, the key after `ms` milliseconds
PRESSER = """([phase, key, ms, limit]) => {
  window.__presses = window.__presses || [];
  let n = 0;
  document.addEventListener("teach:shown", (ev) => {
    const d = ev.detail;
    if (d.phase !== phase || !d.frame.move || d.frame.move.session_step === null || n >= limit) return;
    if (phase === "running" && d.frame.move.label !== "none") return;
    n += 1;
    setTimeout(() => {
      window.__presses.push({ version: d.version, move: d.frame.move, shown: d.at });
      document.dispatchEvent(new KeyboardEvent("keydown", { key, bubbles: true }));
    }, ms);
  });
}"""


def _start(out: Path, *extra: str) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen([*HIRLBENCH, "teach", "--task", "reach", "--port", "0", "--out", str(out), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        m = re.search(r"open (http://\S+)", line)
        if m:
            return proc, m.group(1)
    proc.kill()
    pytest.fail("hirlbench teach did not print its URL:\n" + "".join(lines))


def _stop(proc: subprocess.Popen) -> None:
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(30)
    except subprocess.TimeoutExpired:
        proc.kill()


def _consent(page, pid: str) -> None:
    page.wait_for_selector("#consent:not([hidden])")
    page.fill("#pid", pid)
    page.check("#agree")
    page.click("#begin")


def test_the_practice_calibrates_the_reaction_delay(tmp_path):
    out = tmp_path / "study"
    proc, url = _start(out, "--pace", "1.0", "--time-limit", "10", "--practice-moves", "5", "--practice-gap", "1.2,1.6")
    try:
        with sync_playwright() as p:
            browser = launch(p)
            page = browser.new_context(viewport={"width": 1024, "height": 640}).new_page()
            page.goto(url)
            _consent(page, "p01")
            page.wait_for_selector("#start-practice", state="visible")
            assert "as soon as you see the arm move" in page.inner_text("#practice-intro")
            page.evaluate(PRESSER, ["practice", " ", 450, 100])
            page.click("#start-practice")
            page.wait_for_selector("#start-task", state="visible", timeout=90_000)
            model = page.evaluate("S.state.delay_model")
            text = page.inner_text("#calibration")
            browser.close()
    finally:
        _stop(proc)
    assert model["source"] == "practice" and model["n"] == 5
    assert 0.45 <= model["median_s"] < 2.0  # 450 ms plus the browser's own slack
    assert f"about {model['median_s']:.2f} s (5 presses)" in text
    log = [json.loads(line) for line in (out / "sessions.jsonl").read_text().splitlines()]
    (practice,) = [e for e in log if e["event"] == "practice"]
    assert practice["delay_model"] == model and len(practice["delays_s"]) == 5
    assert all(d >= 0.45 for d in practice["delays_s"])


def test_a_press_is_credited_to_the_move_just_made_and_the_page_says_which(tmp_path):
    out = tmp_path / "study"
    proc, url = _start(out, "--pace", "2.0", "--time-limit", "6", "--practice-moves", "5", "--practice-gap", "1.2,1.6",
                       "--seed", "3")
    try:
        with sync_playwright() as p:
            browser = launch(p)
            page = browser.new_context(viewport={"width": 1024, "height": 640}).new_page()
            page.goto(url)
            _consent(page, "p01")
            page.wait_for_selector("#start-practice", state="visible")
            page.evaluate(PRESSER, ["practice", " ", 250, 100])  # quick practice presses: a short delay model
            page.click("#start-practice")
            page.wait_for_selector("#start-task", state="visible", timeout=90_000)
            model = page.evaluate("S.state.delay_model")
            page.evaluate("window.__presses = []")
            page.evaluate(PRESSER, ["running", "g", 900, 2])  # then two presses, each 0.9 s after a move is shown
            page.click("#start-task")
            page.wait_for_function("window.__presses && window.__presses.length >= 2 && S.lastCredit "
                                   "&& S.state.last_answer && S.state.last_answer.n >= 2", timeout=90_000)
            presses = page.evaluate("window.__presses")
            last = page.evaluate("S.lastCredit")
            answer = page.evaluate("S.state.last_answer")
            note = page.inner_text("#note")
            legend = page.inner_text(".legend")
            page.screenshot(path=str(tmp_path / "teach-past.png"))
            page.wait_for_selector("#done", state="visible", timeout=90_000)
            browser.close()
    finally:
        _stop(proc)
    assert model["source"] == "practice" and model["median_s"] < 0.9
    judged = presses[-1]
    # the press went to the move on screen when it was pressed: the move just made
    assert last["frame"] == judged["version"] and answer["session_step"] == judged["move"]["session_step"]
    assert f"move {judged['move']['step']} of attempt {judged['move']['episode']}" in note
    assert "the robot's last move" in legend
    rows = load_dataset(out / "sessions.csv")
    fb = rows[rows["label"] == "feedback"]
    got = sorted((int(r.episode), int(r.step), int(r.action), int(r.feedback_value)) for r in fb.itertuples())
    want = sorted((p["move"]["episode"], p["move"]["step"], p["move"]["action"], 1) for p in presses)
    assert got == want
    assert (fb["reaction_delay_s"] >= 0.9).all()  # frame shown -> key press, measured in the browser
    check = subprocess.run([*HIRLBENCH, "dataset", "validate", str(out)], capture_output=True, text=True)
    assert check.returncode == 0, check.stderr


def test_the_pilot_reports_credit_accuracy_the_bound_latencies_and_a_valid_folder(tmp_path):
    out = tmp_path / "pilot"
    r = subprocess.run([*HIRLBENCH, "teach", "pilot", "--participants", "2", "--task", "reach", "--time-limit", "10",
                        "--pace", "0.8", "--practice-moves", "5", "--practice-gap", "1.5,2", "--seed", "2", "--out", str(out), "--json"],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert report["participants"] == 2 and report["presses"] > 0 and report["credit"] == "past"
    assert 0.0 <= report["credit_accuracy"] <= 1.0 and 0.0 < report["fixed_delay_bound"] <= 1.0
    assert set(report["press_to_confirmation_ms"]) == {"p50", "p90", "p99"}
    assert report["validation"]["valid"] and report["validation"]["rows"] == 20
    assert all(p["calibrated"]["n"] >= 1 for p in report["per_participant"])
    rows = load_dataset(out / "sessions.csv")
    assert set(rows["participant_id"]) == {"pilot01", "pilot02"}
    assert (rows["label"] == "feedback").sum() == sum(
        1 for line in (out / "sessions.jsonl").read_text().splitlines()
        for _ in range(json.loads(line).get("judgements_credited", 0)))
    again = subprocess.run([*HIRLBENCH, "teach", "pilot", "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert again.returncode == 2 and "not empty" in again.stderr
