"""The ``pybullet`` backend: panda-gym's Panda arm and scene under the grid MDP.

A discrete move is executed kinematically: inverse kinematics for the target cell centre
(gripper pointing down, as panda-gym's end-effector control), iterated until the end effector
is within ``ik_tolerance``, then ``set_joint_angles``. One panda-gym ``step`` would cover only
about half of a 0.05 m command, so the motor controller is not used. The move counts only if
the measured end effector lands within ``landing_tolerance`` of the cell centre and no part of
the arm touches the obstacle or the table; otherwise the arm is put back and the move is
*physically blocked* (``info["physically_blocked"]``), which the shipped geometries never
produce (``python -m hirlbench_panda.fidelity`` checks every cell).

Every IK solve starts from panda-gym's neutral pose, so the arm's posture is a function of its
cell alone: no drift of the redundant joint along a path, the same cell always gives the same
joints, and the solution can be cached per cell. The task samples nothing, so panda-gym 3.0.7's
reseeding of a ``Task`` on unseeded resets does not arise here.
"""

from __future__ import annotations


from typing import Any

import numpy as np
import panda_gym
from panda_gym.envs.robots.panda import Panda
from panda_gym.pybullet import PyBullet

from hirlbench.ui import quiet_stdout

from hirlbench_panda.envs import GridEnv
from hirlbench_panda.grid import GridGeometry

BASE_POSITION = (-0.6, 0.0, 0.0)  # panda-gym's Panda tasks
EE_ORIENTATION = (1.0, 0.0, 0.0, 0.0)  # gripper pointing down, as panda-gym's "ee" control
TARGET_RGBA = (0.1, 0.9, 0.1, 0.6)  # the current target
OTHER_TARGET_RGBA = (0.1, 0.4, 0.9, 0.25)  # targets still to come or already visited


class PandaGridEnv(GridEnv):
    """A hirlbench task with panda-gym's Panda arm in PyBullet (headless DIRECT, Tiny renderer).

    Extra info key: ``ee_error``, the measured end effector's distance (m) from its cell centre.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 1}
    backend = "pybullet"

    def __init__(
        self,
        task: "str | GridGeometry" = "reach",
        render_mode: str | None = None,
        *,
        landing_tolerance: float = 0.005,
        ik_tolerance: float = 1e-4,
        ik_iterations: int = 20,
        ik_cache: bool = True,
    ) -> None:
        super().__init__(task, render_mode)
        self.landing_tolerance = landing_tolerance
        self.ik_tolerance = ik_tolerance
        self.ik_iterations = ik_iterations
        self._ik_cache: dict[int, list[float]] | None = {} if ik_cache else None
        geo = self.mdp.geometry

        with quiet_stdout():  # pybullet's C code prints its connect options to stdout
            self.sim = PyBullet(render_mode="rgb_array", renderer="Tiny")
        with self.sim.no_rendering():
            self.robot = Panda(
                self.sim, block_gripper=True, base_position=np.array(BASE_POSITION), control_type="ee"
            )
            self.sim.create_plane(z_offset=-0.4)
            self.sim.create_table(length=1.1, width=0.7, height=0.4, x_offset=-0.3)
            self._target_bodies = []
            for i, t in enumerate(self.mdp.targets):
                name = f"target{i}"
                self.sim.create_sphere(
                    body_name=name,
                    radius=0.02,
                    mass=0.0,
                    ghost=True,
                    position=self.mdp.centres[t],
                    rgba_color=np.array(OTHER_TARGET_RGBA),
                )
                self._target_bodies.append(self.sim._bodies_idx[name])
            box = geo.physical_obstacle_box()
            self._obstacle = None
            if box is not None:
                low, high = box
                self.sim.create_box(
                    body_name="obstacle",
                    half_extents=(high - low) / 2,
                    mass=0.0,
                    position=(high + low) / 2,
                    rgba_color=np.array([0.55, 0.35, 0.2, 1.0]),
                )
                self._obstacle = self.sim._bodies_idx["obstacle"]
        self._pc = self.sim.physics_client
        self._arm = self.sim._bodies_idx["panda"]
        self._table = self.sim._bodies_idx["table"]
        self._arm_joints = [int(j) for j in self.robot.joint_indices[:7]]
        self._neutral = [[float(a)] for a in self.robot.neutral_joint_values[:7]]
        self._ee_link = self.robot.ee_link
        self._shown_subgoal = -1
        self.robot.set_joint_neutral()  # fingers closed (they stay so), arm neutral
        self._place_arm(self.mdp.start)

    # --- placement ------------------------------------------------------------------------
    def _set_joints(self, q: list[float]) -> None:
        self._pc.resetJointStatesMultiDof(self._arm, self._arm_joints, [[a] for a in q])

    def _read_ee(self) -> np.ndarray:
        return np.array(self._pc.getLinkState(self._arm, self._ee_link, computeForwardKinematics=True)[0])

    def _solve(self, cell: int) -> list[float]:
        """Arm joint angles that put the end effector at ``cell``'s centre (cached per cell)."""
        if self._ik_cache is None:
            return self._ik(self.mdp.centres[cell])
        q = self._ik_cache.get(cell)
        if q is None:
            q = self._ik_cache[cell] = self._ik(self.mdp.centres[cell])
        return q

    def _ik(self, goal: np.ndarray) -> list[float]:
        """Arm joint angles that put the end effector at ``goal``, by IK from the neutral pose."""
        self._pc.resetJointStatesMultiDof(self._arm, self._arm_joints, self._neutral)
        q: list[float] = []
        for _ in range(self.ik_iterations):
            # pybullet's IK linearises around the current joints: re-solving from the last
            # solution converges to ~0.1 mm where one call can be centimetres off
            q = list(
                self._pc.calculateInverseKinematics(self._arm, self._ee_link, goal, EE_ORIENTATION)[:7]
            )
            self._set_joints(q)
            if np.linalg.norm(self._read_ee() - goal) < self.ik_tolerance:
                break
        return q

    def _contact(self) -> str | None:
        """What the arm touches, if anything: "obstacle" or "table" (the base stands on the table)."""
        if self._obstacle is not None and self._pc.getClosestPoints(self._arm, self._obstacle, 0.0):
            return "obstacle"
        if any(p[3] != -1 for p in self._pc.getClosestPoints(self._arm, self._table, 0.0)):
            return "table"
        return None

    def probe(self, position: Any) -> dict[str, Any]:
        """Place the arm at ``position`` (m) by IK; report landing error (m) and contact; put it back."""
        goal = np.asarray(position, dtype=float)
        self._set_joints(self._ik(goal))
        report = {"error": float(np.linalg.norm(self._read_ee() - goal)), "contact": self._contact()}
        self._set_joints(self._q)
        return report

    def _place_arm(self, cell: int) -> None:
        self._q = self._solve(cell)
        self._set_joints(self._q)
        self._ee = self._read_ee()
        self._show_targets()

    def _move_arm(self, cell: int) -> str | None:
        q = self._solve(cell)
        self._set_joints(q)
        ee = self._read_ee()
        failure = self._contact()
        if failure is None and np.linalg.norm(ee - self.mdp.centres[cell]) > self.landing_tolerance:
            failure = "missed"
        if failure is not None:
            self._set_joints(self._q)
            return failure
        self._q, self._ee = q, ee
        return None

    def _ee_position(self) -> np.ndarray:
        return self._ee

    def _info(self, blocked: bool, physically_blocked: bool, reached: bool) -> dict[str, Any]:
        info = super()._info(blocked, physically_blocked, reached)
        info["ee_error"] = float(np.linalg.norm(self._ee - self.mdp.centres[self._cell]))
        return info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Move one cell (see :class:`GridEnv`), executed by the arm; re-highlight the target."""
        out = super().step(action)
        if out[4]["subgoal_reached"]:
            self._show_targets()
        return out

    def _show_targets(self) -> None:
        """Highlight the current target (only rendering depends on it)."""
        if self._shown_subgoal == self._subgoal:
            return
        for i, body in enumerate(self._target_bodies):
            rgba = TARGET_RGBA if i == self._subgoal else OTHER_TARGET_RGBA
            self._pc.changeVisualShape(body, -1, rgbaColor=rgba)
        self._shown_subgoal = self._subgoal

    def geometry(self) -> dict[str, Any]:
        """The task geometry plus this backend's physical settings."""
        return {
            **super().geometry(),
            "physics": {
                "robot": f"panda-gym {panda_gym.__version__} Panda, gripper blocked",
                "base_position": list(BASE_POSITION),
                "ee_orientation": list(EE_ORIENTATION),
                "landing_tolerance_m": self.landing_tolerance,
                "ik_tolerance_m": self.ik_tolerance,
                "ik_iterations": self.ik_iterations,
            },
        }

    # --- gymnasium ------------------------------------------------------------------------
    def render(self) -> np.ndarray | None:
        """An RGB frame of the scene when ``render_mode="rgb_array"``."""
        if self.render_mode != "rgb_array":
            return None
        return self.sim.render(
            width=480,
            height=360,
            target_position=np.array(self.mdp.geometry.origin),
            distance=0.9,
            yaw=45,
            pitch=-30,
        )

    def close(self) -> None:
        """Disconnect the PyBullet client."""
        self.sim.close()
