"""4×4 rigid transforms and the hand-eye chains that map camera points to the robot base.

A transform ``T_a_b`` maps points expressed in frame ``b`` into frame ``a``:
``p_a = T_a_b @ [p_b, 1]``. Units are whatever the points use (fruitnet uses millimetres).

Eye-in-hand (camera on the arm): ``T_base_cam = T_base_ee @ T_ee_cam``, where ``T_ee_cam`` comes
from hand-eye calibration and ``T_base_ee`` is the arm's end-effector pose for the frame (forward
kinematics). Eye-to-hand (fixed camera): ``T_base_cam`` is constant.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["HandEye", "apply_transform", "invert_transform", "rigid_transform"]


def rigid_transform(
    rotation: np.ndarray | None = None, translation: np.ndarray | None = None
) -> np.ndarray:
    """A 4×4 homogeneous transform from a 3×3 rotation (default identity) and a 3-vector.

    Raises:
        ValueError: when ``rotation`` is not a proper rotation (orthonormal, det +1).
    """
    t = np.eye(4)
    if rotation is not None:
        r = np.asarray(rotation, np.float64).reshape(3, 3)
        if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
            raise ValueError("rigid_transform: rotation must be orthonormal with det +1")
        t[:3, :3] = r
    if translation is not None:
        t[:3, 3] = np.asarray(translation, np.float64).reshape(3)
    return t


def invert_transform(transform: np.ndarray) -> np.ndarray:
    """Exact inverse of a rigid 4×4 transform (``Rᵀ``, ``-Rᵀ t``)."""
    t = _as_transform(transform)
    out = np.eye(4)
    out[:3, :3] = t[:3, :3].T
    out[:3, 3] = -t[:3, :3].T @ t[:3, 3]
    return out


def apply_transform(transform: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Map points ``[..., 3]`` through a 4×4 transform."""
    t = _as_transform(transform)
    pts = np.asarray(points, np.float64)
    return pts @ t[:3, :3].T + t[:3, 3]


def _as_transform(transform: np.ndarray) -> np.ndarray:
    t = np.asarray(transform, np.float64)
    if t.shape != (4, 4):
        raise ValueError(f"expected a 4x4 transform, got shape {t.shape}")
    return t


@dataclass
class HandEye:
    """Where the camera sits relative to the robot.

    Attributes:
        mode: ``"eye_in_hand"`` (camera on the end-effector) or ``"eye_to_hand"`` (fixed camera).
        cam_to_ee: ``T_ee_cam``, camera → end-effector (eye-in-hand calibration result).
        cam_to_base: ``T_base_cam``, camera → base (eye-to-hand calibration result).
    """

    mode: str = "eye_in_hand"
    cam_to_ee: np.ndarray | None = None
    cam_to_base: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.mode not in ("eye_in_hand", "eye_to_hand"):
            raise ValueError(
                f"HandEye: mode must be 'eye_in_hand' or 'eye_to_hand', got {self.mode!r}"
            )
        if self.mode == "eye_in_hand" and self.cam_to_ee is None:
            raise ValueError("HandEye: eye_in_hand needs cam_to_ee (T_ee_cam, 4x4)")
        if self.mode == "eye_to_hand" and self.cam_to_base is None:
            raise ValueError("HandEye: eye_to_hand needs cam_to_base (T_base_cam, 4x4)")
        if self.cam_to_ee is not None:
            self.cam_to_ee = _as_transform(self.cam_to_ee)
        if self.cam_to_base is not None:
            self.cam_to_base = _as_transform(self.cam_to_base)

    def camera_to_base(self, ee_pose: np.ndarray | None = None) -> np.ndarray | None:
        """``T_base_cam`` for one frame.

        Args:
            ee_pose: ``T_base_ee``, the end-effector pose in the base frame (eye-in-hand only).

        Returns:
            The 4×4 transform, or ``None`` for eye-in-hand without an end-effector pose.
        """
        if self.mode == "eye_to_hand":
            return self.cam_to_base
        if ee_pose is None:
            return None
        return _as_transform(ee_pose) @ self.cam_to_ee

    def to_base(
        self, points_cam: np.ndarray, ee_pose: np.ndarray | None = None
    ) -> np.ndarray | None:
        """Camera points ``[..., 3]`` → base frame, or ``None`` when the chain is incomplete."""
        t = self.camera_to_base(ee_pose)
        return None if t is None else apply_transform(t, points_cam)
