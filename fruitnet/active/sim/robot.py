"""Reachability of eye-in-hand camera poses on a Franka Panda (pybullet_data's ``panda.urdf``).

The arm lives in its own pybullet ``DIRECT`` client, so it never appears in the camera frames.
The camera is rigidly mounted on the hand: its optical centre sits at ``camera_in_hand_m`` in the
hand frame and its OpenCV axes coincide with the hand's (the optical axis is the hand's ``z``, the
approach direction of the gripper). A pose is reachable when
``calculateInverseKinematics`` (damped least squares, started from the rest configuration for
every query so that the answer never depends on earlier queries, then from a few other
configurations while it fails), clipped to the joint limits, puts the hand, checked by forward
kinematics, within the position and axis tolerances.
"""

from __future__ import annotations

import os

import numpy as np
from numpy.typing import ArrayLike

from fruitnet.active.sim.build import require_pybullet
from fruitnet.active.sim.camera import CameraPose

__all__ = ["PandaArm", "rotation_to_quaternion"]

# the rest configuration: elbow up, the hand about 0.3 m ahead of the base and 0.7 m up, its z
# axis (the optical axis) pointing straight ahead, x to the right and y down like an upright
# camera, every joint well inside its range (the stretched-out pose puts joint 6 at its limit)
_REST = (0.0, -0.9, 0.0, -2.4, 0.0, 3.07, 2.356)
# further IK starts (elbow / wrist variants) tried when the first one fails
_SEEDS = (
    (0.0, -0.5, 0.0, -2.4, 0.0, 3.4, 2.356),
    (0.0, -1.2, 0.0, -2.8, 0.0, 3.1, 2.356),
    (0.6, -0.3, -0.6, -2.2, 0.3, 3.3, 2.0),
)


def rotation_to_quaternion(r: np.ndarray) -> np.ndarray:
    """Rotation matrix (3×3, columns = frame axes in the world) → quaternion ``(x, y, z, w)``."""
    m = np.asarray(r, np.float64)
    tr = np.trace(m)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4]
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        q = np.zeros(4)
        q[i] = s / 4
        q[j] = (m[j, i] + m[i, j]) / s
        q[k] = (m[k, i] + m[i, k]) / s
        q[3] = (m[k, j] - m[j, k]) / s
    q = np.asarray(q, np.float64)
    return q / np.linalg.norm(q)


class PandaArm:
    """A fixed-base Franka Panda used to decide whether camera poses are reachable.

    Args:
        camera_in_hand_m: Camera optical centre in the hand frame, metres.
        position_tol_mm: Largest accepted hand position error.
        axis_tol_deg: Largest accepted angle between the wanted and the reached optical axis.
        restarts: IK refinements from the previous solution (pybullet's IK is one local solve).
        iterations: Iterations of each IK solve.
        rest: The 7 arm joint values of the rest configuration (the first IK start).
    """

    def __init__(
        self,
        *,
        camera_in_hand_m: ArrayLike = (0.0, 0.06, 0.0),
        position_tol_mm: float = 10.0,
        axis_tol_deg: float = 8.0,
        restarts: int = 2,
        iterations: int = 100,
        rest: ArrayLike | None = None,
    ) -> None:
        self._p = p = require_pybullet()
        import pybullet_data

        self._client = p.connect(p.DIRECT)
        urdf = os.path.join(pybullet_data.getDataPath(), "franka_panda", "panda.urdf")
        self._body = p.loadURDF(urdf, useFixedBase=True, physicsClientId=self._client)
        count = p.getNumJoints(self._body, physicsClientId=self._client)
        joints = [p.getJointInfo(self._body, j, physicsClientId=self._client) for j in range(count)]
        self._hand = next(j[0] for j in joints if j[12] == b"panda_hand")
        self._movable = [j[0] for j in joints if j[2] != p.JOINT_FIXED]
        self._arm = [j[0] for j in joints if j[2] == p.JOINT_REVOLUTE]
        self._lower = np.array([joints[j][8] for j in self._movable])
        self._upper = np.array([joints[j][9] for j in self._movable])
        self._rest = np.array([*(_REST if rest is None else rest), 0.02, 0.02])
        self._seeds = [tuple(self._rest[:7]), *_SEEDS]
        self.camera_in_hand = np.asarray(camera_in_hand_m, np.float64).reshape(3)
        self.position_tol = position_tol_mm / 1000.0
        self.axis_tol = np.radians(axis_tol_deg)
        self.restarts = int(restarts)
        self.iterations = int(iterations)
        self.base_position = np.zeros(3)
        self.last_error: tuple[float, float] = (np.inf, np.inf)

    def close(self) -> None:
        """Disconnect the arm's pybullet client."""
        if self._client is not None:
            self._p.disconnect(physicsClientId=self._client)
            self._client = None

    def place_base(self, position: ArrayLike, forward: ArrayLike) -> None:
        """Put the base at ``position`` (world m), its ``x`` axis along horizontal ``forward``."""
        f = np.asarray(forward, np.float64) * [1.0, 1.0, 0.0]
        yaw = float(np.arctan2(f[1], f[0]))
        self.base_position = np.asarray(position, np.float64).reshape(3)
        orn = self._p.getQuaternionFromEuler([0.0, 0.0, yaw])
        self._p.resetBasePositionAndOrientation(
            self._body, self.base_position.tolist(), orn, physicsClientId=self._client
        )

    def _set_joints(self, values: np.ndarray) -> None:
        for j, q in zip(self._movable, values):
            self._p.resetJointState(self._body, j, float(q), physicsClientId=self._client)

    def hand_target(self, pose: CameraPose) -> tuple[np.ndarray, np.ndarray]:
        """Hand position (m) and hand rotation (columns = hand axes in the world) for ``pose``."""
        r_world = pose.rotation.T  # camera axes as columns = hand axes
        return pose.position - r_world @ self.camera_in_hand, r_world

    def _fk(self) -> tuple[np.ndarray, np.ndarray]:
        state = self._p.getLinkState(
            self._body, self._hand, computeForwardKinematics=True, physicsClientId=self._client
        )
        return np.asarray(state[4]), np.asarray(self._p.getMatrixFromQuaternion(state[5])).reshape(
            3, 3
        )

    def rest_camera(self) -> tuple[np.ndarray, np.ndarray]:
        """Camera position (m) and rotation (columns = camera axes) at rest, in the base frame."""
        orn = self._p.getBasePositionAndOrientation(self._body, physicsClientId=self._client)
        self._p.resetBasePositionAndOrientation(
            self._body, [0, 0, 0], [0, 0, 0, 1], physicsClientId=self._client
        )
        self._set_joints(self._rest)
        position, rotation = self._fk()
        self._p.resetBasePositionAndOrientation(self._body, *orn, physicsClientId=self._client)
        return position + rotation @ self.camera_in_hand, rotation

    def solve(self, pose: CameraPose) -> tuple[np.ndarray, float, float]:
        """IK for ``pose``: joint values, position error (mm) and optical-axis error (deg).

        Starts from the rest configuration, then from the other seeds while the result is out
        of tolerance; returns the best try.
        """
        p, c = self._p, self._client
        position, r_world = self.hand_target(pose)
        quat = rotation_to_quaternion(r_world).tolist()
        best = (self._rest, np.inf, np.inf)
        for seed in self._seeds:
            q = np.array([*seed, 0.02, 0.02])
            self._set_joints(q)
            for _ in range(1 + self.restarts):
                sol = p.calculateInverseKinematics(
                    self._body, self._hand, position.tolist(), quat,
                    maxNumIterations=self.iterations, residualThreshold=1e-5, physicsClientId=c,
                )  # fmt: skip
                q = np.clip(np.asarray(sol, np.float64), self._lower, self._upper)
                self._set_joints(q)
            reached, rotation = self._fk()
            pos_err = float(np.linalg.norm(reached - position) * 1000.0)
            cos = float(np.clip(rotation[:, 2] @ r_world[:, 2], -1.0, 1.0))
            ang_err = float(np.degrees(np.arccos(cos)))
            if pos_err + ang_err < best[1] + best[2]:
                best = (q, pos_err, ang_err)
            if pos_err <= self.position_tol * 1000.0 and np.radians(ang_err) <= self.axis_tol:
                break
        return best

    def reachable(self, pose: CameraPose) -> bool:
        """True when IK reaches ``pose`` within the tolerances (errors kept in ``last_error``)."""
        _, pos_err, ang_err = self.solve(pose)
        self.last_error = (pos_err, ang_err)
        return pos_err <= self.position_tol * 1000.0 and np.radians(ang_err) <= self.axis_tol
