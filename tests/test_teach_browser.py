"""`hirlbench teach` in headless Chromium: one short session, then the recording is checked.

The server runs as the real command (`hirlbench teach --port 0 ...`); the browser gives two
judgements, one two-move demonstration, tries requests the rules forbid, opens a second tab, and
waits for the end page. The recorded folder must pass `hirlbench dataset validate` and hold the
clicked feedback and the demonstrated moves on the rows they were given on, and nothing else.
Set HIRLBENCH_TEACH_SCREENSHOTS=DIR to keep the page's screenshots (docs/img/ holds them).
"""

from __future__ import annotations

import json
import os
import re
import shutil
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


def _start(out: Path, *extra: str) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen(
        [*HIRLBENCH, "teach", "--task", "reach", "--port", "0", "--out", str(out), *extra],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    deadline = time.monotonic() + 60
    lines = []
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


def _answer(page, act, timeout: float = 1.5) -> dict | None:
    """Do ``act`` (a click or key); the answer the server took from it, as the page was told
    (kind, value, episode, step, action), or None when it was refused as too late or never
    sent (the page ignores a key pressed in the instant between two frames)."""
    before = page.evaluate("S.state.last_answer && S.state.last_answer.n") or 0
    act()
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        last = page.evaluate("S.state.last_answer")
        if last and last["n"] > before:
            return last
        if "too late" in page.inner_text("#error"):
            return None
        time.sleep(0.02)
    return None


def _post(page, path: str, body: str, tab_key: str | None) -> tuple[int, dict]:
    headers = {"Content-Type": "application/json"}
    if tab_key:
        headers["X-Tab-Key"] = tab_key
    r = page.request.post(path, data=body, headers=headers)
    return r.status, r.json()


def test_a_short_session_in_chromium_records_the_clicks_on_the_right_rows(tmp_path):
    out = tmp_path / "study"
    proc, url = _start(out, "--pace", "0.6", "--time-limit", "20", "--feedback-budget", "2", "--seed", "5",
                       "--credit", "next", "--practice-moves", "0")
    feedback: list[tuple[int, int, int, str]] = []  # (episode, step, value, move shown)
    moves: list[tuple[int, int, int]] = []  # (episode, step, action)
    try:
        with sync_playwright() as p:
            browser = launch(p)
            context = browser.new_context(viewport={"width": 1000, "height": 640})
            page = context.new_page()
            page.goto(url)
            # consent page
            page.fill("#pid", "p01")
            page.click("#begin")  # without consent: refused by the page
            assert "consent" in page.inner_text("#error")
            page.check("#agree")
            page.click("#begin")
            page.wait_for_selector("#start-task", state="visible")
            assert "Task 1 of 1: reach" in page.inner_text("#intro-title")
            page.click("#start-task")
            page.wait_for_selector("#good:enabled", timeout=30_000)

            # two judgements: a click on Good, the key B for bad
            for value, act in ((1, lambda: page.click("#good")), (-1, lambda: page.keyboard.press("b"))):
                for _ in range(10):
                    page.wait_for_selector("#good:enabled")
                    got = _answer(page, act)
                    if got:
                        assert got["kind"] == "feedback" and got["value"] == value
                        assert page.inner_text("#note") == \
                            f"Recorded: {'good' if value > 0 else 'bad'} (attempt {got['episode']}, move {got['step']})."
                        feedback.append((got["episode"], got["step"], value, got["action"]))
                        break
            assert len(feedback) == 2
            page.wait_for_function("document.getElementById('fb-left').textContent.startsWith('0 of 2')")
            page.wait_for_selector("#takeover:enabled")
            assert page.is_disabled("#good") and page.is_disabled("#bad")  # budget spent
            page.screenshot(path=str(tmp_path / "teach-watch.png"))

            run_id = page.evaluate("S.runId")
            tab_key = page.evaluate("S.tabKey")
            frame = page.evaluate("S.state.version")
            base = url.rstrip("/")
            # requests the rules forbid: 4xx, nothing recorded
            assert _post(page, f"{base}/api/runs/{run_id}/input", json.dumps({"kind": "feedback", "value": 1, "frame": frame}), tab_key)[0] in (409,)
            assert _post(page, f"{base}/api/runs/{run_id}/input", json.dumps({"kind": "dance", "frame": frame}), tab_key)[0] == 400
            assert _post(page, f"{base}/api/runs/{run_id}/input", '{"kind": "move", "frame": ', tab_key)[0] == 400
            assert _post(page, f"{base}/api/runs/{run_id}/input", json.dumps({"kind": "move", "action": 9, "frame": frame}), tab_key)[0] == 422
            assert _post(page, f"{base}/api/runs/{run_id}/input", json.dumps({"kind": "takeover", "frame": frame}), "not-this-tab")[0] == 409
            # a second tab on the same session is turned away
            second = context.new_page()
            second.goto(f"{base}/?run={run_id}")
            second.wait_for_function("document.getElementById('error').textContent.includes('another tab')")
            second.close()

            # one demonstration: T, two moves (D = +x, W = up), H
            for _ in range(10):
                page.wait_for_selector("#takeover:enabled")
                page.keyboard.press("t")
                try:
                    page.wait_for_selector("#takeover-controls", state="visible", timeout=3000)
                    break
                except Exception:
                    continue
            page.screenshot(path=str(tmp_path / "teach-takeover.png"))
            for key, action in (("d", 0), ("w", 4)):
                page.wait_for_selector(".moves button:enabled")
                got = _answer(page, lambda: page.keyboard.press(key), timeout=15)
                assert got and got["kind"] == "move" and got["action"] == action
                moves.append((got["episode"], got["step"], action))
            page.wait_for_selector("#handback:enabled")
            page.keyboard.press("h")
            page.wait_for_selector("#watch-controls", state="visible")

            # the session runs out of time; the end page sums it up
            page.wait_for_selector("#done", state="visible", timeout=60_000)
            summary = page.inner_text("#final-summary")
            browser.close()
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
    shots = os.environ.get("HIRLBENCH_TEACH_SCREENSHOTS")
    if shots:
        for name in ("teach-watch.png", "teach-takeover.png"):
            shutil.copyfile(tmp_path / name, Path(shots) / name)

    # the folder is a dataset the commands accept as it is
    check = subprocess.run([*HIRLBENCH, "dataset", "validate", str(out)], capture_output=True, text=True)
    assert check.returncode == 0, check.stderr
    info = json.loads(subprocess.run([*HIRLBENCH, "dataset", "info", str(out), "--json"],
                                     capture_output=True, text=True, check=True).stdout)
    rows = load_dataset(out / "sessions.csv")
    assert info["rows"] == len(rows) == 20 and info["participants"] == 1
    assert set(rows["participant_id"]) == {"p01"} and rows["session_id"].nunique() == 1
    at = {(int(r.episode), int(r.step)): r for r in rows.itertuples()}
    fb_rows = rows[rows["label"] == "feedback"]
    assert sorted((int(r.episode), int(r.step), int(r.feedback_value)) for r in fb_rows.itertuples()) == \
        sorted((e, s, v) for e, s, v, _ in feedback)
    for e, s, v, shown in feedback:  # the judged move is the one the page showed, and it ran
        assert int(at[(e, s)].action) == shown
    delays = rows["reaction_delay_s"]
    assert (delays[rows["label"] == "feedback"] > 0).all() and delays[rows["label"] != "feedback"].isna().all()
    assert info["reaction_delay_s"]["n"] == 2
    demo_rows = rows[rows["label"] == "demonstration"]
    assert [(int(r.episode), int(r.step), int(r.action)) for r in demo_rows.itertuples()] == moves
    assert demo_rows["demo_id"].nunique() == 1  # one take-over = one demonstration
    assert moves[1][1] == moves[0][1] + 1  # consecutive steps
    assert (rows["label"] == "none").sum() == 20 - 4
    # the end page shows the outcome and the interventions: 2 judgements + 1 demonstration
    assert "time ran out" in summary or "reached the target" in summary
    assert "2 (1 good)" in summary and "1 (2 moves)" in summary
    log = [json.loads(line) for line in (out / "sessions.jsonl").read_text().splitlines()]
    ended = [e for e in log if e["event"] == "session_ended"]
    assert len(ended) == 1 and ended[0]["valid"] is True and ended[0]["ended"] == "finished"
