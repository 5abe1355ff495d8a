"""Writing a plugin from the docs: the checkers' gaps closed, grid tasks of one's own, a task with its
own gymnasium env, dataset coverage, `hirlbench check` and `hirlbench new` (issue 24)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from hirlbench import TaskSpec, TeacherSpec
from hirlbench.plugin.registry import ContractError, RegistryError
from hirlbench.testing import check_task, check_teacher

REPO = Path(__file__).resolve().parents[1]


def _cli(*args, env=None, cwd=None, timeout=600):
    return subprocess.run([sys.executable, "-m", "hirlbench.cli", *args], capture_output=True, text=True,
                          env={**os.environ, **(env or {})}, cwd=cwd, timeout=timeout)


# -- a task with its own gymnasium env (no hirlbench_panda) ------------------------------------


class LineEnv(gym.Env):
    """A 1-D corridor of ``length`` cells dressed as a hirlbench task: move 0 goes right, 1 left,
    the others stay; the goal is the last cell. ``reward`` and ``n_actions`` make it break the contract."""

    seconds_per_step = 1.0
    session_time_limit = 120.0
    max_episode_steps = 40

    def __init__(self, backend: str = "kinematic", length: int = 5, reward: float = -1.0, n_actions: int = 6):
        self.length, self.reward = length, reward
        self.action_space = gym.spaces.Discrete(n_actions)
        self.observation_space = gym.spaces.Box(0, length, shape=(1,), dtype=np.float32)
        self.pos = self.steps = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos = self.steps = 0
        return np.array([self.pos], np.float32), {}

    def step(self, action):
        self.steps += 1
        self.pos = min(self.pos + 1, self.length) if action == 0 else max(self.pos - 1, 0) if action == 1 else self.pos
        done = self.pos == self.length
        return np.array([self.pos], np.float32), self.reward, done, not done and self.steps >= self.max_episode_steps, {}

    @property
    def state_key(self) -> str:
        return str(self.pos)

    def distance_to_goal(self) -> float:
        return float(self.length - self.pos)

    def expert_action(self):
        return None if self.pos == self.length else 0

    def optimal_actions(self):
        return [] if self.pos == self.length else [0]

    def optimal_path_length(self) -> int:
        return self.length

    def shortest_path_length(self) -> int:
        return self.length - self.pos

    def expert_path(self, max_len=None):
        n = self.length - self.pos
        return [0] * (n if max_len is None else min(n, max_len))

    def geometry(self):
        return {"length": self.length}


def _line_spec(**params) -> TaskSpec:
    return TaskSpec(name="line", factory=LineEnv, description="a corridor", backends=("kinematic",), params=params)


def test_check_task_passes_a_task_with_its_own_env():
    check_task(_line_spec())


def test_check_task_refuses_a_reward_other_than_minus_one_per_move():
    with pytest.raises(ContractError, match=r"gave reward -2.0; the contract is -1 per move"):
        check_task(_line_spec(reward=-2.0))


def test_check_task_refuses_an_action_space_other_than_discrete_6():
    with pytest.raises(ContractError, match=r"action_space must be Discrete\(6\).*Discrete\(5\)"):
        check_task(_line_spec(n_actions=5))


def test_check_teacher_raises_contract_error_for_a_bad_or_unknown_name():
    with pytest.raises(ContractError, match="must be snake_case"):
        check_teacher(TeacherSpec(name="FatiguedOracle", factory=object, family="scripted", description="x"))
    with pytest.raises(ContractError, match="unknown teacher 'oracel'; did you mean 'oracle'"):
        check_teacher("oracel")
    with pytest.raises(RegistryError):  # still a registration error where registration catches one
        TeacherSpec(name="Bad", factory=object, family="scripted", description="x")


def test_builtin_teachers_run_on_a_task_with_its_own_env_through_the_fallback():
    from hirlbench.sim.session import SessionConfig, run_sessions

    reg_teacher = __import__("hirlbench.plugin.manager", fromlist=["get_registry"]).get_registry().teacher
    for name in ("oracle", "oracle_importance", "huang", "bpref_stoc"):
        env = _line_spec().make()
        results = run_sessions(env, [reg_teacher(name).build()], [0], SessionConfig(time_limit_s=60), task_name="line")
        assert results[0]["outcome"]["steps"] > 0, name


# -- grid tasks of one's own -------------------------------------------------------------------


def _grid_spec():
    from hirlbench_panda import grid_task

    return grid_task("two_shelves", start=(2, 0, 1), targets=[(-2, 2, 0), (-2, -2, 0)],
                     obstacle=((0, -3, -2), (0, 3, -1)), description="two shelves behind a low wall")


def test_grid_task_gets_both_backends_the_batched_path_and_the_self_checks():
    from hirlbench_panda.batch import compare_with_single_env

    spec = _grid_spec()
    assert spec.backends == ("pybullet", "kinematic") and spec.batched("kinematic") and spec.check is not None
    assert set(spec.tags) == {"obstacle", "multi_target"}
    check_task(spec)
    for backend in spec.backends:
        r = compare_with_single_env(spec.params["task"], backend, 3, 300, 0)
        assert r["differences"] == 0 and r["physically_blocked"] == 0


def test_grid_task_refuses_bad_cells_in_one_sentence():
    from hirlbench_panda import grid_task

    with pytest.raises(ValueError, match=r"grid task 'bad': start must be a cell of three ints"):
        grid_task("bad", start=(1, 0), targets=[(0, 0, 0)], description="x")
    with pytest.raises(ValueError, match=r"bad2: target cell \(-1, 0, -2\) is off the workspace or in the obstacle"):
        grid_task("bad2", start=(2, 0, -2), targets=[(-1, 0, -2)], obstacle=((-1, -3, -2), (0, 3, -1)), description="x")
    with pytest.raises(ValueError, match="already defined with another geometry"):
        grid_task("reach", start=(0, 0, 0), targets=[(1, 1, 1)], description="x")


def test_scripted_teachers_give_the_same_sessions_batched_and_one_at_a_time_on_a_grid_task():
    """The batched path reads only the batch env's public expert interface, yet matches the single envs."""
    from hirlbench.plugin.manager import get_registry
    from hirlbench.sim.session import SessionConfig, run_sessions

    spec = _grid_spec()
    reg = get_registry()
    for name in ("oracle", "oracle_importance", "bpref_skip"):
        teacher = reg.teacher(name)
        batched = run_sessions(spec, [teacher.build() for _ in range(3)], [0, 1, 2], SessionConfig(time_limit_s=90))
        single = [run_sessions(spec.make(backend="kinematic"), [teacher.build()], [s], SessionConfig(time_limit_s=90))[0]
                  for s in (0, 1, 2)]
        assert [r["outcome"] for r in batched] == [r["outcome"] for r in single], name


def test_action_outcomes_is_the_grid_rule():
    from hirlbench_panda.grid import mdp_for

    env = _grid_spec().make(backend="kinematic")
    env.reset()
    rewards, left = env.action_outcomes()
    mdp = mdp_for(env.mdp.geometry)
    assert left == [int(mdp.value_list[g][c]) if not done else 0
                    for c, g, _, _, _, done in (mdp.step(mdp.start, 0, a) for a in range(6))]
    assert sorted(a for a in range(6) if left[a] == env.shortest_path_length() - 1) == env.optimal_actions()
    assert all(r in (-1.0, -2.0) for r in rewards)


# -- dataset coverage --------------------------------------------------------------------------


def test_check_coverage_refuses_learned_and_dataset_reading_teachers_and_lets_scripted_ones_run():
    import pandas as pd

    from hirlbench.plugin.manager import get_registry
    from hirlbench.run.coverage import CoverageError, check_coverage, no_human_reference

    reg = get_registry()
    frame = pd.DataFrame({"task": ["reach", "reach", "sequential"]})
    assert check_coverage("d", frame, ["reach", "my_task"], [reg.teacher("oracle")]) == ["my_task"]
    assert check_coverage("d", frame, ["reach"], [reg.teacher("layered_rf")]) == []
    for name in ("layered_rf", "human_rate"):
        with pytest.raises(CoverageError, match=rf"teacher '{name}' .* dataset 'd' has none on task 'my_task' "
                                                r"\(it covers reach, sequential\)"):
            check_coverage("d", frame, ["reach", "my_task"], [reg.teacher("oracle"), reg.teacher(name)])
    note = no_human_reference([{"n_human": 0, "dataset": "d", "task": "my_task"}])
    assert note and "No human reference" in note and "'my_task'" in note
    assert no_human_reference([{"n_human": 3, "dataset": "d", "task": "reach"}]) is None


# -- hirlbench check / hirlbench new -----------------------------------------------------------


def test_hirlbench_check_runs_the_matching_checker_and_exits_2_on_an_unknown_name():
    ok = _cli("check", "oracle", "--json")
    assert ok.returncode == 0, ok.stderr
    rows = json.loads(ok.stdout)
    assert rows == [{"kind": "teacher", "name": "oracle", "plugin": "hirlbench_teachers", "ok": True, "problem": ""}]
    bad = _cli("check", "no_such_thing")
    assert bad.returncode == 2 and "neither a plugin folder" in bad.stderr and "Traceback" not in bad.stderr


def test_check_by_name_from_a_package_root_whose_subfolder_has_the_name(tmp_path):
    """A scaffold's package folder is named after the plugin: `hirlbench check NAME` from the package
    root means the plugin, not the subfolder (which has no pyproject.toml)."""
    (tmp_path / "oracle").mkdir()
    ok = _cli("check", "oracle", "--json", cwd=tmp_path)
    assert ok.returncode == 0, ok.stderr
    assert [r["name"] for r in json.loads(ok.stdout)] == ["oracle"]
    (tmp_path / "not_a_plugin").mkdir()
    bad = _cli("check", "not_a_plugin", cwd=tmp_path)
    assert bad.returncode == 2 and "has no pyproject.toml" in bad.stderr


def test_new_refuses_a_bad_name_and_a_folder_that_is_not_empty(tmp_path):
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "keep.txt").write_text("mine")
    out = _cli("new", "task", "my_task", "--out", str(tmp_path / "full"))
    assert out.returncode == 2 and "is not empty" in out.stderr
    assert [p.name for p in (tmp_path / "full").iterdir()] == ["keep.txt"]
    out = _cli("new", "teacher", "MyTeacher", "--out", str(tmp_path / "x"))
    assert out.returncode == 2 and "snake_case" in out.stderr and not (tmp_path / "x").exists()


def test_new_packages_install_pass_their_own_tests_and_the_task_runs_on_both_backends(tmp_path):
    """The issue's acceptance: `hirlbench new KIND NAME`, pip install, pytest; then runs on the new task."""
    names = {"teacher": "my_teacher", "learner": "my_learner", "task": "my_task", "metric": "my_metric"}
    for kind, name in names.items():
        out = _cli("new", kind, name, "--out", str(tmp_path / name))
        assert out.returncode == 0, out.stderr
    site = tmp_path / "site"
    pip = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--quiet", "--target", str(site),
                          *(str(tmp_path / n) for n in names.values())], capture_output=True, text=True, timeout=900)
    assert pip.returncode == 0, pip.stderr
    env = {"PYTHONPATH": os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")])}
    for name in names.values():  # the generated tests, from the generated folder
        test = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(tmp_path / name / "tests")],
                              capture_output=True, text=True, env={**os.environ, **env}, timeout=600)
        assert test.returncode == 0, test.stdout[-3000:] + test.stderr[-2000:]
    for backend in ("pybullet", "kinematic"):
        folder = tmp_path / f"run_{backend}"
        run = _cli("run", "--teacher", "oracle", "--learner", "my_learner", "--tasks", "my_task", "--sessions", "2",
                   "--backend", backend, "--out", str(folder), env=env)
        assert run.returncode == 0, run.stderr[-2000:]
        board = (folder / "leaderboard.md").read_text()
        assert "No human reference: dataset 'hirl-synth-v2' has no sessions of task 'my_task'" in board
        assert "my_metric" in board
    before = {str(p.relative_to(tmp_path)): p.read_bytes() for p in sorted((tmp_path / "run_kinematic").rglob("*")) if p.is_file()}
    refused = _cli("run", "--teacher", "layered_rf", "--tasks", "reach,my_task", "--resume",
                   "--out", str(tmp_path / "run_kinematic"), env=env)
    assert refused.returncode == 2
    message = " ".join(refused.stderr.split())
    assert "error: teacher 'layered_rf' is learned from human sessions, and dataset 'hirl-synth-v2' has none on task 'my_task'" in message
    assert {str(p.relative_to(tmp_path)): p.read_bytes() for p in sorted((tmp_path / "run_kinematic").rglob("*")) if p.is_file()} == before


# -- parameters on the command line ------------------------------------------------------------


def test_param_assignments_are_typed_by_the_declared_defaults_and_ranges():
    from hirlbench.errors import ParamsError
    from hirlbench.plugin.manager import get_registry
    from hirlbench.plugin.params import param_table, parse_assignments

    reg = get_registry()
    specs = {"huang": reg.teacher("huang"), "oracle": reg.teacher("oracle")}
    assert parse_assignments(["huang.delay=2", "huang.frequency=0.75", "oracle.demo_length=1"], specs, "--param") == {
        "huang": {"delay": 2, "frequency": 0.75}, "oracle": {"demo_length": 1}}
    table = param_table(reg.teacher("huang"))
    assert table["frequency"] == {"type": "float", "default": 0.5, "range": [0.0, 1.0]}
    assert table["delay"] == {"type": "int", "default": 1, "range": [0, None]}
    for bad, message in (("huang.delay=x", "must be an integer"), ("huang.frequency=2", r"must lie in \[0.0, 1.0\]"),
                         ("huang.nope=1", "has no parameter 'nope'"), ("persona.x=1", "not in this run"),
                         ("huang=1", "must look like TEACHER.NAME=VALUE")):
        with pytest.raises(ParamsError, match=message):
            parse_assignments([bad], specs, "--param")
    with pytest.raises(ParamsError, match="sets huang.delay twice"):
        parse_assignments(["huang.delay=1", "huang.delay=2"], specs, "--param")


def test_param_is_recorded_and_resume_with_another_value_is_refused(tmp_path):
    out = tmp_path / "run"
    first = _cli("run", "--teacher", "huang", "--param", "huang.delay=2", "--learner-param", "advise.alpha=0.3",
                 "--tasks", "reach", "--sessions", "2", "--backend", "kinematic", "--out", str(out))
    assert first.returncode == 0, first.stderr[-2000:]
    sessions = [json.loads(x) for x in (out / "records.jsonl").read_text().splitlines() if '"kind": "session"' in x]
    assert sessions and all(r["teacher"]["params"]["delay"] == 2 and r["learner"]["params"]["alpha"] == 0.3
                            for r in sessions)
    before = {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}
    again = _cli("run", "--teacher", "huang", "--param", "huang.delay=3", "--learner-param", "advise.alpha=0.3",
                 "--tasks", "reach", "--sessions", "2", "--backend", "kinematic", "--out", str(out), "--resume")
    assert again.returncode == 2
    assert "--resume: the records in" in again.stderr and "'huang'" in again.stderr and '"delay": 3' in again.stderr
    assert {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()} == before


def test_leaderboard_rows_are_grouped_by_parameters_and_show_them():
    from hirlbench.report.leaderboard import leaderboard_rows

    def rec(i, delay):
        return {"kind": "session", "key": f"session|huang#{delay}|{i:03d}", "backend": "kinematic",
                "teacher": {"name": "huang", "version": 1, "family": "scripted", "decision": "scripted",
                            "params": {"delay": delay}},
                "task": {"name": "reach", "version": 1}, "dataset": {"name": "d", "sha256": "ab"},
                "metrics": {"outcome": "Done", "success": True, "steps": 10, "demo_steps": 0, "feedback": 2,
                            "demonstrations": 0, "feedback_positive": 1, "attempts": 1, "time_to_completion": 10.0},
                "trace": {"demonstrations": 0, "feedback": 2, "demo_progress": [], "feedback_progress": [0.1, 0.5],
                          "feedback_gaps": [1.0]}}

    rows = leaderboard_rows([rec(i, 1 + i % 2) for i in range(6)], n_resamples=20, realism_resamples=0)
    teacher_rows = [r for r in rows if r["teacher"] == "huang"]
    assert len(teacher_rows) == 2 and sorted(r["n_sessions"] for r in teacher_rows) == [3, 3]
    assert sorted(r["teacher_params"] for r in teacher_rows) == ['{"delay": 1}', '{"delay": 2}']


# -- metrics that see the steps ----------------------------------------------------------------


def agreement(session):
    """Share of same-state feedback pairs that agree in sign (NaN without steps or pairs)."""
    import math

    steps = session["steps"]
    if steps is None:
        return math.nan
    fb = steps[steps["label"] == "feedback"]
    same = agree = 0
    for _, group in fb.groupby("state_key"):
        values = group["feedback_value"].tolist()
        for a in range(len(values)):
            for b in range(a + 1, len(values)):
                same += 1
                agree += values[a] == values[b]
    return agree / same if same else math.nan


def test_a_session_input_metric_sees_the_steps_and_passes_check_metric():
    from hirlbench import MetricSpec
    from hirlbench.report.scoring import _metric_fns, _values
    from hirlbench.testing import check_metric

    spec = MetricSpec(name="feedback_agreement", fn=agreement, kind="downstream", higher_is_better=True,
                      description="same-state feedback agreement", inputs="session")
    check_metric(spec)
    with pytest.raises(ContractError, match="inputs must be 'metrics' or 'session'"):
        MetricSpec(name="x", fn=agreement, kind="downstream", higher_is_better=True, description="x", inputs="steps")

    class _Reg:
        def metrics_of(self, kind):
            return [spec]

    fn = _metric_fns(_Reg(), "downstream")["feedback_agreement"]
    rows = [{"state_key": "a", "label": "feedback", "feedback_value": v} for v in (1, 1, -1)]
    values = _values(fn, [{"metrics": {}, "steps": rows}, {"metrics": {}}])
    assert values[0] == pytest.approx(1 / 3) and np.isnan(values[1])


def _line_check(name, moves, seed):
    return [{"check": f"{name}: {moves} moves", "ok": True, "seed": seed}]


def test_self_check_resolves_a_lazy_check_and_is_empty_without_one():
    lazy = TaskSpec(name="line", factory=LineEnv, description="a corridor", backends=("kinematic",),
                    check=f"{__name__}:_line_check")
    assert lazy.self_check(moves=7, seed=3) == [{"check": "line: 7 moves", "ok": True, "seed": 3}]
    assert TaskSpec(name="line", factory=LineEnv, description="a corridor", backends=("kinematic",)).self_check() == []
