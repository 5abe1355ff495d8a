"""Issue 25: nothing lost under any mistake or fault.

Each kind of the probe has tests here: (1) the previous records stay byte-identical until a new
run has finished or been refused; (2) OS errors are one sentence (exit 2 for a path, 1 for a fault
during the run), nothing half-written, and ``--resume`` completes after space is freed; (3) inputs
that overflow the parser; (4) plugins that cannot end, hang or falsify a run; (6) model-file
limits; (7) the smaller ones. A hypothesis property test drives ``run`` / ``dataset validate`` /
``evaluate`` with generated bad options and files, and a fault-injection test fails writes at
random points of a run.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from hirlbench.run.records import RecordStore

BASE = ["--sessions", "2", "--backend", "kinematic", "--tasks", "reach"]


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` with its bytes (the lock file's holder text aside)."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and p.name != ".hirlbench.lock"}


def results_of(folder: Path) -> dict[str, bytes]:
    """The run's results: the snapshot without a staging folder of an interrupted run."""
    return {k: v for k, v in snapshot(folder).items() if not k.startswith(".hirlbench-staging")}


def _caller(capture, monkeypatch):
    def call(*args):
        from hirlbench.cli import main

        monkeypatch.setattr(sys, "argv", ["hirlbench", *map(str, args)])
        code = 0
        try:
            main()
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        out, err = capture.readouterr()
        return code, out, err

    return call


@pytest.fixture
def hb(capsys, monkeypatch):
    """Call ``hirlbench ARGS`` in this process through ``main()``: (exit code, stdout, stderr)."""
    return _caller(capsys, monkeypatch)


@pytest.fixture
def hbfd(capfd, monkeypatch):
    """:func:`hb`, capturing file descriptors 1 and 2 (what child processes and C code print too)."""
    return _caller(capfd, monkeypatch)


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
        capture_output=True, text=True, timeout=900,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    return out


@pytest.fixture
def previous(reference, tmp_path) -> Path:
    """A copy of the reference run folder to make mistakes against."""
    folder = tmp_path / "previous"
    shutil.copytree(reference, folder)
    return folder


# --- (1) the previous records are kept until the new run has finished or been refused --------------


@pytest.mark.parametrize("args, expected", [
    (["--sessions", str(10**30)], "--sessions"),
    (["--tasks", "reach,reach"], "--tasks names 'reach' twice"),
])
def test_a_refused_option_leaves_the_previous_folder_byte_identical(args, expected, hb, previous):
    before = snapshot(previous)
    code, _out, err = hb("run", "--teacher", "none", *BASE, *args, "--out", previous)
    assert code == 2, err
    assert expected in one_sentence(err)
    assert snapshot(previous) == before


def test_the_library_refuses_duplicates_and_overflowing_sizes_before_touching_anything(previous):
    from hirlbench.run.execute import RunConfig, RunConfigError, run_benchmark

    before = snapshot(previous)
    for bad in (dict(sessions=10**30), dict(tasks=["reach", "reach"]), dict(teachers=["none", "none"]),
                dict(folds=10**30)):
        config = RunConfig(**{"teachers": ["none"], "tasks": ["reach"], "sessions": 2, "backend": "kinematic",
                              "out": previous, **bad})
        with pytest.raises(RunConfigError):
            run_benchmark(config)
    assert snapshot(previous) == before


def test_an_interrupted_fresh_run_keeps_the_previous_results_and_resume_finishes_it(hb, previous, monkeypatch):
    """Ctrl-C in the middle of a run without --resume: the old records and leaderboard are untouched;
    --resume continues the interrupted run and swaps it in whole."""
    import hirlbench.run.execute as run_module

    before = snapshot(previous)
    real = run_module.run_chunk
    calls = []

    def interrupted(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:  # the second job: the first one's records are written (staged)
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(run_module, "run_chunk", interrupted)
    code, _out, err = hb("run", "--teacher", "none", "--teacher", "persona", *BASE, "--out", previous)
    assert code == 130, err
    assert "previous results are unchanged" in err, repr(err)
    assert results_of(previous) == before  # records.jsonl, leaderboard, figures: byte-identical
    assert (previous / ".hirlbench-staging" / "parts").is_dir()  # the finished job is kept for --resume
    monkeypatch.setattr(run_module, "run_chunk", real)
    code, _out, err = hb("run", "--teacher", "none", "--teacher", "persona", *BASE, "--out", previous, "--resume")
    assert code == 0, err
    assert "1 already done" in err or "2 already done" in err
    teachers = {r["teacher"]["name"] for r in RecordStore(previous).read() if r["kind"] == "session"}
    assert teachers == {"none", "persona"}  # the new run replaced the old one (oracle) whole
    assert not (previous / ".hirlbench-staging").exists()
    assert "`persona`" in (previous / "leaderboard.md").read_text() and "`oracle`" not in (previous / "leaderboard.md").read_text()


def test_a_swap_interrupted_by_a_kill_is_finished_by_the_next_run(hb, previous, monkeypatch):
    import hirlbench.run.staging as staging

    real = staging._finish_swap
    monkeypatch.setattr(staging, "_finish_swap", lambda out: (_ for _ in ()).throw(KeyboardInterrupt()))
    code, _out, _err = hb("run", "--teacher", "none", *BASE, "--out", previous)
    assert code == 130
    assert (previous / staging.SWAP_JOURNAL).is_file()  # killed with the journal written, nothing moved
    monkeypatch.setattr(staging, "_finish_swap", real)
    code, _out, err = hb("run", "--teacher", "none", *BASE, "--out", previous, "--resume")
    assert code == 0, err
    assert "0 sessions run, 2 already done" in err  # the swapped-in run was complete: nothing is run again
    assert not (previous / staging.SWAP_JOURNAL).exists() and not (previous / staging.STAGING_NAME).exists()
    teachers = {r["teacher"]["name"] for r in RecordStore(previous).read() if r["kind"] == "session"}
    assert teachers == {"none"}


# --- (2) OS errors: one sentence, nothing half-written, --resume completes ---------------------------


def _failing_writes(monkeypatch, fail_at: int, err: int = errno.ENOSPC):
    """Make the ``fail_at``-th atomic write (0-based) of this process raise ``OSError(err)`` half-way."""
    import contextlib

    import hirlbench.run.records as results

    real = results.atomic_open
    count = {"n": 0}

    @contextlib.contextmanager
    def atomic_open(path):
        n = count["n"]
        count["n"] += 1
        with real(path) as fh:
            if n == fail_at:
                fh.write(b"{\"half")
                raise OSError(err, os.strerror(err), str(path))
            yield fh

    monkeypatch.setattr(results, "atomic_open", atomic_open)
    return count


def _count_writes(monkeypatch, hb, *args) -> int:
    count = _failing_writes(monkeypatch, -1)
    code, _out, err = hb(*args)
    assert code == 0, err
    return count["n"]


@pytest.mark.parametrize("which", ["first", "middle", "last"])
def test_a_full_disk_during_a_run_is_one_sentence_and_resume_completes(which, hb, previous, tmp_path, monkeypatch):
    args = ["run", "--teacher", "none", "--teacher", "persona", *BASE]
    clean = tmp_path / "clean"
    shutil.copytree(previous, clean)  # the same run on a copy of the folder: its writes, counted
    n = _count_writes(monkeypatch, hb, *args, "--out", clean)
    before = snapshot(previous)
    _failing_writes(monkeypatch, {"first": 0, "middle": n // 2, "last": n - 1}[which])
    code, _out, err = hb(*args, "--out", previous)
    assert code == 1, err
    assert "No space left on device" in one_sentence(err) and "--resume" in err
    assert results_of(previous) == before
    monkeypatch.undo()
    code, _out, err = hb(*args, "--out", previous, "--resume")
    assert code == 0, err
    assert json.loads((previous / "leaderboard.json").read_text()) == json.loads((clean / "leaderboard.json").read_text())


def test_a_file_size_limit_is_one_sentence_exit_1_and_resume_completes(tmp_path, reference):
    import resource

    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "hirlbench.cli", "run", "--teacher", "none", *BASE, "--out", str(out)]

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (4000, 4000))

    res = subprocess.run(cmd, capture_output=True, text=True, timeout=900, preexec_fn=limit)
    assert res.returncode == 1, res.stderr[-2000:]
    assert "File too large" in one_sentence(res.stderr)
    assert not (out / "records.jsonl").exists()
    res = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-2000:]
    assert (out / "leaderboard.md").is_file()


def test_dataset_generate_on_a_full_disk_leaves_no_data_file_without_its_card(hb, tmp_path, monkeypatch):
    out = tmp_path / "gen"
    _failing_writes(monkeypatch, 1)  # the data file is written, the datacard is not
    code, _out, err = hb("dataset", "generate", "--participants", "1", "--tasks", "reach", "--backend", "kinematic",
                         "--out", out)
    assert code == 1, err
    assert "No space left on device" in one_sentence(err)
    assert not out.exists() or sorted(p.name for p in out.iterdir()) == []


@pytest.mark.parametrize("command", [
    ["run", "--teacher", "none", *BASE, "--out"],
    ["dataset", "generate", "--participants", "1", "--out"],
    ["tune", "--teacher", "flat_rf", "--trials", "1", "--out"],
    ["teach", "--port", "0", "--out"],
])
def test_a_dangling_symlink_out_is_one_sentence(command, hb, tmp_path):
    link = tmp_path / "dangling"
    os.symlink(tmp_path / "nowhere" / "x", link)
    code, _out, err = hb(*command, link)
    assert code == 2, err
    assert "is a symbolic link to" in one_sentence(err)


def test_a_read_only_out_for_teach_is_refused_like_for_run(hb, tmp_path, monkeypatch):
    import hirlbench.run.outdir as outdir

    real = os.statvfs

    class ReadOnly:
        def __init__(self, st):
            self.f_flag = st.f_flag | os.ST_RDONLY

    monkeypatch.setattr(outdir.os, "statvfs", lambda p: ReadOnly(real(p)))
    code, _out, err = hb("teach", "--port", "0", "--out", tmp_path / "study")
    assert code == 2, err
    assert "read-only filesystem" in one_sentence(err)
    assert not (tmp_path / "study").exists()


def test_os_error_sentences_tell_a_fault_from_a_mistaken_path():
    from hirlbench.errors import os_error_sentence

    text, code = os_error_sentence(OSError(errno.ENOSPC, "No space left on device", "/x/records.jsonl"), "run")
    assert code == 1 and "'/x/records.jsonl'" in text and "--resume" in text
    text, code = os_error_sentence(OSError(errno.EFBIG, "File too large", "/x/a"), "leaderboard")
    assert code == 1 and "--resume" not in text
    text, code = os_error_sentence(FileExistsError(errno.EEXIST, "File exists", "/x/y"), "run")
    assert code == 2 and "'/x/y'" in text


# --- (3) inputs that overflow the parser ---------------------------------------------------------


@pytest.mark.parametrize("text, expected", [
    ("[" * 100_000 + "]" * 100_000, "nests 100000 levels deep"),
    ('{"a":' * 100_000 + "1" + "}" * 100_000, "nests 100000 levels deep"),
    ('{"n_estimators": ' + "9" * 5000 + "}", "an integer of 5000 digits"),
])
@pytest.mark.parametrize("command", ["run", "evaluate"])
def test_params_that_overflow_the_parser_are_one_sentence(text, expected, command, hb, previous, tmp_path):
    path = tmp_path / "params.json"
    path.write_text(text)
    before = snapshot(previous)
    args = ["run", "--teacher", "flat_rf", *BASE, "--out", previous] if command == "run" else ["evaluate", "--teacher", "flat_rf"]
    code, _out, err = hb(*args, "--params", path)
    assert code == 2, err
    assert expected in one_sentence(err)
    assert snapshot(previous) == before


def test_params_that_are_a_fifo_are_refused_without_blocking(hb, tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    code, _out, err = hb("run", "--teacher", "none", *BASE, "--out", tmp_path / "run", "--params", fifo)
    assert code == 2, err
    assert "is a pipe, not a JSON file" in one_sentence(err)
    assert not (tmp_path / "run").exists()


def test_tune_storage_in_a_missing_folder_is_one_sentence(hb, tmp_path):
    code, _out, err = hb("tune", "--teacher", "flat_rf", "--trials", "1", "--out", tmp_path / "t",
                         "--storage", f"sqlite:///{tmp_path}/missing/dir/x.db")
    assert code == 2, err
    assert "does not exist" in one_sentence(err)


@pytest.mark.parametrize("field, value, expected", [
    ("trace", "oops", "trace is a str, not an object"),
    ("trace.feedback_progress", ["a"], "trace.feedback_progress holds 'a', not a number"),
    ("metrics", [1], "metrics is a list, not an object"),
    ("metrics.feedback", "many", "metrics.feedback is 'many', not a number"),
    ("teacher", "x", "field teacher is a str, not an object"),
])
def test_a_hand_edited_record_of_the_wrong_shape_is_refused_naming_file_line_and_field(field, value, expected, hb, previous):
    lines = (previous / "records.jsonl").read_text().splitlines()
    at = next(i for i, line in enumerate(lines) if json.loads(line)["kind"] == "session")
    rec = json.loads(lines[at])
    head, _, tail = field.partition(".")
    if tail:
        rec[head][tail] = value
    else:
        rec[head] = value
    lines[at] = json.dumps(rec, sort_keys=True)
    (previous / "records.jsonl").write_text("\n".join(lines) + "\n")
    before = snapshot(previous)
    code, _out, err = hb("leaderboard", previous)
    assert code == 2, err
    sentence = one_sentence(err)
    assert f"records.jsonl: line {at + 1}" in sentence and expected in sentence
    code, _out, err = hb("run", "--teacher", "none", "--teacher", "oracle", *BASE, "--out", previous, "--resume")
    assert code == 2 and expected in one_sentence(err)
    assert snapshot(previous) == before


@pytest.mark.parametrize("args, expected", [
    (["dataset", "generate", "--participants", str(10**30), "--out", "x"], "--participants"),
    (["tasks", "check", "--moves", str(10**30)], "--moves"),
])
def test_huge_sizes_are_refused_by_the_option_parser(args, expected, hb):
    code, _out, err = hb(*args)
    assert code == 2, err
    assert expected in one_sentence(err)


# --- (4) plugins cannot end, hang or falsify a run ------------------------------------------------


class _Misbehaves:
    """A plugin teacher that answers the first two decisions and misbehaves on the third."""

    def reset(self, ctx):
        self.calls = 0

    def decide(self, ctx):
        self.calls += 1
        if self.calls < 3:
            return None
        return self.misbehave()


class ExitsThree(_Misbehaves):
    def misbehave(self):
        sys.exit(3)


class HardExit(_Misbehaves):
    def misbehave(self):
        os._exit(0)


class OwnInterrupt(_Misbehaves):
    def misbehave(self):
        raise KeyboardInterrupt


class BusyInC(_Misbehaves):
    def misbehave(self):
        return sum(range(10**12))  # one C call: no bytecode boundary for a signal handler to run at


class TellsItsPid(_Misbehaves):
    def misbehave(self):
        raise RuntimeError(f"pid {os.getpid()}")


class Prints:
    def reset(self, ctx):
        print("hello from the plugin's reset")

    def decide(self, ctx):
        print("hello from the plugin's decide")
        return None


MISBEHAVING = {
    "exits_three": (ExitsThree, "decide called sys.exit(3) (call 3)"),
    "hard_exit": (HardExit, "its process exited with code 0 (call 3)"),
    "own_interrupt": (OwnInterrupt, "decide raised KeyboardInterrupt (call 3)"),
    "busy_in_c": (BusyInC, "decide took longer than the time limit of 0.5 s (call 3); its process was stopped"),
    "tells_its_pid": (TellsItsPid, "decide raised RuntimeError: pid"),
    "prints": (Prints, None),
}


@pytest.fixture
def misbehaving_registry(monkeypatch):
    import types

    import hirlbench.plugin.manager as manager
    from hirlbench import TeacherSpec, hookimpl

    @hookimpl
    def register_teachers(register):
        for name, (cls, _) in MISBEHAVING.items():
            register(TeacherSpec(name=name, factory=cls, family="scripted", description="misbehaves"))

    module = types.ModuleType("careless_plugin")
    module.register_teachers = register_teachers
    pm, failures = manager.make_plugin_manager(load_entry_points=False, extra=[("careless_plugin", module)])
    registry = manager.build_registry(pm, failures)
    monkeypatch.setattr(manager, "get_registry", lambda: registry)
    return registry


@pytest.mark.parametrize("name", ["exits_three", "hard_exit", "own_interrupt", "busy_in_c", "tells_its_pid"])
def test_a_plugin_teacher_in_its_own_process_cannot_end_or_hang_the_run(name, hb, tmp_path, misbehaving_registry):
    out = tmp_path / "run"
    code, _out, err = hb("run", "--teacher", "none", "--teacher", name, *BASE, "--out", out, "--decision-time-limit", "0.5")
    assert code == 1, err  # a plugin failure: the run finished, the others' sessions ran
    assert "Traceback" not in err
    reason = MISBEHAVING[name][1]
    assert f"teacher {name!r} of plugin 'careless_plugin'" in err and reason in err
    records = RecordStore(out).read()
    assert len([r for r in records if r["kind"] == "error"]) == 2
    assert len([r for r in records if r["kind"] == "session" and r["teacher"]["name"] == "none"]) == 2
    assert f"`{name}`" in (out / "leaderboard.md").read_text()
    if name == "tells_its_pid":  # it really ran elsewhere
        pid = int(next(r for r in records if r["kind"] == "error")["error"]["reason"].split("pid ")[1].split()[0])
        assert pid != os.getpid()


@pytest.mark.parametrize("name, reason", [
    ("exits_three", "decide called sys.exit(3) (call 3)"),
    ("own_interrupt", "decide raised KeyboardInterrupt (the plugin's own, not a Ctrl-C) (call 3)"),
])
def test_in_process_too_sys_exit_and_a_plugins_own_interrupt_are_plugin_failures(name, reason, hb, tmp_path,
                                                                                 misbehaving_registry):
    out = tmp_path / "run"
    code, _out, err = hb("run", "--teacher", "none", "--teacher", name, *BASE, "--out", out, "--plugin-isolation", "none")
    assert code == 1, err
    assert reason in err
    assert (out / "leaderboard.md").is_file()


@pytest.mark.parametrize("isolation", ["auto", "none"])
def test_a_printing_plugin_cannot_corrupt_run_json(isolation, hbfd, tmp_path, misbehaving_registry):
    code, out, err = hbfd("run", "--teacher", "prints", *BASE, "--out", tmp_path / "run", "--json",
                          "--plugin-isolation", isolation)
    assert code == 0, err
    summary = json.loads(out)  # stdout is the one JSON object
    assert summary["sessions_run"] == 2
    assert "hello from the plugin's decide" in err  # the prints went to stderr


@pytest.mark.slow
def test_an_isolated_teacher_gives_the_records_it_gives_in_process(hb, tmp_path):
    """Contexts are proxied, the rng copied once: process isolation never changes a number."""
    def sessions(isolation):
        out = tmp_path / isolation
        code, _out, err = hb("run", "--teacher", "oracle", "--teacher", "persona", *BASE, "--out", out,
                             "--plugin-isolation", isolation)
        assert code == 0, err
        return {r["key"]: (r["metrics"], r["trace"], r["content_sources"]) for r in RecordStore(out).read()
                if r["kind"] == "session"}

    assert sessions("process") == sessions("none")


def test_isolation_is_on_by_default_for_plugins_not_built_in(misbehaving_registry):
    from hirlbench.plugin.manager import get_registry
    from hirlbench.sim.isolation import isolation_for

    reg = get_registry()
    assert isolation_for(reg.teacher("exits_three")) is True
    assert isolation_for(reg.teacher("oracle")) is False
    assert isolation_for(reg.teacher("oracle"), "process") is True
    assert isolation_for(reg.teacher("exits_three"), "none") is False


class _LearnerMisbehaves:
    """A plugin learner (the scalar contract) that moves on its first two ``act`` calls and misbehaves on the third."""

    def __init__(self, rng=None):
        self.rng, self.params, self.calls = rng, {}, 0

    def act(self, s):
        self.calls += 1
        return 0 if self.calls < 3 else self.misbehave()

    def action_probabilities(self, s):
        return [1 / 6] * 6

    def greedy_action(self, s):
        return 0

    def observe(self, s, a, r, s2, done):
        pass

    def receive_feedback(self, s, a, value):
        pass


class LearnerExitsThree(_LearnerMisbehaves):
    def misbehave(self):
        sys.exit(3)


class LearnerHardExit(_LearnerMisbehaves):
    def misbehave(self):
        os._exit(0)


class LearnerOwnInterrupt(_LearnerMisbehaves):
    def misbehave(self):
        raise KeyboardInterrupt


class LearnerHangs(_LearnerMisbehaves):
    def misbehave(self):
        import time

        time.sleep(60)  # Python code: the child's own watchdog interrupts it


class LearnerBusyInC(_LearnerMisbehaves):
    def misbehave(self):
        return sum(range(10**12))  # one C call: only the run's process can stop it (it kills the child)


class LearnerTellsItsPid(_LearnerMisbehaves):
    def misbehave(self):
        raise RuntimeError(f"pid {os.getpid()}")


class LearnerPrints(_LearnerMisbehaves):
    def act(self, s):
        print("hello from the learner's act")
        return 0

    def observe(self, s, a, r, s2, done):
        print("hello from the learner's observe")


#: per learner: its class and what its failure says (a call's limit: 0.5 s per session it serves)
MISBEHAVING_LEARNERS = {
    "exits_three_learner": (LearnerExitsThree, "learner 'exits_three_learner': act called sys.exit(3)"),
    "hard_exit_learner": (LearnerHardExit, "running its sessions failed: its process exited with code 0"),
    "own_interrupt_learner": (LearnerOwnInterrupt, "act raised KeyboardInterrupt (the plugin's own, not a Ctrl-C)"),
    "hangs_learner": (LearnerHangs, "act took longer than the time limit of "),
    "busy_in_c_learner": (LearnerBusyInC, "running its sessions: a call took longer than the time limit of "),
    "tells_its_pid_learner": (LearnerTellsItsPid, "act raised RuntimeError: pid"),
    "prints_learner": (LearnerPrints, None),
}


@pytest.fixture
def misbehaving_learners(monkeypatch):
    """A registry with a plugin ('careless_learners') of :data:`MISBEHAVING_LEARNERS` and the built-ins."""
    import types

    import hirlbench.plugin.manager as manager
    from hirlbench import LearnerSpec, hookimpl

    @hookimpl
    def register_learners(register):
        for name, (cls, _) in MISBEHAVING_LEARNERS.items():
            register(LearnerSpec(name=name, factory=cls, family="misbehaving", description="misbehaves"))

    module = types.ModuleType("careless_learners")
    module.register_learners = register_learners
    pm, failures = manager.make_plugin_manager(load_entry_points=False, extra=[("careless_learners", module)])
    registry = manager.build_registry(pm, failures)
    monkeypatch.setattr(manager, "get_registry", lambda: registry)
    return registry


@pytest.mark.parametrize("name", ["exits_three_learner", "hard_exit_learner", "own_interrupt_learner", "hangs_learner",
                                  "busy_in_c_learner", "tells_its_pid_learner"])
def test_a_plugin_learner_in_its_own_process_cannot_end_or_hang_the_run(name, hb, tmp_path, misbehaving_learners):
    out = tmp_path / "run"
    code, _out, err = hb("run", "--teacher", "none", "--learner", "advise", "--learner", name, *BASE, "--out", out,
                         "--decision-time-limit", "0.5")
    assert code == 1, err  # a plugin failure: the run finished, the other learner's sessions ran
    assert "Traceback" not in err
    reason = MISBEHAVING_LEARNERS[name][1]
    assert f"failed: learner {name!r} of plugin 'careless_learners' (taught by teacher 'none') in 2 session(s)" in err
    assert reason in err, err
    records = RecordStore(out).read()
    errors = [r for r in records if r["kind"] == "error"]
    assert len(errors) == 2 and all(e["error"] == {**e["error"], "plugin": "careless_learners", "learner": name}
                                    and reason in e["error"]["reason"] for e in errors)
    sessions = [r for r in records if r["kind"] == "session"]
    assert len(sessions) == 2 and {s["learner"]["name"] for s in sessions} == {"advise"}
    assert (out / "leaderboard.md").is_file()
    if name == "tells_its_pid_learner":  # it really ran elsewhere
        assert int(errors[0]["error"]["reason"].split("pid ")[1].split()[0]) != os.getpid()


@pytest.mark.parametrize("name, reason", [
    ("exits_three_learner", "act called sys.exit(3)"),
    ("own_interrupt_learner", "act raised KeyboardInterrupt (the plugin's own, not a Ctrl-C)"),
])
def test_in_process_too_a_learners_sys_exit_and_own_interrupt_are_plugin_failures(name, reason, hb, tmp_path,
                                                                                  misbehaving_learners):
    out = tmp_path / "run"
    code, _out, err = hb("run", "--teacher", "none", "--learner", name, *BASE, "--out", out, "--plugin-isolation", "none")
    assert code == 1, err
    assert reason in err and "Traceback" not in err
    assert len([r for r in RecordStore(out).read() if r["kind"] == "error"]) == 2


class LearnerFactoryExits(_LearnerMisbehaves):
    def __init__(self, rng=None):
        sys.exit(4)


class LearnerFactoryBusyInC(_LearnerMisbehaves):
    def __init__(self, rng=None):
        sum(range(10**12))


@pytest.mark.parametrize("cls, reason", [
    (LearnerFactoryExits, "learner 'factory_fails': building the learner called sys.exit(4)"),
    (LearnerFactoryBusyInC, "learner 'factory_fails': building the learner: a call took longer than the time limit of "),
], ids=["sys_exit", "busy_in_c"])
def test_a_learner_whose_factory_fails_fails_its_sessions_before_any_is_run(cls, reason, hb, tmp_path, misbehaving_learners):
    """The run builds each learner once to record its params: a plugin's factory runs in its child there too."""
    from hirlbench import LearnerSpec

    misbehaving_learners.add("learners", LearnerSpec(name="factory_fails", factory=cls, family="misbehaving",
                                                     description="fails when built"), "careless_learners")
    out = tmp_path / "run"
    code, _out, err = hb("run", "--teacher", "none", "--learner", "advise", "--learner", "factory_fails", *BASE, "--out", out,
                         "--decision-time-limit", "0.5")
    assert code == 1, err
    assert reason in err and "Traceback" not in err
    records = RecordStore(out).read()
    assert len([r for r in records if r["kind"] == "error"]) == 2
    assert len([r for r in records if r["kind"] == "session"]) == 2


@pytest.mark.parametrize("isolation", ["auto", "none"])
def test_a_printing_learner_cannot_corrupt_run_json(isolation, hbfd, tmp_path, misbehaving_learners):
    code, out, err = hbfd("run", "--teacher", "none", "--learner", "prints_learner", *BASE, "--out", tmp_path / "run",
                          "--json", "--plugin-isolation", isolation)
    assert code == 0, err
    assert json.loads(out)["sessions_run"] == 2  # stdout is the one JSON object
    assert "hello from the learner's act" in err and "hello from the learner's observe" in err


@pytest.fixture
def example_learner(monkeypatch):
    """The outside example learner (plugins/examples/hirlbench-example-learner), registered from its folder."""
    import hirlbench.plugin.manager as manager

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "plugins/examples/hirlbench-example-learner"))
    import hirlbench_example_learner

    pm, failures = manager.make_plugin_manager(load_entry_points=False,
                                               extra=[("example_learner", hirlbench_example_learner)])
    registry = manager.build_registry(pm, failures)
    monkeypatch.setattr(manager, "get_registry", lambda: registry)
    return registry


@pytest.mark.parametrize("backend", ["kinematic", pytest.param("pybullet", marks=pytest.mark.slow)])
def test_an_isolated_learner_gives_the_records_it_gives_in_process(backend, hb, tmp_path, example_learner):
    """The learner's sessions run whole in its child (the engine there): isolation never changes a
    number, of the records or of the sessions' step rows (sent back as one table)."""
    import pandas as pd

    def records(isolation):
        out = tmp_path / isolation
        code, _out, err = hb("run", "--teacher", "oracle", "--teacher", "huang", "--learner", "epsilon_critic",
                             "--sessions", "2", "--backend", backend, "--tasks", "reach", "--out", out,
                             "--plugin-isolation", isolation)
        assert code == 0, err
        files = [f for f in sorted((out / "steps").glob("*.parquet")) if not f.name.startswith("human-")]
        steps = pd.concat([pd.read_parquet(f) for f in files], ignore_index=True)  # the simulated sessions' rows
        return ({r["key"]: (r["learner"], r["metrics"], r["trace"], r["content_sources"])
                 for r in RecordStore(out).read() if r["kind"] == "session"},
                steps.sort_values(["record_key", "t_session"], kind="stable").reset_index(drop=True))

    (isolated, isolated_steps), (in_process, in_process_steps) = records("auto"), records("none")
    assert len(isolated) == 4 and isolated == in_process
    assert len(isolated_steps) > 0
    pd.testing.assert_frame_equal(isolated_steps, in_process_steps)


def test_learner_isolation_is_on_by_default_for_plugins_not_built_in(misbehaving_learners):
    from hirlbench.sim.isolation import isolation_for

    assert isolation_for(misbehaving_learners.learner("prints_learner")) is True
    assert isolation_for(misbehaving_learners.learner("advise")) is False
    assert isolation_for(misbehaving_learners.learner("advise"), "process") is True
    assert isolation_for(misbehaving_learners.learner("prints_learner"), "none") is False


# --- (6) model files: zip bombs and deep schemas are refused before skops reads them ------------------


@pytest.fixture(scope="module")
def model_file(tmp_path_factory) -> Path:
    import numpy as np
    from sklearn.tree import DecisionTreeClassifier

    from hirlbench.fit.modelio import save_model

    path = tmp_path_factory.mktemp("models") / "ok.skops"
    return save_model(DecisionTreeClassifier(random_state=0).fit(np.eye(3), [0, 1, 2]), path)


def _rewritten(model_file: Path, out: Path, replace: dict[str, bytes], add: dict[str, bytes] = {}) -> Path:
    import zipfile

    with zipfile.ZipFile(model_file) as src, zipfile.ZipFile(out, "w", compression=zipfile.ZIP_DEFLATED) as dst:
        for name in src.namelist():
            dst.writestr(name, replace.get(name, src.read(name)))
        for name, data in add.items():
            dst.writestr(name, data)
    return out


def test_a_model_zip_bomb_is_refused_without_inflating_it(model_file, tmp_path):
    import zipfile

    from hirlbench.fit.modelio import UntrustedModelError, load_model

    with zipfile.ZipFile(model_file) as src:
        npy = next(n for n in src.namelist() if n.endswith(".npy"))
    bomb = _rewritten(model_file, tmp_path / "bomb.skops", {npy: b"\0" * (64 * 1024**2)})  # 64 MiB -> ~64 kB
    assert bomb.stat().st_size < 1024**2
    with pytest.raises(UntrustedModelError, match="a zip bomb"):
        load_model(bomb)
    with pytest.raises(UntrustedModelError, match="over the limit of 1,000"):
        load_model(model_file, max_bytes=1000)
    assert type(load_model(model_file)).__name__ == "DecisionTreeClassifier"


def test_a_model_schema_nested_3000_deep_is_the_untrusted_model_error(model_file, tmp_path):  # an object + a list per level
    from hirlbench.fit.modelio import UntrustedModelError, load_model

    deep = '{"__class__": "list", "__module__": "builtins", "__loader__": "ListNode", "content": ['
    schema = deep * 3000 + "]}" * 3000
    path = _rewritten(model_file, tmp_path / "deep.skops", {"schema.json": schema.encode()})
    with pytest.raises(UntrustedModelError, match="its schema nests 6000 levels deep"):
        load_model(path)
    (tmp_path / "not-a-zip.skops").write_bytes(b"hello")
    with pytest.raises(UntrustedModelError, match="not a skops model file"):
        load_model(tmp_path / "not-a-zip.skops")


# --- (7) the smaller ones ----------------------------------------------------------------------------


def test_bench_refuses_an_unknown_task_instead_of_ignoring_it(hb):
    code, _out, err = hb("bench", "--task", "rech")
    assert code == 2, err
    assert "did you mean 'reach'" in one_sentence(err)
    code, _out, err = hb("bench", "--task", "reach")
    assert code == 2 and "--throughput or --scaling" in one_sentence(err)


def test_evaluate_on_a_dataset_whose_labels_are_all_none_is_refused(hb, tmp_path):
    from hirlbench.data.catalog import open_dataset
    from hirlbench.data.io import write_table

    frame = open_dataset().frame
    frame = frame[frame["participant_id"].isin(sorted(frame["participant_id"].unique())[:6])].copy()
    frame["label"] = "none"
    for column in ("feedback_value", "demo_id"):
        frame[column] = None
    path = write_table(frame.reset_index(drop=True), tmp_path / "all-none.parquet")
    code, _out, err = hb("evaluate", "--teacher", "flat_rf", "--protocol", "all", "--dataset", path)
    assert code == 2, err
    assert "has only 'none' labels" in one_sentence(err)


def test_a_dataset_name_with_html_is_escaped_in_the_markdown_leaderboard_too(hb, previous):
    from hirlbench.report.render import md_text

    assert md_text("<b>x</b> & y") == "&lt;b&gt;x&lt;/b&gt; &amp; y"
    text = (previous / "records.jsonl").read_text()
    name = json.loads(text.splitlines()[0])["run"]["dataset"]["name"]
    (previous / "records.jsonl").write_text(text.replace(json.dumps(name), json.dumps("<b>x</b>")))
    code, _out, err = hb("leaderboard", previous)
    assert code == 0, err
    board = (previous / "leaderboard.md").read_text()
    assert "&lt;b&gt;x&lt;/b&gt;" in board and "<b>x</b>" not in board


# --- property: generated bad options and files never give a traceback or touch the previous run --------

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


def _call_main(args: list) -> tuple[int, str, str]:
    """``hirlbench ARGS`` in this process, outside pytest's capture fixtures (hypothesis calls it many times)."""
    import contextlib
    import io

    from hirlbench.cli import main

    out, err = io.StringIO(), io.StringIO()
    saved = sys.argv
    sys.argv = ["hirlbench", *map(str, args)]
    code = 0
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            main()
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    finally:
        sys.argv = saved
    return code, out.getvalue(), err.getvalue()


_JSON_TEXTS = st.one_of(
    st.integers(1, 200_000).map(lambda n: "[" * n + "]" * n),
    st.integers(4301, 6000).map(lambda n: '{"n_estimators": ' + "9" * n + "}"),
    st.sampled_from(['{"nope": 1}', '{"n_estimators": -1}', '{"n_estimators": "many"}', '{"max_depth": NaN}',
                     '[1, 2]', '"text"', '{"teacher": 3, "params": []}', "{", "", '{"n_estimators": 1e400}',
                     '{"teacher": "flat_rf", "params": {"min_samples_leaf": Infinity}}']),
    st.text(max_size=200),
)
_FILE_BYTES = st.one_of(
    st.binary(max_size=2000),
    _JSON_TEXTS.map(lambda t: t.encode("utf-8", "surrogatepass")),
    st.sampled_from([b"PAR1\x00\x00PAR1", b"PAR1" + b"\x00" * 100, b"session_id,participant_id\n1,2\n",
                     b"\xff\xfe\x00\x00", b"a,b,c\n" + b"1,2,3\n" * 50]),
)
_INTS = st.one_of(st.integers(-3, 3), st.integers(10**12, 10**40), st.sampled_from(["x", "1.5", "", "-0", "1e3", "٣"]))
_FLOATS = st.one_of(st.sampled_from(["nan", "inf", "-inf", "0", "-1", "1e-320", "1e400", "abc"]),
                    st.floats(allow_nan=True, allow_infinity=True).map(repr))
_NAMES = st.one_of(st.sampled_from(["reach", "reach,reach", ",", "rech", "reach,,push", "<b>", "Reach", " reach"]),
                   st.text(max_size=20))


def _file(tmp: Path, data: bytes, suffix: str) -> Path:
    path = tmp / f"f{len(list(tmp.iterdir()))}{suffix}"
    path.write_bytes(data)
    return path


@st.composite
def _bad_run_args(draw, tmp: Path) -> list:
    """``run`` options where at least one is bad (the rest small and valid)."""
    options = {"--teacher": "none", "--sessions": "1", "--backend": "kinematic", "--tasks": "reach"}
    bad = draw(st.lists(st.sampled_from(["--sessions", "--seed", "--jobs", "--folds", "--tasks", "--teacher",
                                         "--decision", "--decision-time-limit", "--params", "--dataset",
                                         "--backend", "--fit-rows", "--plugin-isolation", "--learner"]),
                        min_size=1, max_size=3, unique=True))
    for name in bad:
        if name in ("--sessions", "--seed", "--jobs", "--folds"):
            options[name] = draw(_INTS)
        elif name in ("--tasks", "--teacher", "--decision", "--backend", "--fit-rows", "--plugin-isolation", "--learner"):
            options[name] = draw(_NAMES)
        elif name == "--decision-time-limit":
            options[name] = draw(_FLOATS)
        elif name == "--params":
            options[name] = _file(tmp, draw(_FILE_BYTES), ".json")
        else:
            options[name] = _file(tmp, draw(_FILE_BYTES), draw(st.sampled_from([".parquet", ".csv", ".json", ""])))
    return [x for k, v in options.items() for x in (k, v)]


#: HIRLBENCH_PROPERTY_EXAMPLES=200 explores further (random); by default a fixed, quick sample
_EXAMPLES = int(os.environ.get("HIRLBENCH_PROPERTY_EXAMPLES", "0"))
_PROPERTY = settings(max_examples=_EXAMPLES or 12, deadline=None, suppress_health_check=list(HealthCheck),
                     derandomize=not _EXAMPLES)


def _no_traceback_and_previous_kept(code: int, err: str, folder: Path, before: dict, reference: Path) -> None:
    assert code in (0, 1, 2), (code, err[-2000:])
    assert "Traceback" not in err, err[-3000:]
    if code != 0:
        assert results_of(folder) == before, err[-2000:]
    else:  # an accepted run replaced the previous results whole; put them back for the next example
        shutil.rmtree(folder)
        shutil.copytree(reference, folder)


def test_property_run_with_bad_options_and_files(reference, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("property-run")
    folder = tmp / "previous"
    shutil.copytree(reference, folder)
    before = results_of(folder)
    files = tmp / "files"
    files.mkdir()

    @_PROPERTY
    @given(args=_bad_run_args(files))
    def check(args):
        code, _out, err = _call_main(["run", *args, "--out", folder])
        _no_traceback_and_previous_kept(code, err, folder, before, reference)

    check()


def test_property_dataset_validate_with_bad_files(tmp_path_factory):
    files = tmp_path_factory.mktemp("property-validate")

    @settings(max_examples=40, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)
    @given(data=_FILE_BYTES, suffix=st.sampled_from([".parquet", ".csv", ".pq", ".txt", ""]))
    def check(data, suffix):
        code, _out, err = _call_main(["dataset", "validate", _file(files, data, suffix)])
        assert code == 2, err[-2000:]
        assert "Traceback" not in err and err.count("error:") == 1, err[-2000:]

    check()


def test_property_evaluate_with_bad_options_and_files(tmp_path_factory):
    files = tmp_path_factory.mktemp("property-evaluate")

    @_PROPERTY
    @given(option=st.sampled_from(["--params", "--dataset", "--folds", "--seed", "--protocol", "--teacher"]),
           data=_FILE_BYTES, value=st.one_of(_INTS, _NAMES))
    def check(option, data, value):
        if option in ("--params", "--dataset"):
            value = _file(files, data, ".json" if option == "--params" else ".parquet")
        args = {"--teacher": "logistic", option: value}
        code, _out, err = _call_main(["evaluate", *[x for k, v in args.items() for x in (k, v)]])
        assert code in (0, 2), (code, err[-2000:])
        assert "Traceback" not in err, err[-3000:]

    check()


# --- fault injection: a write fails at a random point; the folder is the old one or resumes to the same --


@pytest.mark.slow
def test_fault_injection_at_random_points_of_a_run(previous, tmp_path, monkeypatch, hb):
    """An OSError (disk full, file-size limit, I/O error) injected into the atomic writer at a point
    hypothesis picks: exit 1, one sentence, the previous results byte-identical, and --resume
    gives the same leaderboard as an undisturbed run."""
    args = ["run", "--teacher", "none", "--teacher", "persona", *BASE]
    clean = tmp_path / "clean"
    shutil.copytree(previous, clean)
    n = _count_writes(monkeypatch, hb, *args, "--out", clean)
    monkeypatch.undo()
    expected = json.loads((clean / "leaderboard.json").read_text())
    original = tmp_path / "original"
    shutil.copytree(previous, original)
    before = results_of(previous)

    @settings(max_examples=6, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)
    @given(at=st.integers(0, n - 1), err=st.sampled_from([errno.ENOSPC, errno.EFBIG, errno.EIO, errno.EDQUOT]))
    def check(at, err):
        with pytest.MonkeyPatch.context() as mp:
            _failing_writes(mp, at, err)
            code, _out, text = _call_main([*args, "--out", previous])
        assert code == 1, text[-2000:]
        assert "Traceback" not in text and os.strerror(err) in text
        assert results_of(previous) == before  # the old folder, byte for byte
        code, _out, text = _call_main([*args, "--out", previous, "--resume"])
        assert code == 0, text[-2000:]
        assert json.loads((previous / "leaderboard.json").read_text()) == expected
        shutil.rmtree(previous)
        shutil.copytree(original, previous)

    check()


def test_a_full_disk_while_the_leaderboard_is_written_is_one_sentence_and_keeps_the_old_tables(hb, previous, monkeypatch):
    before = snapshot(previous)
    _failing_writes(monkeypatch, 2)  # the third table of the leaderboard
    code, _out, err = hb("leaderboard", previous)
    assert code == 1, err
    assert "No space left on device" in one_sentence(err) and "run the command again" in err
    assert snapshot(previous) == before  # tables are replaced whole or not at all (those before the fault: same bytes)
