"""Measure the PyBullet backend: move fidelity, moves per second, agreement with the grid.

Run it as ``hirlbench tasks check`` (the rows of :mod:`hirlbench_panda.checks`).

Per task: (1) every free cell of the workspace is probed (arm placed by IK, landing error and
contact measured); (2) ``--moves`` uniformly random actions are played from the start (reset at
the end of every episode) on the pybullet backend and, with the same actions, on the kinematic
backend. *Fidelity* is the share of the moves the grid allows that land the end effector within
the landing tolerance of the intended cell without any contact (the rest are physically
blocked). Moves/s is the random-move loop on one core: with the per-cell IK cache (the
default) and without it (every move solves IK from scratch).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from hirlbench_panda.envs import GridEnv
from hirlbench_panda.grid import MOVED
from hirlbench_panda.pybullet_env import PandaGridEnv


def random_moves(env: GridEnv, actions: np.ndarray, seed: int) -> tuple[list[tuple], float]:
    """Play ``actions`` (resetting after each episode); return per-move records and seconds."""
    records = []
    env.reset(seed=seed)
    t0 = time.perf_counter()
    for a in actions.tolist():
        _, reward, terminated, truncated, info = env.step(a)
        records.append((info["cell"], reward, info["blocked"], info["physically_blocked"], info.get("ee_error", 0.0)))
        if terminated or truncated:
            env.reset(seed=seed)
    return records, time.perf_counter() - t0


MAX_FAILING = 8  #: failing cells and halfway points a report names


def measure(task: str, moves: int, seed: int) -> dict[str, Any]:
    """All the numbers for one task."""
    actions = np.random.default_rng(seed).integers(0, 6, size=moves)
    t0 = time.perf_counter()
    env = PandaGridEnv(task)
    build_s = time.perf_counter() - t0
    records, secs = random_moves(env, actions, seed)
    uncached = PandaGridEnv(task, ik_cache=False)
    _, secs_uncached = random_moves(uncached, actions, seed)
    uncached.close()
    kin_records, secs_kin = random_moves(GridEnv(task), actions, seed)

    grid_blocked = sum(r[2] and not r[3] for r in records)
    attempted = moves - grid_blocked
    physically_blocked = sum(r[3] for r in records)
    errors = [r[4] for r in records if not r[2]]
    landed = sum(e <= env.landing_tolerance for e in errors)
    disagree = sum((p[0], p[1]) != (k[0], k[1]) for p, k in zip(records, kin_records))

    mdp = env.mdp
    free = np.flatnonzero(~mdp.obstacle)
    probes = [env.probe(mdp.centres[c]) for c in free]
    # halfway along every move the grid allows (each edge once: the +x, +y, +z moves)
    edges = [(c, mdp.next_cell[c, a]) for c in free for a in (0, 2, 4) if mdp.move_kind[c, a] == MOVED]
    midway = [env.probe((mdp.centres[c] + mdp.centres[n]) / 2) for c, n in edges]
    tol = env.landing_tolerance
    env.close()

    def why(p: dict) -> str:
        return f"touches the {p['contact']}" if p["contact"] is not None else f"lands {1e3 * p['error']:.1f} mm off"

    def cell(c: int) -> str:
        return "(" + ",".join(str(int(x)) for x in mdp.coords[c]) + ")"

    # where the arm cannot follow the grid: the first few failing cells and moves, with the reason
    failing = [f"cell {cell(c)} {why(p)}" for c, p in zip(free, probes) if p["contact"] is not None or p["error"] > tol]
    failing += [f"halfway {cell(c)}->{cell(n)} {why(p)}" for (c, n), p in zip(edges, midway)
                if p["contact"] is not None or p["error"] > tol]
    return {
        "task": task,
        "build_s": build_s,
        "moves": moves,
        "attempted": attempted,
        "physically_blocked": physically_blocked,
        "fidelity": landed / attempted if attempted else float("nan"),
        "max_move_error_mm": 1e3 * max(errors, default=0.0),
        "moves_per_s": moves / secs,
        "moves_per_s_uncached": moves / secs_uncached,
        "kinematic_moves_per_s": moves / secs_kin,
        "disagreements": disagree,
        "cells": len(probes),
        "cells_ok": sum(p["contact"] is None and p["error"] <= env.landing_tolerance for p in probes),
        "max_cell_error_mm": 1e3 * max(p["error"] for p in probes),
        "edges": len(midway),
        "edges_ok": sum(p["contact"] is None and p["error"] <= env.landing_tolerance for p in midway),
        "tolerance_mm": 1e3 * env.landing_tolerance,
        "failing": failing[:MAX_FAILING] + ([f"... {len(failing) - MAX_FAILING} more"] if len(failing) > MAX_FAILING else []),
    }
