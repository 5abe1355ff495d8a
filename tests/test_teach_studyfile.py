"""The study file: the template loads, every mistake is one sentence naming the file and field,
the Latin square balances orders, IDs are issued or listed, breaks hold, the end code waits."""

from __future__ import annotations

import itertools
import subprocess
import sys
import time
import warnings
from collections import Counter

import pytest

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    from starlette.testclient import TestClient

from hirlbench.plugin.manager import get_registry
from hirlbench.teach.app import create_app
from hirlbench.teach.study import Study, StudyConfig
from hirlbench.teach.studyfile import (TEMPLATE, StudyFileError, balanced_latin_square, load_study_file,
                                       task_order)

HIRLBENCH = [sys.executable, "-m", "hirlbench.cli"]
LOCAL = "http://127.0.0.1"


def test_init_writes_the_template_once_and_it_loads(tmp_path):
    path = tmp_path / "study.toml"
    r = subprocess.run([*HIRLBENCH, "teach", "init", str(path)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and path.read_text() == TEMPLATE
    again = subprocess.run([*HIRLBENCH, "teach", "init", str(path)], capture_output=True, text=True, timeout=60)
    assert again.returncode == 2 and "already exists" in again.stderr
    sf = load_study_file(path)
    assert sf.tasks == ("reach", "reach_obstacle", "sequential") and sf.counterbalance == "latin"
    assert sf.out == tmp_path / "study-data" and "Institution" in sf.consent_text and sf.participant_ids == "server"
    assert sf.practice_gap_s == (2.2, 3.6)


@pytest.mark.parametrize("change, words", [
    (("pace_s = 1.0", "pace_s = inf"), "study.pace_s must be a number of seconds in (0, 60]"),
    (("pace_s = 1.0", 'pace_s = "fast"'), "study.pace_s must be a int or float"),
    (("credit = \"past\"", "credit = \"later\""), "study.credit must be one of past, next"),
    (("practice_moves = 10", "practice_moves = -1"), "study.practice_moves must be an integer in [0, 100]"),
    (("practice_gap_s = [2.2, 3.6]", "practice_gap_s = [3.6, 2.2]"), "study.practice_gap_s must be two numbers of seconds"),
    (("practice_gap_s = [2.2, 3.6]", "practice_gap_s = [0.05, 1]"), "with 0.2 <= low <= high <= 60, got [0.05, 1]"),
    (('names = ["reach", "reach_obstacle", "sequential"]', 'names = ["reach", "reach"]'), "tasks.names lists a task twice"),
    (('counterbalance = "latin"', 'counterbalance = "random"'), 'tasks.counterbalance must be "latin" or "fixed"'),
    (('participant_ids = "server"', 'participant_ids = "list"'), 'participant_ids = "list" needs participants.ids'),
    (('end_link = ""', 'end_link = "javascript:alert(1)"'), "study.end_link must be an http(s) link"),
    (("[study]", "[study]\ncolour = 3"), "unknown field study.colour"),
    (("[study]", "[stduy]\n[study]"), "unknown table 'stduy'"),
    (("[study]", "[study"), "is not valid TOML"),
])
def test_a_mistake_is_one_sentence_naming_the_file_and_field(tmp_path, change, words):
    path = tmp_path / "study.toml"
    assert change[0] in TEMPLATE
    path.write_text(TEMPLATE.replace(change[0], change[1], 1))
    with pytest.raises(StudyFileError) as info:
        load_study_file(path)
    assert words in str(info.value) and str(path) in str(info.value)
    r = subprocess.run([*HIRLBENCH, "teach", "--study", str(path), "--port", "0"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and words in r.stderr and "Traceback" not in r.stderr


def test_an_unknown_task_in_the_study_file_is_refused_at_start(tmp_path):
    path = tmp_path / "study.toml"
    path.write_text(TEMPLATE.replace('"sequential"]', '"sequentail"]'))
    r = subprocess.run([*HIRLBENCH, "teach", "--study", str(path), "--port", "0"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and "sequentail" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "study-data").exists()


@pytest.mark.parametrize("n", [2, 3, 4, 5])
def test_the_latin_square_is_balanced(n):
    rows = balanced_latin_square(n)
    assert len(rows) == (n if n % 2 == 0 else 2 * n)
    for pos in range(n):  # every task at every position equally often
        assert set(Counter(r[pos] for r in rows).values()) == {len(rows) // n}
    follows = Counter((r[i], r[i + 1]) for r in rows for i in range(n - 1))  # every ordered pair adjacent equally often
    assert len(follows) == n * (n - 1) and len(set(follows.values())) == 1
    assert task_order(("a", "b"), "fixed", 7) == ("a", "b")


def _study(tmp_path, **kw) -> Study:
    cfg = dict(tasks=("reach", "reach_obstacle", "sequential"), out=tmp_path / "study", pace_s=0.1, time_limit_s=2.0,
               idle_pause_s=60.0, credit="next", practice_moves=0)
    cfg.update(kw)
    return Study(StudyConfig(**cfg), get_registry())


def test_server_ids_counterbalance_and_listed_ids(tmp_path):
    study = _study(tmp_path, participant_ids="server", counterbalance="latin")
    client = TestClient(create_app(study), base_url=LOCAL)
    got = []
    for _ in range(3):
        r = client.post("/api/runs", json={"consent": True})
        assert r.status_code == 201
        key = {"X-Tab-Key": r.json()["tab_key"]}
        got.append((r.json()["participant_id"], tuple(client.get(f"/api/runs/{r.json()['run_id']}/state", headers=key).json()["order"])))
    assert [g[0] for g in got] == ["P001", "P002", "P003"]
    assert [g[1] for g in got] == [tuple(["reach", "reach_obstacle", "sequential"][i] for i in row)
                                   for row in balanced_latin_square(3)[:3]]
    assert client.post("/api/runs", json={"participant_id": "me", "consent": True}).status_code == 422
    study.stop()
    listed = _study(tmp_path / "b", participant_ids="list", ids=("A1", "B2"))
    client = TestClient(create_app(listed), base_url=LOCAL)
    assert client.post("/api/runs", json={"participant_id": "C3", "consent": True}).status_code == 422
    assert client.post("/api/runs", json={"participant_id": "B2", "consent": True}).status_code == 201
    listed.stop()


def test_a_break_between_tasks_and_the_end_code_only_at_the_end(tmp_path):
    study = _study(tmp_path, tasks=("reach", "sequential"), break_s=3600.0, end_code="XYZ-1")
    client = TestClient(create_app(study), base_url=LOCAL)
    r = client.post("/api/runs", json={"participant_id": "p1", "consent": True})
    rid, key = r.json()["run_id"], {"X-Tab-Key": r.json()["tab_key"]}
    assert "end" not in client.get(f"/api/runs/{rid}/state", headers=key).json()
    assert client.post(f"/api/runs/{rid}/start", json={}, headers=key).status_code == 200
    deadline = time.monotonic() + 120
    while (st := client.get(f"/api/runs/{rid}/state", headers=key).json())["phase"] != "between":
        assert time.monotonic() < deadline
        time.sleep(0.05)
    assert st["break_left_s"] > 3000 and "end" not in st
    r = client.post(f"/api/runs/{rid}/start", json={}, headers=key)
    assert r.status_code == 409 and "a break" in r.json()["error"]
    study.stop()
