"""`hirlbench teach`'s web API without a browser: request validation, tabs, tokens, participants.

Every refused request is 4xx with one sentence and leaves the recording valid and unchanged.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import warnings

import numpy as np
import pytest

with warnings.catch_warnings():  # Starlette >= 1.x prefers httpx2 for its test client; httpx works
    warnings.simplefilter("ignore")
    from starlette.testclient import TestClient

from hirlbench.data.validate import load_dataset
from hirlbench.plugin.manager import get_registry
from hirlbench.teach.app import create_app
from hirlbench.teach.record import DATA_FILE, Recorder, StudyFolderError
from hirlbench.teach.study import Study, StudyConfig

HIRLBENCH = [sys.executable, "-m", "hirlbench.cli"]
LOCAL = "http://127.0.0.1"


def _study(tmp_path, **kw) -> Study:
    cfg = dict(tasks=("reach",), out=tmp_path / "study", pace_s=0.25, time_limit_s=6.0, idle_pause_s=60.0,
               credit="next", practice_moves=0)
    cfg.update(kw)
    return Study(StudyConfig(**cfg), get_registry())


def _join(client, pid="p1"):
    r = client.post("/api/runs", json={"participant_id": pid, "consent": True})
    assert r.status_code == 201, r.text
    return r.json()["run_id"], {"X-Tab-Key": r.json()["tab_key"]}


def _state(client, rid, key):
    r = client.get(f"/api/runs/{rid}/state", headers=key)
    assert r.status_code == 200, r.text
    return r.json()


def _wait(client, rid, key, pred, timeout=60.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        st = _state(client, rid, key)
        if pred(st):
            return st
        time.sleep(0.02)
    raise AssertionError(f"state never matched: {st}")


def _answer(client, rid, key, body, raw=None, headers=None):
    h = {**key, **(headers or {})}
    if raw is not None:
        return client.post(f"/api/runs/{rid}/input", content=raw, headers={"Content-Type": "application/json", **h})
    return client.post(f"/api/runs/{rid}/input", json=body, headers=h)


def test_bad_requests_are_refused_with_4xx_and_nothing_is_recorded(tmp_path):
    study = _study(tmp_path, feedback_budget=0, pace_s=1.5, time_limit_s=3.0)
    client = TestClient(create_app(study), base_url=LOCAL)
    # the consent page's checks
    assert client.post("/api/runs", json={"participant_id": "p1", "consent": False}).status_code == 422
    assert client.post("/api/runs", json={"participant_id": "../etc", "consent": True}).status_code == 422
    assert client.post("/api/runs", content=b"{", headers={"Content-Type": "application/json"}).status_code == 400
    rid, key = _join(client)
    assert client.post("/api/runs", json={"participant_id": "p1", "consent": True}).status_code == 409
    assert client.post(f"/api/runs/{rid}/start", json={}, headers=key).status_code == 200
    FRAME = object()  # the frame on screen when the case is sent
    cases = [
        ({"kind": "dance", "frame": FRAME}, None, {}, 400, "unknown answer"),
        (None, b'{"kind": "feedback", "value": 1, "frame": ', {}, 400, "not valid JSON"),
        (None, b"[1, 2]", {}, 400, "JSON object"),
        ({"kind": "feedback", "value": 1, "frame": FRAME, "extra": 1}, None, {}, 400, "unknown field"),
        ({"kind": "feedback", "value": 2, "frame": FRAME}, None, {}, 422, "1 (good) or -1 (bad)"),
        ({"kind": "feedback", "value": True, "frame": FRAME}, None, {}, 422, "1 (good) or -1 (bad)"),
        ({"kind": "feedback", "value": 1, "frame": "x"}, None, {}, 422, "integer"),
        ({"kind": "move", "action": 9, "frame": FRAME}, None, {}, 422, "unknown move"),
        ({"kind": "move", "action": 2, "frame": FRAME}, None, {}, 409, "take over first"),
        ({"kind": "handback", "frame": FRAME}, None, {}, 409, "already in control"),
        ({"kind": "feedback", "value": 1, "frame": FRAME}, None, {}, 409, "no feedback left"),
        ({"kind": "feedback", "value": 1, "frame": -1}, None, {}, 409, "too late"),
        ({"kind": "takeover", "frame": FRAME}, None, {"X-Tab-Key": "someone-else"}, 409, "another tab"),
        (None, b"x" * 5000, {}, 413, "larger than"),
    ]
    for body, raw, headers, status, words in cases:
        st = _wait(client, rid, key, lambda s: s["awaiting"])
        if body is not None:
            body = {k: (st["version"] if v is FRAME else v) for k, v in body.items()}
        r = _answer(client, rid, key, body, raw, headers)
        assert r.status_code == status and words in r.json()["error"], (body, raw, r.status_code, r.text)
    r = client.post(f"/api/runs/{rid}/input", content=json.dumps({"kind": "takeover", "frame": st["version"]}),
                    headers={**key, "Content-Type": "text/plain"})
    assert r.status_code == 415
    assert client.get("/api/runs/nope/state", headers=key).status_code == 404
    assert client.post(f"/api/runs/{rid}/claim").status_code == 409  # its tab is alive
    st = _wait(client, rid, key, lambda s: s["phase"] == "finished")
    rows = load_dataset(study.recorder.path)
    assert len(rows) == 3 and set(rows["label"]) == {"none"}  # nothing of the above reached a row
    assert st["sessions"][0]["valid"] is True and st["sessions"][0]["interventions"] == 0
    study.stop()


def test_two_participants_at_once_do_not_mix(tmp_path):
    study = _study(tmp_path, time_limit_s=8.0)
    client = TestClient(create_app(study), base_url=LOCAL)
    a, ka = _join(client, "alice")
    b, kb = _join(client, "bob")
    assert _answer(client, a, kb, {"kind": "takeover", "frame": 1}).status_code == 409  # bob's tab, alice's run
    for rid, key in ((a, ka), (b, kb)):
        assert client.post(f"/api/runs/{rid}/start", json={}, headers=key).status_code == 200
    given = {"alice": [], "bob": []}
    done = set()
    bob_in_control = False
    deadline = time.monotonic() + 90
    while len(done) < 2:
        assert time.monotonic() < deadline, (given, done)
        for pid, rid, key in (("alice", a, ka), ("bob", b, kb)):
            st = _state(client, rid, key)
            if st["phase"] != "running":
                assert st["phase"] == "finished", st
                done.add(pid)
                continue
            if not st["awaiting"] or st["frame"] is None:
                continue
            f = st["frame"]
            if len(given[pid]) >= 3:
                if f["mode"] == "takeover":  # bob hands back after three moves
                    _answer(client, rid, key, {"kind": "handback", "frame": st["version"]})
                continue
            if pid == "alice":  # alice judges every move "good"
                r = _answer(client, rid, key, {"kind": "feedback", "value": 1, "frame": st["version"]})
                if r.status_code == 202:
                    given[pid].append((f["episode"], f["step"]))
            elif not bob_in_control:  # bob takes over and moves +y
                if _answer(client, rid, key, {"kind": "takeover", "frame": st["version"]}).status_code == 202:
                    bob_in_control = True
            elif f["mode"] == "takeover":
                if _answer(client, rid, key, {"kind": "move", "action": 2, "frame": st["version"]}).status_code == 202:
                    given[pid].append((f["episode"], f["step"]))
        time.sleep(0.01)
    rows = load_dataset(study.recorder.path)
    assert rows["session_id"].nunique() == 2 and len(rows) == 16
    for pid, label in (("alice", "feedback"), ("bob", "demonstration")):
        mine = rows[rows["participant_id"] == pid]
        assert mine["session_id"].nunique() == 1 and mine["session_id"].iloc[0].startswith(f"{pid}-reach-")
        marked = mine[mine["label"] != "none"]
        assert set(marked["label"]) == {label}
        assert [(int(r.episode), int(r.step)) for r in marked.itertuples()] == given[pid] and len(given[pid]) == 3
    assert (rows.loc[rows["participant_id"] == "bob", "action"][rows["label"] == "demonstration"] == 2).all()
    study.stop()


def test_beyond_loopback_every_request_needs_the_study_token(tmp_path):
    study = _study(tmp_path)
    token = "t" * 24
    client = TestClient(create_app(study, token=token, loopback=False), base_url="http://10.1.2.3:8765")
    assert client.get("/").status_code == 403
    assert client.get("/api/study").status_code == 403
    assert client.get("/api/study", headers={"X-Study-Token": "wrong" * 5}).status_code == 403
    page = client.get(f"/?token={token}")
    assert page.status_code == 200 and "Teach the robot arm" in page.text
    assert client.get("/static/teach.js").status_code == 200  # the cookie from the link
    with pytest.raises(ValueError):
        create_app(study, loopback=False)
    # on loopback, only loopback host names are served (no DNS rebinding)
    local = TestClient(create_app(study), base_url="http://evil.example:8765")
    assert local.get("/api/study").status_code == 400
    study.stop()


def test_the_page_loads_nothing_from_elsewhere():
    static = Path(__file__).resolve().parents[1] / "hirlbench" / "teach" / "static"
    for f in static.iterdir():
        text = f.read_text()
        assert "http://" not in text and "https://" not in text and "//cdn" not in text, f.name


def test_the_study_folder_must_hold_one_data_file_and_resumes_its_own(tmp_path):
    out = tmp_path / "s"
    out.mkdir()
    (out / "other.csv").write_text("a,b\n1,2\n")
    with pytest.raises(StudyFolderError, match="another data file"):
        Recorder(out, ["reach"])
    (out / "other.csv").unlink()
    (out / DATA_FILE).write_text("a,b\n1,2\n")
    with pytest.raises(StudyFolderError, match="not written by hirlbench teach"):
        Recorder(out, ["reach"])


def _start_server(out: Path, *extra: str):
    proc = subprocess.Popen([*HIRLBENCH, "teach", "--port", "0", "--out", str(out), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    while True:
        line = proc.stdout.readline()
        assert line, "hirlbench teach exited before printing its URL"
        if line.startswith("open "):
            return proc, line.split()[1].rstrip("/")


def test_a_killed_server_leaves_a_valid_recording_that_a_restart_continues(tmp_path):
    import httpx

    out = tmp_path / "study"
    proc, url = _start_server(out, "--pace", "0.1", "--time-limit", "600", "--seed", "1", "--credit", "next",
                              "--practice-moves", "0")
    try:
        r = httpx.post(f"{url}/api/runs", json={"participant_id": "p1", "consent": True})
        rid, key = r.json()["run_id"], {"X-Tab-Key": r.json()["tab_key"]}
        httpx.post(f"{url}/api/runs/{rid}/start", json={}, headers=key)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            st = httpx.get(f"{url}/api/runs/{rid}/state", headers=key).json()
            if st["version"] >= 8:
                break
            time.sleep(0.05)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    rows = load_dataset(out / DATA_FILE)
    assert 7 <= len(rows) <= st["version"] and set(rows["participant_id"]) == {"p1"}
    check = subprocess.run([*HIRLBENCH, "dataset", "validate", str(out)], capture_output=True, text=True)
    assert check.returncode == 0, check.stderr
    info = json.loads(subprocess.run([*HIRLBENCH, "dataset", "info", str(out), "--json"], capture_output=True,
                                     text=True, check=True).stdout)
    assert info["sessions_stopped"] == 1 and info["stopped_sessions"] == {rows["session_id"].iloc[0]: "unfinished"}
    # a restart on the same folder continues it; the participant who was cut off needs a new ID
    proc, url = _start_server(out)
    try:
        r = httpx.post(f"{url}/api/runs", json={"participant_id": "p1", "consent": True})
        assert r.status_code == 409 and "already has sessions" in r.json()["error"]
        assert httpx.post(f"{url}/api/runs", json={"participant_id": "p1b", "consent": True}).status_code == 201
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(20)
    assert len(load_dataset(out / DATA_FILE)) == len(rows)


@pytest.mark.parametrize("args, words", [
    (["--task", "reech"], "reach"),
    (["--learner", "dqn"], "unknown learner 'dqn'"),
    (["--pace", "0"], "--pace must be a number of seconds in (0, 60]"),
    (["--pace", "inf"], "--pace must be a number of seconds in (0, 60]"),
    (["--pace", "nan"], "--pace must be a number of seconds"),
    (["--time-limit", "inf"], "--time-limit must be a number of seconds in (0, 86400]"),
    (["--credit", "later"], "--credit must be one of past, next"),
    (["--participant", "a b"], "participant ID must be"),
    (["--token", "short"], "16-200 printable ASCII"),
    (["--token", "caf\u00e9-0123456789abcdef"], "16-200 printable ASCII"),
])
def test_bad_options_are_one_sentence_and_exit_2(tmp_path, args, words):
    r = subprocess.run([*HIRLBENCH, "teach", "--port", "0", "--out", str(tmp_path / "o"), *args],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and words in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("task", ["sequential", "reach_obstacle"])
def test_the_overlay_lands_on_the_rendered_target(task):
    from hirlbench.teach.view import overlay

    env = get_registry().task(task).make(backend="pybullet", render_mode="rgb_array")
    try:
        env.reset(seed=0)
        image = env.render().astype(int)
        o = overlay(env, env.geometry())
    finally:
        env.close()
    # the current target is the one green thing in the scene (TARGET_RGBA)
    green = (image[..., 1] > image[..., 0] + 40) & (image[..., 1] > image[..., 2] + 40)
    ys, xs = np.nonzero(green)
    assert len(xs) > 20
    tx, ty = o["targets"][o["current_target"]]
    assert abs(xs.mean() - tx) < 6 and abs(ys.mean() - ty) < 6, (xs.mean(), ys.mean(), tx, ty)
    assert o["moves"][4][1] < o["ee"][1] - 5 and o["moves"][5][1] > o["ee"][1] + 5  # up is up on screen


def test_a_reloaded_tab_takes_its_session_back_once_the_old_page_is_quiet(tmp_path):
    study = _study(tmp_path, idle_pause_s=0.3)
    client = TestClient(create_app(study), base_url=LOCAL)
    rid, old = _join(client)
    assert client.post(f"/api/runs/{rid}/claim").status_code == 409  # the first page is alive
    time.sleep(0.4)
    r = client.post(f"/api/runs/{rid}/claim")
    assert r.status_code == 200
    new = {"X-Tab-Key": r.json()["tab_key"]}
    assert client.get(f"/api/runs/{rid}/state", headers=new).status_code == 200
    r = client.get(f"/api/runs/{rid}/state", headers=old)
    assert r.status_code == 409 and "another tab" in r.json()["error"]
    study.stop()


def test_a_participant_whose_page_closed_before_any_task_can_join_again(tmp_path):
    study = _study(tmp_path, idle_pause_s=0.3)
    client = TestClient(create_app(study), base_url=LOCAL)
    _join(client, "p9")
    assert client.post("/api/runs", json={"participant_id": "p9", "consent": True}).status_code == 409
    time.sleep(0.4)  # the first page is gone and never started a task
    _join(client, "p9")
    assert len(study.runs) == 1
    study.stop()


def test_a_port_in_use_is_one_sentence_and_creates_no_folder(tmp_path):
    import socket

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        port = busy.getsockname()[1]
        r = subprocess.run([*HIRLBENCH, "teach", "--port", str(port), "--out", str(tmp_path / "o")],
                           capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and f"cannot listen on 127.0.0.1:{port}" in r.stderr, r.stderr
    assert not (tmp_path / "o").exists()


def test_a_session_whose_page_is_gone_pauses_then_ends_keeping_its_rows(tmp_path):
    study = _study(tmp_path, idle_pause_s=0.4, abandon_s=2.0, pace_s=0.1, time_limit_s=600.0)
    client = TestClient(create_app(study), base_url=LOCAL)
    rid, key = _join(client)
    client.post(f"/api/runs/{rid}/start", json={}, headers=key)
    _wait(client, rid, key, lambda s: s["version"] >= 3)
    live = study.run(rid).live
    deadline = time.monotonic() + 30  # the page stops polling: no request from here on
    while live.phase == "running" and time.monotonic() < deadline:
        time.sleep(0.05)
    assert live.phase == "stopped" and "closed" in live.stop_reason
    rows = load_dataset(study.recorder.path)
    # paused after ~0.4 s of silence (a few moves at 0.1 s pace), then no more moves
    assert 3 <= len(rows) <= live.version <= 3 + 10
    assert live.sessions[0]["ended"] == "stopped" and live.sessions[0]["valid"] is True
    study.stop()


def test_teach_accepts_any_registered_learner_and_names_an_unknown_one(tmp_path):
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "hirlbench.cli", "teach", "--task", "reach", "--learner", "qlearn",
                          "--out", str(tmp_path / "study")], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "did you mean 'q_learning'" in out.stderr and "Traceback" not in out.stderr
    assert not (tmp_path / "study").exists()


# --- "past" credit: a press judges the move just made ---------------------------------------------


def test_practice_fits_the_delay_model_and_a_past_press_lands_on_the_move_it_names(tmp_path):
    study = _study(tmp_path, credit="past", practice_moves=5, practice_gap_s=(0.3, 0.4), pace_s=0.3,
                   time_limit_s=30.0, feedback_budget=3)
    client = TestClient(create_app(study), base_url=LOCAL)
    rid, key = _join(client)
    assert client.post(f"{LOCAL}/api/runs/{rid}/start", json={}, headers=key).status_code == 409  # practice first
    assert client.post(f"/api/runs/{rid}/practice", json={}, headers=key).status_code == 200
    answered, delays = set(), [0.8, 0.9, 1.0, 1.1, 1.2]
    st = _state(client, rid, key)
    while st["phase"] == "practice":
        f = st["frame"]
        if f and f["move"]["session_step"] and f["version"] not in answered and len(answered) < len(delays):
            r = _answer(client, rid, key, {"kind": "practice", "frame": f["version"], "delay_s": delays[len(answered)]})
            assert r.status_code == 202, r.text
            answered.add(f["version"])
            assert _answer(client, rid, key, {"kind": "practice", "frame": f["version"], "delay_s": 0.5}).status_code == 409
        time.sleep(0.02)
        st = _state(client, rid, key)
    model = st["delay_model"]
    assert st["practiced"] and model["source"] == "practice" and model["n"] == 5
    assert model["median_s"] == pytest.approx(float(np.exp(np.mean(np.log(delays)))), abs=1e-3)
    assert client.post(f"/api/runs/{rid}/start", json={}, headers=key).status_code == 200
    # judge the move shown by a frame a few frames back: the credited row is that move's row
    st = _wait(client, rid, key, lambda s: s["frame"] and s["frame"]["session_step"] >= 4)
    f = st["frame"]
    assert f["move"]["session_step"] == f["session_step"] - 1  # the frame shows the move just made
    r = _answer(client, rid, key, {"kind": "feedback", "value": -1, "frame": f["version"], "delay_s": 0.75})
    assert r.status_code == 202, r.text
    judged = f["move"]
    again = _answer(client, rid, key, {"kind": "feedback", "value": 1, "frame": f["version"], "delay_s": 0.7})
    assert again.status_code == 409 and "already has your judgement" in again.json()["error"]
    st = _state(client, rid, key)
    assert st["last_answer"]["session_step"] == judged["session_step"]
    assert f"move {judged['step']} of attempt {judged['episode']}" in st["note"]
    # a frame that never showed a move, an unknown frame, a bad delay: refused
    assert _answer(client, rid, key, {"kind": "feedback", "value": 1, "frame": 10**6, "delay_s": 1.0}).status_code == 409
    assert _answer(client, rid, key, {"kind": "feedback", "value": 1, "frame": f["version"], "delay_s": -1}).status_code == 422
    assert _answer(client, rid, key, {"kind": "feedback", "value": 1, "frame": f["version"], "delay_s": "1"}).status_code == 422
    _wait(client, rid, key, lambda s: s["version"] >= f["version"] + 2)  # the credit reaches the session
    study.stop()
    _wait(client, rid, key, lambda s: s["phase"] == "stopped")
    rows = load_dataset(study.recorder.path)
    fb = rows[rows["label"] == "feedback"]
    assert len(fb) == 1
    row = fb.iloc[0]
    assert (int(row.episode), int(row.step), int(row.action)) == (judged["episode"], judged["step"], judged["action"])
    assert int(row.feedback_value) == -1 and row.reaction_delay_s == pytest.approx(0.75)
    before = np.concatenate([[0], np.cumsum(rows["label"].to_numpy() == "feedback")[:-1]])
    assert (rows["cum_feedback"].to_numpy() == before).all()
    log = [json.loads(line) for line in (study.recorder.log_path).read_text().splitlines()]
    assert [e["delay_model"]["n"] for e in log if e["event"] == "practice"] == [5]
    ended = [e for e in log if e["event"] == "session_ended"][0]
    assert ended["judgements_credited"] == 1 and ended["judgements_dropped"] == 0
