"""The panda tasks' self-checks, run by ``hirlbench tasks check`` (the spec's ``check``).

Three checks per task, each a row with ``check``, ``ok`` and what was measured:

1. the pybullet arm lands where the grid says: every free cell and the halfway point of every
   allowed move is probed, and random moves are played on both backends
   (:func:`hirlbench_panda.fidelity.measure`);
2. and 3. the batched grid (``BatchGridEnv``, what kinematic runs advance in lock-step) equals
   the single env of each backend move by move (:func:`hirlbench_panda.batch.compare_with_single_env`).
"""

from __future__ import annotations

from typing import Any

from hirlbench_panda.backends import BACKENDS


def check_task(name: str, *, moves: int = 2000, seed: int = 0) -> list[dict[str, Any]]:
    """The rows of ``hirlbench tasks check`` for task ``name``: ``moves`` random moves per check."""
    from hirlbench_panda.batch import compare_with_single_env
    from hirlbench_panda.fidelity import measure

    f = measure(name, moves, seed)
    landed = f["fidelity"] == 1.0 and f["cells_ok"] == f["cells"] and f["edges_ok"] == f["edges"]
    rows = [{
        "check": "pybullet arm lands where the grid says (cells, halfway points, random moves)",
        "ok": bool(landed and f["disagreements"] == 0 and f["physically_blocked"] == 0),
        "moves": f["moves"], "fidelity": round(f["fidelity"], 6), "backends_differ": f["disagreements"],
        "physically_blocked": f["physically_blocked"], "cells_ok": f"{f['cells_ok']}/{f['cells']}",
        "halfway_ok": f"{f['edges_ok']}/{f['edges']}", "max_landing_error_mm": round(f["max_move_error_mm"], 3),
        "pybullet_moves_per_s": round(f["moves_per_s"]), "kinematic_moves_per_s": round(f["kinematic_moves_per_s"]),
        "failing": "; ".join(f["failing"]) or "none",
    }]
    for backend in BACKENDS:
        r = compare_with_single_env(name, backend, 4, moves, seed)
        rows.append({
            "check": f"batched grid = the {backend} env, move by move (4 copies)",
            "ok": r["differences"] == 0 and r["physically_blocked"] == 0,
            "moves": r["moves"], "differences": r["differences"], "physically_blocked": r["physically_blocked"],
            "goals": r["goals"], "truncations": r["truncations"], "blocked_by_grid": r["blocked_by_grid"],
        })
    return rows
