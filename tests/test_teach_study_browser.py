"""A study file in headless Chromium: its consent text shown, a counterbalanced task order for two
participants with server-issued IDs, and a participant who closes the tab coming back by ID."""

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

pytestmark = pytest.mark.browser

HIRLBENCH = [sys.executable, "-m", "hirlbench.cli"]

STUDY = '''
[study]
title = "Robot teaching study B"
out = "data"
pace_s = 0.5
time_limit_s = 40
practice_moves = 0
participant_ids = "server"
end_code = "C0DE-42"
seed = 4

[tasks]
names = ["reach", "reach_obstacle", "sequential"]
counterbalance = "latin"

[consent]
text = """
This consent text comes from the study file of the Example Lab.

Contact: lab@example.org. Withdraw any time.
"""
'''


def _start(study: Path, *extra: str) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen([*HIRLBENCH, "teach", "--study", str(study), "--port", "0", *extra],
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


def test_a_study_files_consent_text_is_shown(tmp_path):
    (tmp_path / "study.toml").write_text(STUDY)
    proc, url = _start(tmp_path / "study.toml")
    try:
        with sync_playwright() as p:
            browser = launch(p)
            page = browser.new_context(viewport={"width": 1024, "height": 640}).new_page()
            page.goto(url)
            page.wait_for_selector("#consent:not([hidden])")
            paragraphs = page.eval_on_selector_all("#consent-text p", "ps => ps.map(p => p.textContent)")
            title = page.inner_text("#title")
            browser.close()
    finally:
        _stop(proc)
    assert paragraphs == ["This consent text comes from the study file of the Example Lab.",
                          "Contact: lab@example.org. Withdraw any time."]
    assert title == "Robot teaching study B"


def test_the_study_files_consent_text_and_a_counterbalanced_order_for_two_participants(tmp_path):
    (tmp_path / "study.toml").write_text(STUDY)
    proc, url = _start(tmp_path / "study.toml")
    titles, pids = [], []
    try:
        with sync_playwright() as p:
            browser = launch(p)
            for n in range(2):
                page = browser.new_context(viewport={"width": 1024, "height": 640}).new_page()
                page.goto(url)
                page.wait_for_selector("#consent:not([hidden])")
                consent = page.inner_text("#consent")
                assert "comes from the study file of the Example Lab" in consent and "lab@example.org" in consent
                assert "In this study you help" not in consent  # the built-in text is replaced
                assert page.inner_text("#title") == "Robot teaching study B"
                assert page.is_hidden("#pid") and "gives you a participant ID" in page.inner_text("#pid-issued")
                if n == 0:
                    page.screenshot(path=str(tmp_path / "teach-consent.png"))
                page.check("#agree")
                page.click("#begin")
                page.wait_for_selector("#start-task", state="visible")
                titles.append(page.inner_text("#intro-title"))
                pids.append(page.evaluate("S.pid"))
                assert f"Your participant ID: {pids[-1]}" in page.inner_text("#intro")
            browser.close()
    finally:
        _stop(proc)
    shots = os.environ.get("HIRLBENCH_TEACH_SCREENSHOTS")
    if shots:
        shutil.copyfile(tmp_path / "teach-consent.png", Path(shots) / "teach-consent.png")
    assert pids == ["P001", "P002"]
    # the balanced Latin square of three tasks: participant 1 starts with reach, participant 2 with reach_obstacle
    assert titles == ["Task 1 of 3: reach", "Task 1 of 3: reach_obstacle"]
    log = [json.loads(line) for line in (tmp_path / "data" / "sessions.jsonl").read_text().splitlines()]
    orders = [e["order"] for e in log if e["event"] == "participant_joined"]
    assert orders == [["reach", "reach_obstacle", "sequential"], ["reach_obstacle", "sequential", "reach"]]


def test_a_participant_who_closes_the_tab_comes_back_by_id(tmp_path):
    (tmp_path / "study.toml").write_text(STUDY)
    proc, url = _start(tmp_path / "study.toml")
    try:
        with sync_playwright() as p:
            browser = launch(p)
            context = browser.new_context(viewport={"width": 1024, "height": 640})
            page = context.new_page()
            page.goto(url)
            page.wait_for_selector("#consent:not([hidden])")
            page.check("#agree")
            page.click("#begin")
            page.wait_for_selector("#start-task", state="visible")
            pid = page.evaluate("S.pid")
            page.click("#start-task")
            page.wait_for_function("S.state && S.state.version >= 3", timeout=60_000)
            version = page.evaluate("S.state.version")
            page.close()  # the tab is gone: the session pauses
            page = context.new_page()
            page.goto(url)  # a fresh page, no ?run= link: only the ID
            page.wait_for_selector("#consent:not([hidden])")
            page.fill("#resume-id", pid)
            page.click("#resume")
            page.wait_for_selector("#teach:not([hidden])", timeout=60_000)
            assert page.evaluate("S.pid") == pid
            page.wait_for_function(f"S.state.version > {version + 2}", timeout=60_000)  # the same session goes on
            assert page.evaluate("S.state.task_index") == 0 and page.evaluate("S.state.sessions.length") == 0
            # another ID is refused in one sentence
            other = context.new_page()
            other.goto(url)
            other.wait_for_selector("#consent:not([hidden])")
            other.fill("#resume-id", "P999")
            other.click("#resume")
            other.wait_for_function("document.getElementById('error').textContent.includes('no participant')")
            browser.close()
    finally:
        _stop(proc)
    log = [json.loads(line) for line in (tmp_path / "data" / "sessions.jsonl").read_text().splitlines()]
    assert [e["participant_id"] for e in log if e["event"] == "participant_resumed"] == [pid]
    assert not [e for e in log if e["event"] == "session_ended" and e.get("reason", "").startswith("the participant's page")]
