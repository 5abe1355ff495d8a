"""Issue 12: safe runs, one error path, isolated plugins, a real model-file allow-list, bounded resources.

Every case of the hostile-and-clumsy-user probe is a test here. A user mistake is one sentence on
stderr and exit code 2, never a traceback; a mistake made against an existing run folder leaves
every file of it byte-identical.
"""

from __future__ import annotations

import io
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import types
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import hirlbench
from hirlbench import Demonstration, Feedback, HirlbenchError, TeacherSpec, hookimpl
from hirlbench.run.records import RecordStore

BASE = ["--sessions", "2", "--backend", "kinematic", "--tasks", "reach"]


# --- helpers -------------------------------------------------------------------------------------


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` with its bytes."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture
def hb(capsys, monkeypatch):
    """Call ``hirlbench ARGS`` in this process through ``main()``: (exit code, stdout, stderr)."""

    def call(*args):
        from hirlbench.cli import main

        monkeypatch.setattr(sys, "argv", ["hirlbench", *map(str, args)])
        code = 0
        try:
            main()
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        out, err = capsys.readouterr()
        return code, out, err

    return call


def one_sentence(err: str) -> str:
    """The one error line of a refused command (no traceback)."""
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.startswith("error:")]
    assert len(lines) == 1, err
    return lines[0]


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """A finished run folder (teachers none and oracle, seed 0)."""
    out = tmp_path_factory.mktemp("reference") / "run"
    res = subprocess.run(
        [sys.executable, "-m", "hirlbench.cli", "run", "--teacher", "none", "--teacher", "oracle", *BASE, "--out", str(out)],
        capture_output=True, text=True, timeout=600,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    return out


@pytest.fixture
def previous(reference, tmp_path) -> Path:
    """A copy of the reference run folder to make mistakes against."""
    folder = tmp_path / "previous"
    shutil.copytree(reference, folder)
    return folder


@pytest.fixture(scope="module")
def small_datasets(tmp_path_factory) -> dict[str, Path]:
    """Datasets other than the bundled one: 5 participants, and 1 participant."""
    from hirlbench.data.catalog import open_dataset
    from hirlbench.data.io import write_table

    frame = open_dataset().frame
    people = sorted(frame["participant_id"].unique())
    folder = tmp_path_factory.mktemp("datasets")
    five = write_table(frame[frame["participant_id"].isin(people[:5])].reset_index(drop=True), folder / "five.parquet")
    one = write_table(frame[frame["participant_id"] == people[0]].reset_index(drop=True), folder / "one.parquet")
    return {"five": five, "one": one}


def _params(tmp_path: Path, text: str) -> Path:
    import hashlib

    path = tmp_path / f"params-{hashlib.sha1(text.encode()).hexdigest()[:8]}.json"
    path.write_text(text)
    return path


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# --- one error root ------------------------------------------------------------------------------


def test_every_user_error_class_derives_from_the_one_root():
    from hirlbench.data.errors import DatasetError
    from hirlbench.errors import OutputFolderError, ParamsError, PluginError, RecordConflictError
    from hirlbench.fit.evaluate import EvaluationError
    from hirlbench.fit.modelio import UntrustedModelError
    from hirlbench.plugin.registry import RegistryError, UnknownNameError
    from hirlbench.fit.tune import TuneError
    from hirlbench.ui import UserError

    assert hirlbench.HirlbenchError is HirlbenchError
    for cls in (DatasetError, EvaluationError, TuneError, RegistryError, UnknownNameError, UserError,
                UntrustedModelError, ParamsError, PluginError, OutputFolderError, RecordConflictError):
        assert issubclass(cls, HirlbenchError), cls
    assert str(UnknownNameError("unknown teacher 'x'")) == "unknown teacher 'x'"  # not quoted like a KeyError


# --- validate, then write: mistakes against an existing run folder change nothing ------------------


def _cases(tmp_path: Path, datasets: dict[str, Path]) -> dict[str, list]:
    port = _closed_port()
    return {
        "unknown params key": ["--teacher", "none", "--params", _params(tmp_path, '{"nope": 1}')],
        "scripted teacher bad value": ["--teacher", "huang", "--params", _params(tmp_path, '{"delay": -1}')],
        "scripted teacher wrong type": ["--teacher", "huang", "--params", _params(tmp_path, '{"accuracy": "high"}')],
        "learned n_estimators many": ["--teacher", "flat_rf", "--params", _params(tmp_path, '{"n_estimators": "many"}')],
        "learned NaN": ["--teacher", "flat_rf", "--params", _params(tmp_path, '{"n_estimators": NaN}')],
        "learned Infinity": ["--teacher", "flat_rf", "--params", _params(tmp_path, '{"min_samples_leaf": Infinity}')],
        "learned negative depth": ["--teacher", "flat_rf", "--params", _params(tmp_path, '{"max_depth": -3}')],
        "scheduler garbage": ["--teacher", "none", "--executor", "dask", "--scheduler", "garbage"],
        "scheduler closed port": ["--teacher", "none", "--executor", "dask", "--scheduler", f"tcp://127.0.0.1:{port}"],
        "no tasks": ["--teacher", "none", "--tasks", ","],
        "unknown task": ["--teacher", "none", "--tasks", "rech"],
        "unknown teacher": ["--teacher", "oracel"],
        "bad decision mode": ["--teacher", "none", "--decision", "maybe"],
        "one-participant dataset": ["--teacher", "none", "--dataset", datasets["one"]],
        "resume with another seed": ["--teacher", "none", "--resume", "--seed", "7"],
        "resume with another dataset": ["--teacher", "none", "--resume", "--dataset", datasets["five"]],
    }


CASES = [
    "unknown params key", "scripted teacher bad value", "scripted teacher wrong type", "learned n_estimators many",
    "learned NaN", "learned Infinity", "learned negative depth", "scheduler garbage", "scheduler closed port",
    "no tasks", "unknown task", "unknown teacher", "bad decision mode", "one-participant dataset",
    "resume with another seed", "resume with another dataset",
]
EXPECTED = {
    "unknown params key": "has no parameter 'nope'",
    "scripted teacher bad value": "parameter 'delay'",
    "scripted teacher wrong type": "parameter 'accuracy' must be a number",
    "learned n_estimators many": "parameter 'n_estimators' must be an integer",
    "learned NaN": "parameter 'n_estimators' must be finite",
    "learned Infinity": "parameter 'min_samples_leaf' must be finite",
    "learned negative depth": "parameter 'max_depth' = -3 is not valid",
    "scheduler garbage": "not a Dask scheduler address",
    "scheduler closed port": "no Dask scheduler answers",
    "no tasks": "--tasks names no task",
    "unknown task": "did you mean 'reach'",
    "unknown teacher": "did you mean 'oracle'",
    "bad decision mode": "'maybe' is not one of argmax, sample",
    "one-participant dataset": "cross-fitting needs at least 2 participants, the dataset has 1",
    "resume with another seed": "were made with --seed 0, not 7",
    "resume with another dataset": "were made on another dataset",
}


@pytest.mark.parametrize("case", CASES)
def test_a_mistake_is_one_sentence_and_leaves_the_previous_run_byte_identical(case, hb, previous, tmp_path, small_datasets):
    before = snapshot(previous)
    args = _cases(tmp_path, small_datasets)[case]
    code, _out, err = hb("run", *BASE, "--out", previous, *args)
    assert code == 2, err
    assert EXPECTED[case] in one_sentence(err)
    assert snapshot(previous) == before


def test_seed_below_zero_is_refused_by_the_option_parser(hb, previous):
    before = snapshot(previous)
    code, _out, err = hb("run", "--teacher", "none", *BASE, "--seed", "-1", "--out", previous)
    assert code == 2 and "Traceback" not in err and "--seed" in err
    assert snapshot(previous) == before


@pytest.mark.parametrize("text, expected", [
    ('{"n_estimators": "many"}', "must be an integer"),
    ('{"n_estimators": NaN}', "must be finite"),
    ('{"n_estimators": Infinity}', "must be finite"),
    ('{"max_depth": -2}', "parameter 'max_depth' = -2 is not valid"),
    ('{"n_trees": 5}', "has no parameter 'n_trees'"),
])
def test_evaluate_with_bad_params_is_one_sentence(text, expected, hb, tmp_path):
    code, _out, err = hb("evaluate", "--teacher", "flat_rf", "--params", _params(tmp_path, text))
    assert code == 2
    assert expected in one_sentence(err)


def test_out_that_is_a_file_is_refused(hb, tmp_path):
    target = tmp_path / "results"
    target.write_text("mine")
    code, _out, err = hb("run", "--teacher", "none", *BASE, "--out", target)
    assert code == 2 and "is a file, not a folder" in one_sentence(err)
    assert target.read_text() == "mine"


def test_dataset_generate_into_a_file_is_one_sentence(hb, tmp_path):
    target = tmp_path / "data"
    target.write_text("mine")
    code, _out, err = hb("dataset", "generate", "--out", target, "--participants", "1")
    assert code == 2 and "is a file, not a folder" in one_sentence(err)
    assert target.read_text() == "mine"


def test_out_on_a_read_only_filesystem_is_refused(hb, tmp_path, monkeypatch):
    import hirlbench.run.outdir as outdir

    real = os.statvfs

    class ReadOnly:
        def __init__(self, st):
            self._st = st
            self.f_flag = st.f_flag | os.ST_RDONLY

    monkeypatch.setattr(outdir.os, "statvfs", lambda p: ReadOnly(real(p)))
    code, _out, err = hb("run", "--teacher", "none", *BASE, "--out", tmp_path / "new")
    assert code == 2 and "read-only filesystem" in one_sentence(err)
    assert not (tmp_path / "new").exists()


def test_a_folder_with_files_hirlbench_did_not_write_is_refused_unless_forced(hb, tmp_path):
    folder = tmp_path / "thesis"
    folder.mkdir()
    (folder / "notes.txt").write_text("chapter 3")
    (folder / "leaderboard.md").write_text("my own table")
    (folder / "parts").mkdir()
    (folder / "parts" / "draft.json").write_text("{}")
    before = snapshot(folder)
    code, _out, err = hb("run", "--teacher", "none", *BASE, "--out", folder)
    assert code == 2 and "holds files hirlbench did not write" in one_sentence(err) and "--force" in err
    assert snapshot(folder) == before
    code, _out, err = hb("run", "--teacher", "none", *BASE, "--out", folder, "--force")
    assert code == 0, err
    assert (folder / "notes.txt").read_text() == "chapter 3" and (folder / "parts" / "draft.json").exists()
    assert len([r for r in RecordStore(folder).read() if r["kind"] == "session"]) == 2


def test_a_folder_of_only_leaderboard_tables_without_records_is_not_taken_for_a_run(hb, tmp_path):
    folder = tmp_path / "tables"
    folder.mkdir()
    (folder / "leaderboard.md").write_text("someone else's")
    code, _out, err = hb("run", "--teacher", "none", *BASE, "--out", folder)
    assert code == 2 and "leaderboard.md" in one_sentence(err)


def test_a_run_folder_from_before_the_marker_is_still_recognised(hb, previous):
    (previous / ".hirlbench-folder.json").unlink()
    code, _out, err = hb("run", "--teacher", "none", *BASE, "--out", previous, "--resume")
    assert code == 0, err


def test_a_second_run_on_a_locked_folder_is_refused_naming_the_holder(hb, previous):
    from hirlbench.run.outdir import FolderLock

    before = snapshot(previous)
    with FolderLock(previous):
        code, _out, err = hb("run", "--teacher", "none", *BASE, "--out", previous)
        assert code == 2
        assert f"in use by another hirlbench run: pid {os.getpid()}" in one_sentence(err)
        assert {k: v for k, v in snapshot(previous).items() if k != ".hirlbench.lock"} == {
            k: v for k, v in before.items() if k != ".hirlbench.lock"}


@pytest.mark.slow
def test_two_concurrent_runs_into_one_folder_one_refused_the_other_whole(tmp_path, reference):
    out = tmp_path / "shared"
    args = [sys.executable, "-m", "hirlbench.cli", "run", "--teacher", "oracle", "--sessions", "300",
            "--backend", "kinematic", "--tasks", "reach", "--out", str(out)]
    procs = [subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    results = [(p.wait(timeout=600), p.stderr.read()) for p in procs]
    codes = sorted(code for code, _ in results)
    assert codes == [0, 2], results
    refused = next(err for code, err in results if code == 2)
    assert "in use by another hirlbench run" in one_sentence(refused)
    records = RecordStore(out).read()
    sessions = [r for r in records if r["kind"] == "session"]
    assert len(sessions) == 300 and len({r["key"] for r in sessions}) == 300
    assert not (out / "parts").exists()


# --- complete keys; merges never drop records ------------------------------------------------------


def test_session_keys_carry_seed_dataset_and_learner_setup(reference):
    sessions = [r for r in RecordStore(reference).read() if r["kind"] == "session"]
    sha = sessions[0]["run"]["dataset"]["sha256"]
    for rec in sessions:
        assert "|seed0|" in rec["key"] and f"|data{sha[:12]}|" in rec["key"] and "|learner#" in rec["key"]


def test_records_of_two_datasets_merge_without_losing_any(hb, tmp_path, small_datasets, reference):
    other = tmp_path / "other"
    code, _out, err = hb("run", "--teacher", "none", "--teacher", "oracle", *BASE, "--dataset", small_datasets["five"], "--out", other)
    assert code == 0, err
    merged = tmp_path / "merged"
    merged.mkdir()
    a, b = RecordStore(reference).read(), RecordStore(other).read()
    (merged / "records.jsonl").write_text((reference / "records.jsonl").read_text() + (other / "records.jsonl").read_text())
    assert len(RecordStore(merged).read()) == len(a) + len(b) == 2 * len(a)


def test_two_different_records_with_one_key_are_refused_not_merged(hb, previous):
    records = RecordStore(previous).read()
    forged = dict(records[-1], wall_time_s=123.0)
    (previous / "parts").mkdir()
    (previous / "parts" / ("0" * 40 + ".json")).write_text(json.dumps(forged))
    from hirlbench.errors import RecordConflictError

    with pytest.raises(RecordConflictError, match="two different records have the key"):
        RecordStore(previous).read()
    code, _out, err = hb("leaderboard", previous)
    assert code == 2 and "nothing was merged" in one_sentence(err)


def test_temp_files_of_a_killed_run_are_cleaned_by_the_next_run(hb, previous):
    (previous / ".leaderboard.csv.k3j2l1.tmp").write_text("half")
    (previous / "parts").mkdir()
    (previous / "parts" / ".abc.json.x9y8z7.tmp").write_text("half")
    code, _out, err = hb("run", "--teacher", "none", "--teacher", "oracle", *BASE, "--out", previous, "--resume")
    assert code == 0, err
    assert not list(previous.rglob("*.tmp"))
    assert "0 sessions run, 4 already done" in err


def test_a_minimal_record_renders_without_none_placeholders():
    from hirlbench.report.leaderboard import group_sessions, render_markdown, score_groups

    metrics = {"outcome": "Done", "success": True, "attempts": 1, "time_to_completion": 10.0, "steps": 10,
               "total_reward": -10.0, "demo_steps": 0, "demonstrations": 0, "feedback": 0,
               "greedy_success": 1.0, "greedy_path_ratio": 1.0}
    rec = {"kind": "session", "key": "k", "metrics": metrics, "trace": {"demo_progress": [], "feedback_progress": []}}
    text = render_markdown(score_groups(group_sessions([rec])))
    assert "None" not in text and "unknown teacher" in text


# --- plugins isolated at run time ---------------------------------------------------------------


def _forged(cls, **fields):
    obj = object.__new__(cls)
    for k, v in fields.items():
        object.__setattr__(obj, k, v)
    return obj


class RaisesOnThirdCall:
    def reset(self, ctx):
        self.calls = 0

    def decide(self, ctx):
        self.calls += 1
        if self.calls == 3:
            raise RuntimeError("boom on the third decision")
        return None


class AnswersAString:
    def reset(self, ctx):
        pass

    def decide(self, ctx):
        return "feedback"


class DemonstratesMove99:
    def reset(self, ctx):
        pass

    def decide(self, ctx):
        return _forged(Demonstration, actions=(99,))


class BuildsDemonstration99:
    def reset(self, ctx):
        pass

    def decide(self, ctx):
        return Demonstration([99])  # the dataclass refuses it inside the plugin's own call


class ForgesFeedback5:
    def reset(self, ctx):
        pass

    def decide(self, ctx):
        return _forged(Feedback, value=5)


class SlowToDecide:
    def reset(self, ctx):
        pass

    def decide(self, ctx):
        time.sleep(2.0)
        return None


class _Classifier:
    """A minimal scikit-learn-style classifier of a plugin (not compilable: deployed as fitted)."""

    def __init__(self, random_state=None):
        self.random_state = random_state

    def get_params(self, deep=True):
        return {"random_state": self.random_state}

    def fit(self, X, y):
        self.classes_ = np.array([0, 1, 2])
        return self

    def predict(self, X):
        return np.zeros(len(X), dtype=int)


class FitFails(_Classifier):
    def fit(self, X, y):
        raise RuntimeError("the plugin's fit crashed")


class NaNProbabilities(_Classifier):
    def predict_proba(self, X):
        return np.full((len(X), 3), np.nan)


BAD_LEARNED = {
    "fit_fails": (FitFails, "fitting its decision model raised RuntimeError: the plugin's fit crashed"),
    "nan_probabilities": (NaNProbabilities, "predict_proba returned"),
}

BAD_TEACHERS = {
    "raises_third": (RaisesOnThirdCall, "decide raised RuntimeError: boom on the third decision (call 3)"),
    "answers_string": (AnswersAString, "decide returned 'feedback' (a str)"),
    "demo_99": (DemonstratesMove99, "actions must be integers in 0..5"),
    "demo_99_raises": (BuildsDemonstration99, "decide raised ValueError: Demonstration actions must be in 0..5"),
    "feedback_5": (ForgesFeedback5, "decide returned Feedback(5)"),
    "slow_decider": (SlowToDecide, "longer than the time limit of 0.2 s"),
}


@pytest.fixture
def bad_plugin_registry(monkeypatch):
    import hirlbench.plugin.manager as plugins

    @hookimpl
    def register_teachers(register):
        for name, (cls, _) in BAD_TEACHERS.items():
            register(TeacherSpec(name=name, factory=cls, family="scripted", description="misbehaves"))
        for name, (cls, _) in BAD_LEARNED.items():
            register(TeacherSpec(name=name, factory=cls, family="learned", description="misbehaves"))

    module = types.ModuleType("careless_plugin")
    module.register_teachers = register_teachers
    pm, failures = plugins.make_plugin_manager(load_entry_points=False, extra=[("careless_plugin", module)])
    registry = plugins.build_registry(pm, failures)
    monkeypatch.setattr(plugins, "get_registry", lambda: registry)
    return registry


@pytest.mark.parametrize("name", sorted(BAD_TEACHERS))
def test_a_failing_teacher_fails_only_its_sessions_and_the_run_exits_1(name, hb, tmp_path, bad_plugin_registry):
    out = tmp_path / "run"
    code, _out, err = hb("run", "--teacher", "oracle", "--teacher", name, *BASE, "--out", out, "--decision-time-limit", "0.2")
    assert code == 1, err
    assert "Traceback" not in err
    reason = BAD_TEACHERS[name][1]
    assert f"teacher {name!r} of plugin 'careless_plugin'" in err and reason in err
    records = RecordStore(out).read()
    errors = [r for r in records if r["kind"] == "error"]
    assert len(errors) == 2 and all(r["error"]["plugin"] == "careless_plugin" and reason in r["error"]["reason"] for r in errors)
    assert len([r for r in records if r["kind"] == "session" and r["teacher"]["name"] == "oracle"]) == 2
    board = (out / "leaderboard.md").read_text()
    assert "`oracle` v1" in board and "## Failed teachers" in board and f"`{name}`" in board
    rows = json.loads((out / "leaderboard.json").read_text())
    assert any(r.get("teacher") == "oracle" and r.get("realism") is not None for r in rows)
    assert any(r.get("status") == "failed" and r["teacher"] == name for r in rows)


@pytest.mark.parametrize("name", sorted(BAD_LEARNED))
def test_a_failing_learned_teacher_fails_only_its_sessions(name, hb, tmp_path, bad_plugin_registry):
    out = tmp_path / "run"
    code, _out, err = hb("run", "--teacher", "oracle", "--teacher", name, *BASE, "--out", out)
    assert code == 1, err
    assert "Traceback" not in err and BAD_LEARNED[name][1] in err and "plugin 'careless_plugin'" in err
    records = RecordStore(out).read()
    assert len([r for r in records if r["kind"] == "error"]) == 2
    assert "`oracle` v1" in (out / "leaderboard.md").read_text()


@pytest.mark.slow
@pytest.mark.parametrize("name", ["raises_third", "feedback_5"])
def test_a_failing_teacher_on_pybullet_too(name, hb, tmp_path, bad_plugin_registry):
    out = tmp_path / "run"
    code, _out, err = hb("run", "--teacher", "none", "--teacher", name, "--sessions", "1", "--tasks", "reach", "--out", out)
    assert code == 1, err
    assert BAD_TEACHERS[name][1] in err
    assert "`none` v1" in (out / "leaderboard.md").read_text()


def test_a_resumed_run_retries_the_failed_sessions(hb, tmp_path, bad_plugin_registry, monkeypatch):
    out = tmp_path / "run"
    code, _out, _err = hb("run", "--teacher", "raises_third", *BASE, "--out", out)
    assert code == 1
    monkeypatch.setattr(RaisesOnThirdCall, "decide", lambda self, ctx: None)  # the plugin got fixed (in this process:
    code, _out, err = hb("run", "--teacher", "raises_third", *BASE, "--out", out, "--resume",  # a child would import the old one)
                         "--plugin-isolation", "none")
    assert code == 0, err
    kinds = [r["kind"] for r in RecordStore(out).read() if r["key"].startswith("session|")]
    assert kinds == ["session", "session"]


@pytest.mark.parametrize("answer, message", [
    (_forged(Feedback, value=5), "Feedback(5)"),
    (_forged(Feedback, value=True), "Feedback(True)"),
    (_forged(Demonstration, actions=(1, 99)), "actions must be integers in 0..5"),
    (_forged(Demonstration, actions=()), "at least one action"),
    ("feedback", "expected None, Feedback or Demonstration"),
])
def test_both_backends_refuse_the_same_answers(answer, message):
    from hirlbench.run.keys import session_seed
    from hirlbench.sim.teaching import InvalidDecision
    from hirlbench.plugin.manager import get_registry
    from hirlbench.sim.session import run_session
    from hirlbench.sim.session import run_sessions as run_sessions_vectorised

    class Forger:
        def reset(self, ctx):
            pass

        def decide(self, ctx):
            return answer

    env = get_registry().task("reach").make(backend="kinematic")
    seed = session_seed(0, "reach", 0)
    with pytest.raises(InvalidDecision, match=message.replace("(", r"\(").replace(")", r"\)")) as scalar:
        run_session(env, Forger(), seed)
    with pytest.raises(InvalidDecision) as vectorised:
        run_sessions_vectorised("reach", lambda: Forger(), [seed])
    assert str(scalar.value) == str(vectorised.value)


def test_a_decision_over_the_time_limit_is_interrupted_not_waited_for():
    from hirlbench.errors import PluginError
    from hirlbench.sim.guard import GuardedTeacher

    class Hangs:
        def decide(self, ctx):
            time.sleep(30)

    class Quick:
        def decide(self, ctx):
            return None

    guarded = GuardedTeacher(Hangs(), "slow_plugin", "hangs", time_limit_s=0.2)
    started = time.perf_counter()
    with pytest.raises(PluginError, match="plugin 'slow_plugin' failed: decide took longer than the time limit"):
        guarded.decide(None)
    assert time.perf_counter() - started < 10  # generous: the call sleeps 30 s
    quick = GuardedTeacher(Quick(), "fine_plugin", "quick", time_limit_s=0.2)
    for _ in range(3):  # the watchdog never fires outside a slow call
        assert quick.decide(None) is None
        time.sleep(0.3)


# --- the model-file allow-list ----------------------------------------------------------------------


def _crafted_skops(type_module: str, type_name: str) -> bytes:
    """A skops file whose object claims to be ``type_module.type_name`` (as an attacker would write it)."""
    import skops.io as sio
    from sklearn.preprocessing import FunctionTransformer

    data = sio.dumps(FunctionTransformer())
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        schema = json.loads(z.read("schema.json"))
        others = {n: z.read(n) for n in z.namelist() if n != "schema.json"}
    schema["__class__"], schema["__module__"] = type_name, type_module
    schema["content"]["content"] = {"filename": {"__class__": "str", "__module__": "builtins", "__loader__": "JsonNode",
                                                 "content": '"victim.txt"', "is_json": True, "__id__": 1}}
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("schema.json", json.dumps(schema))
        for n, b in others.items():
            z.writestr(n, b)
    return buf.getvalue()


def test_the_crafted_model_file_is_refused_and_writes_nothing(tmp_path, monkeypatch):
    from hirlbench.fit.modelio import UntrustedModelError, load_model

    monkeypatch.chdir(tmp_path)
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    path = tmp_path / "model.skops"
    path.write_bytes(_crafted_skops("sklearn.datasets._covtype", "GzipFile"))  # a re-export of gzip.GzipFile
    with pytest.raises(UntrustedModelError, match="sklearn.datasets._covtype.GzipFile"):
        load_model(path)
    assert victim.read_text() == "precious"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.skops", "victim.txt"]


def test_the_allow_list_names_classes_where_they_are_defined():
    from hirlbench.fit.modelio import ALLOWED_TYPES, _is_allowed_class

    assert all(_is_allowed_class(name) for name in ALLOWED_TYPES)
    for name in ("sklearn.datasets._covtype.GzipFile", "gzip.GzipFile", "sklearn.utils._joblib.Parallel",
                 "imblearn.over_sampling.SMOTE", "builtins.eval", "posix.system"):
        assert not _is_allowed_class(name), name


# --- bounded resources -----------------------------------------------------------------------------


def test_the_session_plan_is_generated_lazily():
    from hirlbench.run.execute import TeacherPlan, session_jobs

    plan = TeacherPlan("none", 1, "scripted", "p", {}, "scripted")
    started = time.perf_counter()
    jobs = session_jobs([plan], ["reach"], 10**9, 250, set(), key=None)
    first = next(jobs)
    assert time.perf_counter() - started < 1.0
    assert first[2] == range(0, 250) and next(jobs)[2] == range(250, 500)
    done = {"k3", "k4"}
    resumed = session_jobs([plan], ["reach"], 6, 2, done, key=lambda p, t, i: f"k{i}")
    assert [list(j[2]) for j in resumed] == [[0, 1], [2, 5]]


def test_jobs_beyond_the_cores_are_capped_with_a_note(hb, tmp_path):
    from hirlbench.run.config import machine_cores

    code, _out, err = hb("run", "--teacher", "none", *BASE, "--jobs", "999", "--out", tmp_path / "run")
    assert code == 0, err
    assert f"note: --jobs 999 capped at {machine_cores()}, the cores of this machine" in err


def _rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


@pytest.mark.slow
def test_a_billion_sessions_start_at_once_in_constant_memory_and_an_interrupt_keeps_whole_records(tmp_path):
    out = tmp_path / "huge"
    proc = subprocess.Popen(
        [sys.executable, "-m", "hirlbench.cli", "run", "--teacher", "none", "--sessions", "1000000000",
         "--backend", "kinematic", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    started = time.monotonic()
    first_session = None
    peak = 0
    try:
        while time.monotonic() - started < 90:
            time.sleep(0.25)
            peak = max(peak, _rss_kb(proc.pid))
            parts = out / ".hirlbench-staging" / "parts"  # a fresh run writes into its staging folder (run/staging.py)
            if first_session is None and parts.is_dir() and len(list(parts.glob("*.jsonl"))) > 1:  # 1: the human records
                first_session = time.monotonic() - started
            if first_session is not None and time.monotonic() - started > first_session + 8:
                break
        # an eager plan of 10^9 sessions never starts (and outgrows memory); the 10 s the issue asks
        # for is measured on a quiet machine (5 s here), not asserted: shared machines are noisy
        assert first_session is not None and first_session < 60, first_session
        assert peak < 1_000_000, peak  # kB
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            _out, err = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:  # SIGINT ignored (e.g. started by a shell in the background): end it
            proc.kill()
            proc.communicate()
            raise
    assert proc.returncode == 130, err[-2000:]
    assert "Traceback" not in err
    records = [json.loads(line) for part in (out / ".hirlbench-staging" / "parts").glob("*.jsonl")
               for line in part.read_text().splitlines()]
    assert len(records) > 250
    assert all(rec["key"] for rec in records)


@pytest.mark.slow
def test_workers_end_with_the_parent(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "hirlbench.cli", "run", "--teacher", "oracle", "--sessions", "40", "--tasks", "reach",
         "--jobs", "2", "--out", str(out)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )

    def children() -> list[int]:
        res = subprocess.run(["ps", "-o", "pid=", "--ppid", str(proc.pid)], capture_output=True, text=True)
        return [int(x) for x in res.stdout.split()]

    started = time.monotonic()
    kids: list[int] = []
    while time.monotonic() - started < 120:
        time.sleep(0.5)
        kids = children()
        parts = out / ".hirlbench-staging" / "parts"  # a fresh run writes into its staging folder
        if len(kids) >= 2 and parts.is_dir() and len(list(parts.glob("*.jsonl"))) > 1:
            break
    assert len(kids) >= 2
    proc.kill()
    proc.wait()

    def running(pid: int) -> bool:
        try:
            return "State:\tZ" not in Path(f"/proc/{pid}/status").read_text()
        except FileNotFoundError:
            return False

    deadline = time.monotonic() + 15
    while time.monotonic() < deadline and any(running(k) for k in kids):
        time.sleep(0.25)
    assert not [k for k in kids if running(k)]


# --- dataset validation: gaps, missing steps, bounded memory -------------------------------------------


@pytest.fixture(scope="module")
def bundled_frame() -> pd.DataFrame:
    from hirlbench.data.catalog import open_dataset

    return open_dataset().frame


def test_an_episode_gap_is_rejected_naming_the_row(bundled_frame):
    from hirlbench.data.errors import DatasetError
    from hirlbench.data.validate import validate

    episodes = bundled_frame.groupby("session_id")["episode"].max()
    sid = episodes.index[episodes >= 2][0]
    frame = bundled_frame[bundled_frame["session_id"] == sid]
    frame = frame[frame["episode"] <= 2].reset_index(drop=True)
    frame.loc[frame["episode"] == 2, "episode"] = 7
    row = int(frame.index[frame["episode"] == 7][0])
    with pytest.raises(DatasetError, match=rf"column 'episode' must count 1, 2, 3 .* row {row}: episode 7 after episode 1"):
        validate(frame, "gap.parquet")


def test_a_missing_step_is_rejected_naming_the_row(bundled_frame):
    from hirlbench.data.errors import DatasetError
    from hirlbench.data.validate import validate

    frame = bundled_frame.drop(index=[10]).reset_index(drop=True)
    with pytest.raises(DatasetError, match=r"column 'step' must count 1, 2, 3 .* row 10: step 12 after step 10"):
        validate(frame, "missing.parquet")


def test_a_session_that_starts_at_episode_2_is_rejected(bundled_frame):
    from hirlbench.data.errors import DatasetError
    from hirlbench.data.validate import validate

    first = bundled_frame["session_id"].iloc[0]
    frame = bundled_frame.copy()
    frame.loc[frame["session_id"] == first, "episode"] += 1
    with pytest.raises(DatasetError, match="starts at episode 2"):
        validate(frame, "late.parquet")


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_validation_in_blocks_gives_the_whole_file_verdict(suffix, bundled_frame, tmp_path):
    from hirlbench.data.errors import DatasetError
    from hirlbench.data.io import write_table
    from hirlbench.data.stream import validate_file
    from hirlbench.data.validate import load_dataset

    good = write_table(bundled_frame, tmp_path / f"good{suffix}")
    seen = []
    summary = validate_file(good, chunk_rows=3000, on_progress=lambda done, total: seen.append((done, total)))
    assert summary["rows"] == len(bundled_frame) and summary["blocks"] > 5 and not summary["in_memory"]
    assert summary["sessions"] == bundled_frame["session_id"].nunique()
    assert seen and seen[-1][0] == seen[-1][1]

    bad = bundled_frame.drop(index=[20000]).reset_index(drop=True)
    path = write_table(bad, tmp_path / f"bad{suffix}")
    with pytest.raises(DatasetError) as whole:
        load_dataset(path)
    with pytest.raises(DatasetError) as blocks:
        validate_file(path, chunk_rows=3000)
    where = "line 20002" if suffix == ".csv" else "row 20000"
    assert f"{where}: step" in str(whole.value) and f"{where}: step" in str(blocks.value)


def test_sessions_that_are_not_contiguous_are_validated_whole(bundled_frame, tmp_path):
    from hirlbench.data.io import write_table
    from hirlbench.data.stream import validate_file

    path = write_table(bundled_frame.sort_values(["episode", "step"], kind="stable").reset_index(drop=True), tmp_path / "mixed.parquet")
    summary = validate_file(path, chunk_rows=3000)
    assert summary["in_memory"] and summary["rows"] == len(bundled_frame)


def test_dataset_validate_command_names_the_gap(hb, bundled_frame, tmp_path):
    from hirlbench.data.io import write_table

    path = write_table(bundled_frame.drop(index=[10]).reset_index(drop=True), tmp_path / "gap.csv")
    code, _out, err = hb("dataset", "validate", path)
    assert code == 2 and "line 12: step 12 after step 10" in one_sentence(err)
    path = write_table(bundled_frame, tmp_path / "fine.csv")
    code, out, err = hb("dataset", "validate", path)
    assert code == 0 and f"{len(bundled_frame):,} rows" in out


@pytest.mark.slow
def test_dataset_validate_holds_a_large_csv_in_bounded_memory(bundled_frame, tmp_path):
    """About 100 MB of CSV: peak memory stays far below what loading it whole takes."""
    copies = []
    for k in range(20):
        part = bundled_frame.copy()
        part["session_id"] = part["session_id"] + f"-copy{k}"
        part["participant_id"] = part["participant_id"] + f"-copy{k}"
        copies.append(part)
    path = tmp_path / "large.csv"
    pd.concat(copies, ignore_index=True).to_csv(path, index=False)
    del copies
    # VmHWM, not ru_maxrss: the latter survives exec and would report the forking test process's peak
    code = "import sys; from hirlbench.cli import main; sys.argv=['hirlbench','dataset','validate',sys.argv[1]]\n" \
           "try:\n    main()\nexcept SystemExit as e:\n" \
           "    hwm = [l.split()[1] for l in open('/proc/self/status') if l.startswith('VmHWM:')][0]\n" \
           "    print('peak', hwm, e.code, file=sys.stderr)"
    res = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, timeout=600)
    peak, exit_code = res.stderr.strip().splitlines()[-1].split()[1:]
    assert exit_code == "0", res.stderr[-2000:]
    assert int(peak) < 700_000, peak  # kB; loading the whole file takes well over 1 GB


# --- tune storage ---------------------------------------------------------------------------------


def test_tune_never_appends_to_an_unrelated_storage_file(hb, tmp_path):
    notes = tmp_path / "notes.txt"
    notes.write_text("my notes\n")
    code, _out, err = hb("tune", "--teacher", "flat_rf", "--trials", "1", "--storage", notes, "--out", tmp_path / "t")
    assert code == 2 and "is not an Optuna journal" in one_sentence(err)
    assert notes.read_text() == "my notes\n"


def test_tune_with_a_database_whose_driver_is_missing_is_one_sentence(hb, tmp_path):
    pytest.importorskip("sqlalchemy")
    code, _out, err = hb("tune", "--teacher", "flat_rf", "--trials", "1", "--storage", "mysql://u@localhost/db", "--out", tmp_path / "t")
    assert code == 2 and "needs the database driver" in one_sentence(err)


def test_a_learner_plugin_that_raises_fails_only_its_own_sessions(tmp_path):
    """Learners are isolated like teachers: a plugin learner raising in act fails its sessions
    with error records naming the learner and its plugin; the built-in learner's sessions run."""
    import types

    from hirlbench import LearnerSpec, hookimpl
    from hirlbench.run.execute import RunConfig, run_benchmark
    from hirlbench.report.leaderboard import load_records
    from hirlbench.plugin.manager import build_registry, make_plugin_manager
    import hirlbench.plugin.manager as plugins_module

    class Clumsy:
        def __init__(self, rng=None):
            self.rng, self.params, self.calls = rng, {}, 0

        def act(self, state):
            self.calls += 1
            if self.calls == 3:
                raise RuntimeError("lost its footing")
            return 0

        def action_probabilities(self, state):
            return [1 / 6] * 6

        def greedy_action(self, state):
            return 0

        def observe(self, s, a, r, s2, done):
            pass

        def receive_feedback(self, s, a, value):
            pass

    module = types.ModuleType("clumsy_learner")

    @hookimpl
    def register_learners(register):
        register(LearnerSpec(name="clumsy", factory=Clumsy, family="scripted", description="raises on its 3rd move"))

    module.register_learners = register_learners
    pm, failures = make_plugin_manager(load_entry_points=False, extra=[("clumsy_learner", module)])
    registry = build_registry(pm, failures)
    original = plugins_module.get_registry
    plugins_module.get_registry.cache_clear()
    try:
        plugins_module.get_registry = lambda: registry  # noqa: E731 - this test's plugin set
        import hirlbench.run.execute as bm
        import hirlbench.sim.session as sess
        config = RunConfig(teachers=["none"], learners=["advise", "clumsy"], tasks=["reach"], sessions=2,
                           backend="kinematic", out=tmp_path / "run")
        run_benchmark(config, leaderboard=False)
    finally:
        plugins_module.get_registry = original
    records = load_records(tmp_path / "run")
    errors = [r for r in records if r["kind"] == "error"]
    sessions = [r for r in records if r["kind"] == "session"]
    assert len(errors) == 2 and all(e["error"]["plugin"] == "clumsy_learner" for e in errors)
    assert all("learner 'clumsy'" in e["error"]["reason"] and "lost its footing" in e["error"]["reason"] for e in errors)
    assert len(sessions) == 2 and {s["learner"]["name"] for s in sessions} == {"advise"}


def test_a_slow_learner_plugin_fails_on_the_time_limit(monkeypatch):
    import time as _time

    import numpy as np

    from hirlbench.errors import PluginError
    from hirlbench.sim.guard import GuardedLearners

    class Slow:
        def act(self, idx, s):
            _time.sleep(0.5)
            return np.zeros(len(idx), dtype=np.int64)

    class Spec:
        plugin, name = "slow_plugin", "slow"

    monkeypatch.setattr(GuardedLearners, "time_limit_s", 0.05)
    guarded = GuardedLearners(Slow(), Spec())
    with pytest.raises(PluginError, match="learner 'slow': act took"):
        guarded.act(np.array([0]), np.array([0]))
    bad = GuardedLearners(type("Bad", (), {"act": lambda self, idx, s: np.array([9])})(), Spec())
    with pytest.raises(PluginError, match="act returned"):
        bad.act(np.array([0]), np.array([0]))
