"""The plugin host: built-ins as plugins, failures reported by name, duplicates, disabling, typos."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import types
from pathlib import Path

import pytest

import hirlbench
from hirlbench import TeacherSpec, hookimpl
from hirlbench.plugin.manager import DEFAULT_PLUGINS, build_registry, make_plugin_manager
from hirlbench.plugin.registry import RegistryError, UnknownNameError, resolve

REPO = Path(__file__).resolve().parents[1]


def _module(name: str, **attrs) -> types.ModuleType:
    mod = types.ModuleType(name)
    for key, value in attrs.items():
        setattr(mod, key, value)
    return mod


class _Quiet:
    def reset(self, ctx):
        pass

    def decide(self, ctx):
        return None


def _teacher_plugin(name: str, teacher: str) -> types.ModuleType:
    @hookimpl
    def register_teachers(register):
        register(TeacherSpec(name=teacher, factory=_Quiet, family="scripted", description="t"))

    return _module(name, register_teachers=register_teachers)


def _registry(*extra, builtins=DEFAULT_PLUGINS):
    pm, failures = make_plugin_manager(builtins=builtins, load_entry_points=False, extra=extra)
    return build_registry(pm, failures)


def test_public_names_are_importable_from_the_top_level():
    for name in ("hookimpl", "TeacherSpec", "TaskSpec", "MetricSpec", "DatasetSpec", "Feedback", "Demonstration"):
        assert hasattr(hirlbench, name), name


def test_builtins_register_through_hooks_and_record_their_plugin():
    reg = _registry()
    assert reg.teacher("none").plugin == "hirlbench_teachers"
    assert reg.teacher("oracle").family == "scripted"
    assert {"reach", "reach_obstacle", "sequential"} <= set(reg.names("tasks"))
    assert reg.task("reach").plugin == "hirlbench_panda"


def test_external_plugin_module_shows_up_beside_builtins():
    reg = _registry(("my_plugin", _teacher_plugin("my_plugin", "my_teacher")))
    assert reg.teacher("my_teacher").plugin == "my_plugin"
    assert "oracle" in reg.names("teachers")


def test_plugin_that_fails_to_import_is_reported_by_name_and_others_work():
    reg = _registry(builtins=(*DEFAULT_PLUGINS, "hirlbench_no_such_plugin_module"))
    assert [f.plugin for f in reg.failures] == ["hirlbench_no_such_plugin_module"]
    assert reg.failures[0].stage == "import"
    assert "oracle" in reg.names("teachers")


def test_plugin_that_raises_in_its_hook_is_reported_and_others_work():
    @hookimpl
    def register_teachers(register):
        raise RuntimeError("boom")

    reg = _registry(("broken", _module("broken", register_teachers=register_teachers)))
    assert len(reg.failures) == 1
    failure = reg.failures[0]
    assert (failure.plugin, failure.stage) == ("broken", "register_teachers")
    assert "boom" in failure.error
    assert "none" in reg.names("teachers")


def test_misspelled_hook_is_reported_as_a_failure_of_that_plugin():
    @hookimpl
    def register_teacher(register):  # missing "s"
        pass

    reg = _registry(("typo_plugin", _module("typo_plugin", register_teacher=register_teacher)))
    assert [(f.plugin, f.stage) for f in reg.failures] == [("typo_plugin", "validate")]


def test_duplicate_name_is_an_error_naming_both_plugins():
    reg = _registry(("copycat", _teacher_plugin("copycat", "oracle")))
    assert len(reg.failures) == 1
    msg = reg.failures[0].error
    assert "hirlbench_teachers" in msg and "copycat" in msg and "'oracle'" in msg
    assert reg.teacher("oracle").plugin == "hirlbench_teachers"  # the first one stays


def _task_plugin(plugin: str, **spec) -> types.ModuleType:
    from hirlbench import TaskSpec

    @hookimpl
    def register_tasks(register):
        register(TaskSpec(**{"factory": "nowhere:make", "description": "t", **spec}))

    return _module(plugin, register_tasks=register_tasks)


def test_default_tasks_are_every_registered_task_in_registration_order():
    builtin = _registry().default_tasks()
    reg = _registry(("more_tasks", _task_plugin("more_tasks", name="aaa_first_by_name")))
    assert reg.default_tasks() == [*builtin, "aaa_first_by_name"]  # registration order, not sorted
    assert builtin and set(builtin) == set(_registry().names("tasks"))


@pytest.mark.parametrize(
    "spec, match",
    [
        ({"batch_backends": ("kinematic",), "backends": ("kinematic",)}, "batched backends kinematic but no batch_factory"),
        ({"batch_backends": ("fast",), "batch_factory": "nowhere:batch"}, "batched backends fast that are not among"),
        ({"backends": ()}, "with no backend"),
    ],
)
def test_a_task_declaring_a_capability_it_lacks_is_refused_once_at_registration_naming_its_plugin(spec, match):
    reg = _registry(("half_task", _task_plugin("half_task", name="half", **spec)))
    assert [(f.plugin, f.stage) for f in reg.failures] == [("half_task", "register_tasks")]
    assert "plugin 'half_task' registered task 'half'" in reg.failures[0].error
    assert match in reg.failures[0].error
    assert "half" not in reg.names("tasks")


def test_an_unknown_backend_is_one_sentence_naming_the_ones_the_task_has():
    spec = _registry().task(_registry().default_tasks()[0])
    with pytest.raises(UnknownNameError, match=r"has no backend 'warp'; it has: "):
        spec.check_backend("warp")
    assert spec.check_backend(None) == spec.backends[0]


def test_disabled_plugins_are_not_loaded(monkeypatch):
    monkeypatch.setenv("HIRLBENCH_DISABLE_PLUGINS", "hirlbench_teachers, extra_one")
    reg = _registry(("extra_one", _teacher_plugin("extra_one", "extra_teacher")))
    assert reg.names("teachers") == []
    assert "reach" in reg.names("tasks")


def test_unknown_name_suggests_the_closest():
    reg = _registry()
    with pytest.raises(UnknownNameError, match=r"did you mean 'oracle'"):
        reg.teacher("oracel")
    with pytest.raises(UnknownNameError, match=r"unknown task 'zzz'"):
        reg.task("zzz")


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"name": "Bad-Name"}, "snake_case"),
        ({"version": 0}, "version"),
        ({"family": "magic"}, "family"),
    ],
)
def test_bad_specs_are_rejected(kwargs, match):
    base = {"name": "ok_name", "factory": _Quiet, "family": "scripted", "description": "d"}
    with pytest.raises(RegistryError, match=match):
        TeacherSpec(**{**base, **kwargs})


def test_specs_are_frozen():
    spec = TeacherSpec(name="x", factory=_Quiet, family="scripted", description="d")
    with pytest.raises(Exception):
        spec.name = "y"


def test_lazy_factory_strings_resolve_only_when_used():
    spec = TeacherSpec(name="lazy", factory="collections:OrderedDict", family="scripted", description="d")
    assert type(spec.build()).__name__ == "OrderedDict"
    with pytest.raises(RegistryError, match="module:attr"):
        resolve("no_colon_here")


def _cli(*args, env=None):
    return subprocess.run(
        [sys.executable, "-m", "hirlbench.cli", *args],
        capture_output=True,
        text=True,
        env={**os.environ, **(env or {})},
        timeout=120,
    )


def test_list_json_has_the_contract_keys():
    out = _cli("list", "--json")
    assert out.returncode == 0, out.stderr
    rows = json.loads(out.stdout)
    for row in rows:
        assert {"kind", "name", "plugin", "version", "description"} <= set(row)
    names = {(r["kind"], r["name"]) for r in rows}
    assert {("teacher", "none"), ("teacher", "oracle"), ("task", "reach"), ("task", "sequential")} <= names


def test_list_unknown_kind_is_one_sentence_and_exit_2():
    out = _cli("list", "teacher")
    assert out.returncode == 2
    assert "'teacher' is not one of 'teachers'" in " ".join(out.stderr.replace("│", " ").split())
    assert "Traceback" not in out.stderr


def test_example_plugin_installs_lists_and_runs_in_a_session(tmp_path):
    """The example external package, pip-installed into a throwaway target, is found by entry point."""
    target = tmp_path / "site"
    pip = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "--quiet",
         "--target", str(target), str(REPO / "plugins/examples/hirlbench-example-teacher")],
        capture_output=True, text=True, timeout=300,
    )
    assert pip.returncode == 0, pip.stderr
    env = {"PYTHONPATH": os.pathsep.join([str(target), os.environ.get("PYTHONPATH", "")])}
    out = _cli("list", "teachers", "--json", env=env)
    assert out.returncode == 0, out.stderr
    rows = {r["name"]: r for r in json.loads(out.stdout)}
    assert rows["periodic_critic"]["plugin"] == "example_teacher"

    code = (
        "from hirlbench.plugin.manager import get_registry\n"
        "from hirlbench.sim.session import run_session\n"
        "reg = get_registry()\n"
        "env = reg.task('reach').make(backend='kinematic')\n"
        "res = run_session(env, reg.teacher('periodic_critic').build(), seed=3)\n"
        "print(res.outcome['feedback'])\n"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={**os.environ, **env}, timeout=120)
    assert run.returncode == 0, run.stderr
    assert int(run.stdout.strip()) > 0


def test_plugins_command_lists_each_plugin_with_what_it_registered_and_its_error(monkeypatch):
    import json
    import subprocess
    import sys
    import types

    from hirlbench import hookimpl

    from hirlbench.cli import plugins as cli_plugins
    from hirlbench.plugin.manager import build_registry, make_plugin_manager

    broken = types.ModuleType("broken_plugin")

    @hookimpl
    def register_teachers(register):
        raise RuntimeError("boom")

    broken.register_teachers = register_teachers
    pm, failures = make_plugin_manager(load_entry_points=False, extra=[("broken_plugin", broken)])
    monkeypatch.setattr(cli_plugins, "registry", lambda: build_registry(pm, failures))
    rows = {r["plugin"]: r for r in cli_plugins.plugin_rows()}
    assert rows["hirlbench_panda"]["registered"]["tasks"] == ["reach", "reach_obstacle", "sequential"]
    assert rows["hirlbench_panda"]["built_in"] and rows["hirlbench_panda"]["distribution"] == "hirlbench"
    assert rows["broken_plugin"]["errors"][0]["stage"] == "register_teachers"
    assert "boom" in rows["broken_plugin"]["errors"][0]["error"]
    out = subprocess.run([sys.executable, "-m", "hirlbench.cli", "plugins", "--json"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and {r["plugin"] for r in json.loads(out.stdout)} >= {"hirlbench_teachers", "hirlbench_datasets"}


def test_example_learner_installs_lists_and_runs_with_learner_on_both_backends(tmp_path):
    """An outside learner written against the documented contract only: pip, list, run on pybullet and kinematic."""
    target = tmp_path / "site"
    pip = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "--quiet",
         "--target", str(target), str(REPO / "plugins/examples/hirlbench-example-learner")],
        capture_output=True, text=True, timeout=300,
    )
    assert pip.returncode == 0, pip.stderr
    env = {"PYTHONPATH": os.pathsep.join([str(target), os.environ.get("PYTHONPATH", "")])}
    out = _cli("list", "learners", "--json", env=env)
    assert out.returncode == 0, out.stderr
    rows = {r["name"]: r for r in json.loads(out.stdout)}
    assert rows["epsilon_critic"]["plugin"] == "example_learner" and rows["epsilon_critic"]["batched"] is False
    assert {"advise", "q_learning", "reward_shaping", "action_biasing", "control_sharing"} <= set(rows)
    for backend in ("kinematic", "pybullet"):
        folder = tmp_path / backend
        run = _cli("run", "--teacher", "oracle", "--learner", "epsilon_critic", "--tasks", "reach",
                   "--sessions", "2", "--backend", backend, "--out", str(folder), env=env)
        assert run.returncode == 0, run.stderr[-2000:]
        records = [json.loads(line) for line in (folder / "records.jsonl").read_text().splitlines()]
        sessions = [r for r in records if r["kind"] == "session"]
        assert len(sessions) == 2
        assert all(r["learner"]["name"] == "epsilon_critic" and r["learner"]["params"]["epsilon"] == 0.1 for r in sessions)
        assert all(r["metrics"]["demo_steps"] > 0 for r in sessions)


def _own_tests(example: Path, expect: str) -> None:
    out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(example / "tests")],
                         capture_output=True, text=True, timeout=900,
                         env={**os.environ, "PYTHONPATH": os.pathsep.join([str(example), os.environ.get("PYTHONPATH", "")])})
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-2000:]
    assert expect in out.stdout


def test_example_task_passes_its_tests_installs_and_runs_on_both_backends(tmp_path):
    """The outside task (hirlbench_panda.grid_task): its own tests, pip, list, a run per backend."""
    example = REPO / "plugins/examples/hirlbench-example-task"
    _own_tests(example, "2 passed")
    target = tmp_path / "site"
    pip = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--quiet", "--target", str(target),
                          str(example)], capture_output=True, text=True, timeout=600)
    assert pip.returncode == 0, pip.stderr
    env = {"PYTHONPATH": os.pathsep.join([str(target), os.environ.get("PYTHONPATH", "")])}
    rows = {r["name"]: r for r in json.loads(_cli("list", "tasks", "--json", env=env).stdout)}
    assert rows["two_shelves"]["plugin"] == "example_task" and rows["two_shelves"]["backends"] == ["pybullet", "kinematic"]
    for backend in ("pybullet", "kinematic"):
        folder = tmp_path / backend
        run = _cli("run", "--teacher", "oracle", "--tasks", "two_shelves", "--sessions", "2", "--backend", backend,
                   "--out", str(folder), env=env)
        assert run.returncode == 0, run.stderr[-2000:]
        sessions = [json.loads(x) for x in (folder / "records.jsonl").read_text().splitlines() if '"kind": "session"' in x]
        assert len(sessions) == 2 and all(r["task"]["name"] == "two_shelves" for r in sessions)
        assert "No human reference" in (folder / "leaderboard.md").read_text()


def test_example_metric_passes_its_tests_and_becomes_a_leaderboard_column(tmp_path):
    example = REPO / "plugins/examples/hirlbench-example-metric"
    _own_tests(example, "2 passed")
    target = tmp_path / "site"
    pip = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--quiet", "--target", str(target),
                          str(example)], capture_output=True, text=True, timeout=600)
    assert pip.returncode == 0, pip.stderr
    env = {"PYTHONPATH": os.pathsep.join([str(target), os.environ.get("PYTHONPATH", "")])}
    run = _cli("run", "--teacher", "huang", "--tasks", "reach", "--sessions", "3", "--backend", "kinematic",
               "--out", str(tmp_path / "run"), env=env)
    assert run.returncode == 0, run.stderr[-2000:]
    rows = json.loads((tmp_path / "run" / "leaderboard.json").read_text())
    huang = next(r for r in rows if r["teacher"] == "huang")
    assert 0.0 <= huang["positive_share"] <= 1.0
    # the step metric reads every session's step rows (steps/), simulated and people's alike
    assert 0.0 <= huang["feedback_agreement"] <= 1.0
    assert huang["feedback_agreement_ci_low"] <= huang["feedback_agreement"] <= huang["feedback_agreement_ci_high"]
    people = next(r for r in rows if r.get("family") == "human" and r["task"] == "reach")
    assert 0.0 <= people["feedback_agreement"] <= 1.0
    assert "positive share" in (tmp_path / "run" / "leaderboard.md").read_text()
