"""What the participant sees of the task: the pybullet camera image and where things are on it.

The image is the environment's own ``render()`` (panda-gym's Panda scene, Tiny renderer). The
overlay (the robot's next move as an arrow, the six take-over directions, the current target)
is drawn by the page at pixel positions projected here with the same camera as
``PandaGridEnv.render``; ``tests/test_teach_view.py`` checks that the projection lands on the
target sphere of the rendered image, so a camera change cannot silently misplace the overlay.
"""

from __future__ import annotations

import io
from typing import Any

import numpy as np
import pybullet
from PIL import Image

#: the camera of ``hirlbench_panda.pybullet_env.PandaGridEnv.render``
WIDTH, HEIGHT = 480, 360
DISTANCE, YAW, PITCH, FOV = 0.9, 45.0, -30.0, 60.0
NEAR, FAR = 0.1, 100.0


def _matrices(target: np.ndarray) -> np.ndarray:
    view = pybullet.computeViewMatrixFromYawPitchRoll(
        cameraTargetPosition=[float(x) for x in target], distance=DISTANCE, yaw=YAW, pitch=PITCH,
        roll=0, upAxisIndex=2,
    )
    proj = pybullet.computeProjectionMatrixFOV(fov=FOV, aspect=WIDTH / HEIGHT, nearVal=NEAR, farVal=FAR)
    # pybullet's matrices are column-major 4x4
    return np.asarray(proj, dtype=float).reshape(4, 4).T @ np.asarray(view, dtype=float).reshape(4, 4).T


def project(points: np.ndarray, origin: Any) -> np.ndarray:
    """Pixel (x, y) of 3-D points (m) in the rendered image whose camera looks at ``origin``."""
    pts = np.atleast_2d(np.asarray(points, dtype=float))
    clip = _matrices(np.asarray(origin, dtype=float)) @ np.c_[pts, np.ones(len(pts))].T
    ndc = clip[:3] / clip[3]
    return np.c_[(ndc[0] + 1) / 2 * WIDTH, (1 - ndc[1]) / 2 * HEIGHT]


def png(image: np.ndarray) -> bytes:
    """PNG bytes of an RGB array."""
    buf = io.BytesIO()
    Image.fromarray(np.asarray(image, dtype=np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


def overlay(env: Any, geometry: dict[str, Any]) -> dict[str, Any] | None:
    """Pixel positions for the page: end effector, one cell along each move, the targets.

    ``geometry`` is ``env.geometry()`` (origin, cell size, targets in metres); None when the task
    does not describe itself that way (a plugin task): the page then shows the image alone.
    """
    try:
        origin = np.asarray(geometry["origin"], dtype=float)
        size = float(geometry["cell_size"])
        targets = np.asarray(geometry["targets_m"], dtype=float).reshape(-1, 3)
        ee = origin + size * np.asarray(env.cell, dtype=float)
        subgoal = int(getattr(env, "subgoal", 0))
    except (KeyError, AttributeError, TypeError, ValueError):
        return None
    moves = ee + size * np.asarray(MOVES, dtype=float)
    px = project(np.vstack([ee, moves, targets]), origin)
    r = lambda p: [round(float(p[0]), 1), round(float(p[1]), 1)]  # noqa: E731
    return {
        "width": WIDTH,
        "height": HEIGHT,
        "ee": r(px[0]),
        "moves": [r(p) for p in px[1:7]],
        "targets": [r(p) for p in px[7:]],
        "current_target": subgoal,
    }


def trail(geometry: dict[str, Any], cell_from: Any, cell_to: Any) -> dict[str, Any] | None:
    """Pixel positions of a move from ``cell_from`` to ``cell_to`` (grid cells), for the page's trail.

    None when the task does not describe its geometry (the page then names the move only).
    """
    try:
        origin = np.asarray(geometry["origin"], dtype=float)
        size = float(geometry["cell_size"])
        pts = origin + size * np.asarray([cell_from, cell_to], dtype=float)
    except (KeyError, TypeError, ValueError):
        return None
    px = project(pts, origin)
    return {"from": [round(float(px[0][0]), 1), round(float(px[0][1]), 1)],
            "to": [round(float(px[1][0]), 1), round(float(px[1][1]), 1)]}


#: unit moves of the six actions (+x, -x, +y, -y, +z, -z), docs/tasks.md
MOVES = ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1))
ACTION_NAMES = ("+x", "-x", "+y", "-y", "+z", "-z")
