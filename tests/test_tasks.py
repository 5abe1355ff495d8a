"""The Panda grid tasks: registration, the gymnasium contract, the MDP, and backend agreement."""

from __future__ import annotations

import json
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import hirlbench_panda
from hirlbench import TaskSpec
from hirlbench_panda.backends import make_task
from hirlbench_panda.grid import GEOMETRIES, INTO_OBSTACLE, MOVED, OUT_OF_BOUNDS, mdp_for

TASKS = ("reach", "reach_obstacle", "sequential")
BACKENDS = ("pybullet", "kinematic")
CASES = [(t, b) for t in TASKS for b in BACKENDS]
PX, MX, PY, MY, PZ, MZ = range(6)


@pytest.fixture(scope="module")
def specs() -> dict[str, TaskSpec]:
    found: list[TaskSpec] = []
    hirlbench_panda.register_tasks(register=found.append)
    return {s.name: s for s in found}


@pytest.fixture(scope="module")
def envs(specs):
    """One env per (task, backend), shared: building a PyBullet scene costs ~0.1 s."""
    made = {(t, b): specs[t].make(backend=b) for t, b in CASES}
    yield made
    for env in made.values():
        env.close()


def rollout(env, actions, seed=0):
    """(cell, reward, terminated, truncated, subgoal, state_key, obs) per step; resets at episode ends."""
    env.reset(seed=seed)
    out = []
    for a in actions:
        obs, r, term, trunc, info = env.step(int(a))
        out.append((info["cell"], r, term, trunc, info["subgoal"], env.state_key, obs.copy()))
        if term or trunc:
            env.reset(seed=seed)
    return out


def test_plugin_registers_the_three_tasks_with_both_backends(specs):
    assert sorted(specs) == sorted(TASKS)
    for name, spec in specs.items():
        assert spec.version == GEOMETRIES[name].version == 1
        assert spec.backends == ("pybullet", "kinematic")
        assert isinstance(spec.factory, str)  # lazy: nothing heavy until make()
        assert spec.gym_id in gym.registry
        assert spec.description and "\n" not in spec.description


def test_importing_the_plugin_does_not_import_pybullet():
    code = (
        "import sys, hirlbench_panda; hirlbench_panda.register_tasks(register=print); "
        "print('pybullet' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "False"


def test_unknown_backend_is_refused(specs):
    with pytest.raises(LookupError, match="no backend 'mujoco'"):
        specs["reach"].make(backend="mujoco")


@pytest.mark.parametrize("task,backend", CASES)
def test_env_passes_gymnasium_check_env(envs, task, backend):
    check_env(envs[task, backend], skip_render_check=True)


@pytest.mark.parametrize("task,backend", CASES)
def test_api_attributes(envs, task, backend):
    env = envs[task, backend]
    env.reset(seed=0)
    assert (env.task_name, env.task_version, env.backend) == (task, 1, backend)
    assert env.seconds_per_step == 1.0 and env.session_time_limit == 600.0
    assert env.max_episode_steps == {"reach": 50, "reach_obstacle": 60, "sequential": 80}[task]
    assert env.action_space == gym.spaces.Discrete(6)
    start = GEOMETRIES[task].start
    assert env.state_key == ",".join(map(str, start)) + ("|0" if task == "sequential" else "")
    geo = env.geometry()
    assert json.loads(json.dumps(geo)) == geo
    assert geo["start"] == list(start) and geo["optimal_path_length"] == env.optimal_path_length()


def test_optimal_paths_have_the_designed_lengths():
    assert {t: mdp_for(t).optimal_path_length for t in TASKS} == {
        "reach": 8,
        "reach_obstacle": 9,
        "sequential": 12,
    }
    g = GEOMETRIES["reach_obstacle"]
    manhattan = sum(abs(a - b) for a, b in zip(g.start, g.targets[0]))
    assert manhattan == 5  # the straight path the wall blocks: the detour costs 4 more moves


@pytest.mark.parametrize("task", TASKS)
def test_optimal_actions_are_exactly_the_moves_one_closer(task):
    """Exhaustive over all (cell, subgoal) states: the BFS tables are self-consistent."""
    mdp = mdp_for(task)
    for s in range(mdp.n_subgoals):
        for c in range(mdp.n_cells):
            v = mdp.value_list[s][c]
            if v <= 0 or c == mdp.targets[s]:  # the goal, an obstacle cell, or a state never entered
                continue
            moves = {a: mdp.step(c, s, a) for a in range(6)}
            closer = [a for a, (c2, s2, *_) in moves.items() if c2 != c and mdp.value_list[s2][c2] == v - 1]
            assert list(mdp.optimal[s][c]) == closer
            assert closer and mdp.expert[s][c] == closer[0]
            assert all(mdp.value_list[s2][c2] >= v - 1 for c2, s2, *_ in moves.values())


@pytest.mark.parametrize("task,backend", CASES)
def test_expert_reaches_the_goal_in_exactly_the_optimal_number_of_moves(envs, task, backend):
    env = envs[task, backend]
    env.reset(seed=3)
    n, total, left = 0, 0.0, env.optimal_path_length()
    assert env.shortest_path_length() == left
    while True:
        assert env.expert_action() in env.optimal_actions()
        _, r, term, trunc, info = env.step(env.expert_action())
        n, total, left = n + 1, total + r, left - 1
        assert not info["blocked"] and env.shortest_path_length() == left
        if term or trunc:
            break
    assert term and not trunc
    assert n == env.optimal_path_length() and total == -n
    assert env.distance_to_goal() == 0.0 and env.expert_action() is None


@pytest.mark.parametrize("task,backend", CASES)
def test_same_seed_same_trajectory(envs, task, backend, specs):
    actions = np.random.default_rng(7).integers(0, 6, size=150)
    env = envs[task, backend]
    first = rollout(env, actions, seed=11)
    again = rollout(env, actions, seed=11)
    fresh_env = specs[task].make(backend=backend)
    fresh = rollout(fresh_env, actions, seed=11)
    fresh_env.close()
    for a, b, c in zip(first, again, fresh):
        assert a[:6] == b[:6] == c[:6]
        np.testing.assert_array_equal(a[6], b[6])
        np.testing.assert_array_equal(a[6], c[6])


@pytest.mark.parametrize("backend", BACKENDS)
def test_out_of_bounds_move_is_blocked_and_costs_one(envs, backend):
    env = envs["reach", backend]
    env.reset(seed=0)  # start (1, 0, 1); the top layer is z = 2
    obs_before, r, _, _, info = env.step(PZ)
    assert info["cell"] == (1, 0, 2) and not info["blocked"] and r == -1.0
    obs, r, term, _, info = env.step(PZ)
    assert info["blocked"] and not info["physically_blocked"] and info["cell"] == (1, 0, 2)
    assert r == -1.0 and not term
    np.testing.assert_array_equal(obs, obs_before)


@pytest.mark.parametrize("backend", BACKENDS)
def test_moving_into_the_obstacle_is_blocked_and_costs_two(envs, backend):
    env = envs["reach_obstacle", backend]
    env.reset(seed=0)  # start (2, 0, -2); the wall fills x in {-1, 0}, z in {-2, -1}
    _, r, _, _, info = env.step(MX)
    assert info["cell"] == (1, 0, -2) and r == -1.0
    mdp = mdp_for("reach_obstacle")
    assert mdp.move_kind[mdp.index_of((1, 0, -2)), MX] == INTO_OBSTACLE
    _, r, _, _, info = env.step(MX)
    assert info["blocked"] and not info["physically_blocked"] and info["cell"] == (1, 0, -2)
    assert r == -2.0
    assert env.state_key == "1,0,-2"
    assert env.expert_action() == PZ  # the detour goes over the wall


def test_move_kinds_cover_bounds_and_obstacle():
    mdp = mdp_for("reach_obstacle")
    kinds = mdp.move_kind
    assert (kinds == OUT_OF_BOUNDS).sum() == 2 * (7 * 5 + 7 * 5 + 7 * 7)  # the 7x7x5 box's faces
    free = kinds[~mdp.obstacle]
    assert (free == INTO_OBSTACLE).sum() == 2 * (7 * 2) + 2 * 7  # the wall's two x faces and its top
    stay = np.broadcast_to(np.arange(mdp.n_cells)[:, None], kinds.shape)
    assert (mdp.next_cell[kinds != MOVED] == stay[kinds != MOVED]).all()
    assert (mdp.next_cell[kinds == MOVED] != stay[kinds == MOVED]).all()


@pytest.mark.parametrize("backend", BACKENDS)
def test_sequential_advances_from_a_to_b(envs, backend):
    env = envs["sequential", backend]
    geo = GEOMETRIES["sequential"]
    a_m, b_m = (geo.centre(t) for t in geo.targets)
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(obs[3:], [*a_m, 0], atol=1e-6)
    # passing through B first does not count: start (1,0,1) -> B (-1,2,-1)
    for a in (MX, MX, PY, PY, MZ, MZ):
        _, _, term, _, info = env.step(a)
        assert not term and not info["subgoal_reached"]
    assert info["cell"] == geo.targets[1] and env.state_key == "-1,2,-1|0"
    env.reset(seed=0)
    steps_to_a = env.shortest_path_length() - env.mdp.cost_after[0]
    for _ in range(steps_to_a):
        obs, _, term, _, info = env.step(env.expert_action())
    assert info["subgoal_reached"] and not term and info["subgoal"] == 1
    assert env.state_key == "-2,-2,0|1" and info["cell"] == geo.targets[0]
    np.testing.assert_allclose(obs[3:], [*b_m, 1], atol=1e-6)
    assert env.distance_to_goal() == pytest.approx(float(np.linalg.norm(a_m - b_m)))
    for _ in range(env.shortest_path_length()):
        _, _, term, _, info = env.step(env.expert_action())
    assert term and info["subgoal_reached"] and info["cell"] == geo.targets[1]


def test_episode_truncates_at_the_step_limit(envs):
    env = envs["reach", "kinematic"]
    env.reset(seed=0)
    for n in range(1, env.max_episode_steps + 1):
        _, _, term, trunc, _ = env.step(PX if n % 2 else MX)
        assert not term and trunc == (n == env.max_episode_steps)


@pytest.mark.parametrize("task", TASKS)
def test_backends_agree_cell_for_cell_and_reward_for_reward(envs, task):
    actions = np.random.default_rng(1).integers(0, 6, size=400)
    phys = rollout(envs[task, "pybullet"], actions)
    kin = rollout(envs[task, "kinematic"], actions)
    differ = [i for i, (p, k) in enumerate(zip(phys, kin)) if p[:6] != k[:6]]
    assert differ == []  # no physically blocked move in the shipped geometry
    ee_gap = max(np.abs(p[6][:3] - k[6][:3]).max() for p, k in zip(phys, kin))
    assert ee_gap < 1e-3  # the measured end effector sits on its cell centre


@pytest.mark.parametrize("task", TASKS)
def test_arm_lands_in_every_free_cell_without_contact(envs, task):
    env = envs[task, "pybullet"]
    probes = [env.probe(env.mdp.centres[c]) for c in np.flatnonzero(~env.mdp.obstacle)]
    assert [p for p in probes if p["contact"] or p["error"] > env.landing_tolerance] == []


def test_arm_contact_blocks_a_move_the_grid_allows(specs):
    env = specs["reach_obstacle"].make(backend="pybullet")
    try:
        env.reset(seed=0)
        pc, box = env._pc, env._obstacle
        pos, orn = pc.getBasePositionAndOrientation(box)
        pc.resetBasePositionAndOrientation(box, [pos[0] + 0.02, pos[1], pos[2]], orn)
        assert env.probe(env.mdp.geometry.centre((1, 0, -2)))["contact"] == "obstacle"
        _, r, _, _, info = env.step(MX)  # (2,0,-2) -> (1,0,-2): free on the grid, not for the arm
        assert info["physically_blocked"] and info["blocked"] and info["cell"] == (2, 0, -2)
        assert r == -2.0 and env.state_key == "2,0,-2"
        table = env._table
        tpos, torn = pc.getBasePositionAndOrientation(table)
        pc.resetBasePositionAndOrientation(table, [tpos[0], tpos[1], tpos[2] + 0.045], torn)
        assert env.probe(env.mdp.geometry.centre((2, 0, -2)))["contact"] == "table"
    finally:
        env.close()


@pytest.mark.parametrize("task", TASKS)
def test_gym_make_builds_both_backends(specs, task):
    gym_id = specs[task].gym_id
    for backend in BACKENDS:
        env = gym.make(gym_id, backend=backend)
        check_env(env.unwrapped, skip_render_check=True)  # with a spec: also closes a copy twice
        obs, _ = env.reset(seed=0)
        assert env.observation_space.contains(obs)
        _, r, *_ = env.step(env.unwrapped.expert_action())
        assert r == -1.0 and env.unwrapped.backend == backend and env.unwrapped.task_name == task
        env.close()
    default = gym.make(gym_id)
    assert default.unwrapped.backend == "pybullet"
    default.close()


def test_pybullet_renders_an_rgb_frame():
    env = make_task("reach", backend="pybullet", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    env.close()
    assert frame.shape == (360, 480, 3) and frame.dtype == np.uint8 and frame.std() > 0
