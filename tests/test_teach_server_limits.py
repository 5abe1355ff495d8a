"""`hirlbench teach` as a server: its limits (issue 25 item 5) and the study folder's integrity.

A 100 MB body is refused while it streams in (the server's memory barely moves); odd bytes in
secrets and deeply nested JSON are 4xx, never 500; --token and infinite paces are refused at
start; SIGTERM ends sessions as Ctrl-C does (logged as stopped, counted apart from Time); the
printed links work for a token with URL characters and for any loopback address; the folder is
locked; the live-session cap and the status page.
"""

from __future__ import annotations

import json
import re
import select
import signal
import socket
import subprocess
import sys
import time
import warnings
from pathlib import Path
from urllib.parse import urlsplit

import httpx
import psutil
import pytest

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    from starlette.testclient import TestClient

from hirlbench.errors import OutputFolderError
from hirlbench.plugin.manager import get_registry
from hirlbench.teach.app import create_app
from hirlbench.teach.study import Study, StudyConfig

HIRLBENCH = [sys.executable, "-m", "hirlbench.cli"]
LOCAL = "http://127.0.0.1"


def _study(tmp_path, **kw) -> Study:
    cfg = dict(tasks=("reach",), out=tmp_path / "study", pace_s=0.25, time_limit_s=60.0, idle_pause_s=60.0,
               credit="next", practice_moves=0)
    cfg.update(kw)
    return Study(StudyConfig(**cfg), get_registry())


def _serve(out: Path, *extra: str) -> tuple[subprocess.Popen, str, list[str]]:
    proc = subprocess.Popen([*HIRLBENCH, "teach", "--port", "0", "--out", str(out), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: list[str] = []
    while True:
        line = proc.stdout.readline()
        assert line, "hirlbench teach exited before printing its URL:\n" + "".join(lines)
        lines.append(line)
        if line.startswith("open "):
            status = proc.stdout.readline()
            lines.append(status)
            return proc, line.split()[1], lines


def _stop(proc: subprocess.Popen, sig=signal.SIGINT) -> int:
    proc.send_signal(sig)
    try:
        return proc.wait(30)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise


def test_a_100_mb_body_is_refused_as_it_streams_and_the_server_barely_grows(tmp_path):
    proc, url, _ = _serve(tmp_path / "study")
    try:
        host, port = urlsplit(url).hostname, urlsplit(url).port
        rss0 = psutil.Process(proc.pid).memory_info().rss
        # chunked, no Content-Length: the server cannot know the size before reading
        s = socket.create_connection((host, port))
        s.sendall(f"POST /api/runs HTTP/1.1\r\nHost: {host}:{port}\r\nContent-Type: application/json\r\n"
                  "Transfer-Encoding: chunked\r\n\r\n".encode())
        chunk = b"%x\r\n" % 65536 + b"[" * 65536 + b"\r\n"
        sent, answer, peak = 0, b"", rss0
        try:
            while sent < 100 * 2**20:
                s.sendall(chunk)
                sent += 65536
                peak = max(peak, psutil.Process(proc.pid).memory_info().rss) if sent % (8 * 2**20) == 0 else peak
                if select.select([s], [], [], 0)[0]:
                    break
        except (BrokenPipeError, ConnectionResetError):
            pass
        s.settimeout(10)
        try:
            answer = s.recv(4096)
        except (ConnectionResetError, socket.timeout):
            pass
        s.close()
        peak = max(peak, psutil.Process(proc.pid).memory_info().rss)
        assert answer.startswith(b"HTTP/1.1 413"), answer[:200]
        assert peak - rss0 < 20 * 2**20, (rss0, peak)
        # with a Content-Length beyond the limit: refused before a byte is read
        s = socket.create_connection((host, port))
        s.sendall(f"POST /api/runs HTTP/1.1\r\nHost: {host}:{port}\r\nContent-Type: application/json\r\n"
                  f"Content-Length: {100 * 2**20}\r\n\r\n".encode())
        s.settimeout(10)
        assert s.recv(4096).startswith(b"HTTP/1.1 413")
        s.close()
    finally:
        _stop(proc)


def test_odd_bytes_in_secrets_and_deep_json_are_4xx_not_500(tmp_path):
    study = _study(tmp_path)
    token = "t0ken-0123456789abcdef"
    client = TestClient(create_app(study, token=token, loopback=False), base_url="http://10.0.0.1:8765")
    assert client.get("/api/study?token=%C3%A9t%C3%A9").status_code == 403  # non-ASCII token in the link
    assert client.get("/api/study", headers={"X-Study-Token": "é".encode("utf-8")}).status_code == 403
    ok = {"X-Study-Token": token}
    r = client.post("/api/runs", json={"participant_id": "p1", "consent": True}, headers=ok)
    rid = r.json()["run_id"]
    bad_tab = client.get(f"/api/runs/{rid}/state", headers={**ok, "X-Tab-Key": "ключ".encode("utf-8")})
    assert bad_tab.status_code == 409
    deep = b"[" * 2000 + b"]" * 2000
    r = client.post("/api/runs", content=deep, headers={**ok, "Content-Type": "application/json"})
    assert r.status_code == 400 and "nested too deeply" in r.json()["error"]
    deep_obj = b'{"participant_id": ' + b"[" * 1500 + b"]" * 1500 + b"}"
    assert client.post("/api/runs", content=deep_obj, headers={**ok, "Content-Type": "application/json"}).status_code in (400, 422)
    study.stop()


@pytest.mark.parametrize("args, words", [
    (["--token", "0123456789abcdé"], "printable ASCII"),
    (["--token", "0123456789 abcdef"], "printable ASCII"),
    (["--pace", "inf"], "--pace must be"),
    (["--time-limit", "inf"], "--time-limit must be"),
    (["--time-limit", "nan"], "--time-limit must be"),
    (["--abandon-after", "inf"], "--abandon-after must be"),
])
def test_bad_server_options_are_refused_at_start(tmp_path, args, words):
    r = subprocess.run([*HIRLBENCH, "teach", "--port", "0", "--out", str(tmp_path / "o"), *args],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and words in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_a_token_with_url_characters_prints_a_link_that_opens(tmp_path):
    token = "a&b#c=d%e+f/0123456789"
    proc, url, _ = _serve(tmp_path / "study", "--token", token)
    try:
        r = httpx.get(url, timeout=10)
        assert r.status_code == 200 and "Teach the robot arm" in r.text
        assert httpx.get(url.split("?")[0], timeout=10).status_code == 403
    finally:
        _stop(proc)


def test_another_loopback_address_prints_a_url_that_answers(tmp_path):
    proc, url, _ = _serve(tmp_path / "study", "--host", "127.0.0.2")
    try:
        assert urlsplit(url).hostname == "127.0.0.2"
        assert httpx.get(url, timeout=10).status_code == 200
        assert httpx.get(f"{url}api/study", timeout=10).status_code == 200
    finally:
        _stop(proc)


def test_a_second_server_on_the_same_folder_exits_2_naming_the_holder(tmp_path):
    out = tmp_path / "study"
    proc, url, _ = _serve(out)
    try:
        r = subprocess.run([*HIRLBENCH, "teach", "--port", "0", "--out", str(out)], capture_output=True, text=True,
                           timeout=60)
        assert r.returncode == 2 and "in use by another hirlbench" in r.stderr and f"pid {proc.pid}" in r.stderr, r.stderr
        assert "Traceback" not in r.stderr
        with pytest.raises(OutputFolderError):
            _study(tmp_path)
    finally:
        _stop(proc)
    _study(tmp_path).stop()  # free again once the server has stopped


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 128 + signal.SIGTERM), (signal.SIGINT, None)])
def test_sigterm_ends_sessions_like_ctrl_c_and_info_counts_them_apart_from_time(tmp_path, sig, code):
    out = tmp_path / "study"
    proc, url, _ = _serve(out, "--pace", "0.1", "--time-limit", "600", "--credit", "next", "--practice-moves", "0")
    try:
        r = httpx.post(f"{url}api/runs", json={"participant_id": "p1", "consent": True}, timeout=10)
        rid, key = r.json()["run_id"], {"X-Tab-Key": r.json()["tab_key"]}
        assert httpx.post(f"{url}api/runs/{rid}/start", json={}, headers=key, timeout=10).status_code == 200
        deadline = time.monotonic() + 60
        while httpx.get(f"{url}api/runs/{rid}/state", headers=key, timeout=10).json()["version"] < 5:
            assert time.monotonic() < deadline
            time.sleep(0.05)
    finally:
        rc = _stop(proc, sig)
    if code is not None:
        assert rc == code
    log = [json.loads(line) for line in (out / "sessions.jsonl").read_text().splitlines()]
    ended = [e for e in log if e["event"] == "session_ended"]
    assert len(ended) == 1 and ended[0]["ended"] == "stopped" and "server stopped" in ended[0]["reason"]
    info = json.loads(subprocess.run([*HIRLBENCH, "dataset", "info", str(out), "--json"], capture_output=True,
                                     text=True, check=True).stdout)
    assert info["sessions_stopped"] == 1 and info["outcomes"] == {"Done": 0, "Time": 0, "Stopped": 1}
    (task,) = info["per_task"]
    assert info["per_task"][task]["time"] == 0 and info["per_task"][task]["stopped"] == 1


def test_the_live_session_cap_asks_the_next_participant_to_wait(tmp_path):
    study = _study(tmp_path, max_live=1)
    client = TestClient(create_app(study), base_url=LOCAL)
    keys = []
    for pid in ("p1", "p2"):
        r = client.post("/api/runs", json={"participant_id": pid, "consent": True})
        keys.append((r.json()["run_id"], {"X-Tab-Key": r.json()["tab_key"]}))
    assert client.post(f"/api/runs/{keys[0][0]}/start", json={}, headers=keys[0][1]).status_code == 200
    r = client.post(f"/api/runs/{keys[1][0]}/start", json={}, headers=keys[1][1])
    assert r.status_code == 503 and "--max-live" in r.json()["error"]
    study.stop()


def test_the_status_page_needs_its_own_token_and_shows_who_is_where(tmp_path):
    study = _study(tmp_path)
    client = TestClient(create_app(study, status_token="s3cret-status"), base_url=LOCAL)
    r = client.post("/api/runs", json={"participant_id": "p7", "consent": True})
    assert client.get("/status").status_code == 403
    assert client.get("/status?status=wrong").status_code == 403
    assert client.get("/status?status=é").status_code == 403
    page = client.get("/status?status=s3cret-status")
    assert page.status_code == 200 and "p7" in page.text
    data = client.get("/status?status=s3cret-status&format=json").json()
    assert data["participants"][0]["participant_id"] == "p7" and data["participants"][0]["phase"] == "ready"
    assert TestClient(create_app(study), base_url=LOCAL).get("/status").status_code == 404
    study.stop()


def test_a_hidden_tab_pauses_the_session(tmp_path):
    study = _study(tmp_path, pace_s=0.1)
    client = TestClient(create_app(study), base_url=LOCAL)
    r = client.post("/api/runs", json={"participant_id": "p1", "consent": True})
    rid, key = r.json()["run_id"], {"X-Tab-Key": r.json()["tab_key"]}
    client.post(f"/api/runs/{rid}/start", json={}, headers=key)
    deadline = time.monotonic() + 60
    while client.get(f"/api/runs/{rid}/state", headers=key).json()["version"] < 3:
        assert time.monotonic() < deadline
        time.sleep(0.02)
    assert client.post(f"/api/runs/{rid}/visibility", json={"hidden": True}, headers=key).status_code == 200
    st = client.get(f"/api/runs/{rid}/state", headers=key).json()
    assert st["paused"]
    v = st["version"]
    time.sleep(1.0)  # ten paces: a running session would have moved on
    st = client.get(f"/api/runs/{rid}/state", headers=key).json()
    assert st["version"] <= v + 1 and st["paused"]
    assert client.post(f"/api/runs/{rid}/visibility", json={"hidden": "yes"}, headers=key).status_code == 422
    client.post(f"/api/runs/{rid}/visibility", json={"hidden": False}, headers=key)
    deadline = time.monotonic() + 60
    while client.get(f"/api/runs/{rid}/state", headers=key).json()["version"] < v + 3:
        assert time.monotonic() < deadline
        time.sleep(0.02)
    study.stop()
