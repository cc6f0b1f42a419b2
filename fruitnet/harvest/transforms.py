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

__all__ = [
    "HandEye",
    "apply_transform",
    "check_transform",
    "invert_transform",
    "rigid_transform",
    "try_apply_transform",
]


def rigid_transform(
    rotation: np.ndarray | None = None, translation: np.ndarray | None = None
) -> np.ndarray:
    """A 4×4 homogeneous transform from a 3×3 rotation (default identity) and a 3-vector.

    Raises:
        ValueError: when ``rotation`` is not a finite proper rotation (orthonormal, det +1) or
            ``translation`` is not 3 finite numbers.
    """
    t = np.eye(4)
    if rotation is not None:
        r = np.asarray(rotation, np.float64)
        if r.size != 9 or not np.isfinite(r).all():
            raise ValueError(
                f"rigid_transform: rotation must be 3x3 finite numbers, got {r.tolist()}"
            )
        r = r.reshape(3, 3)
        if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
            raise ValueError("rigid_transform: rotation must be orthonormal with det +1")
        t[:3, :3] = r
    if translation is not None:
        v = np.asarray(translation, np.float64)
        if v.size != 3 or not np.isfinite(v).all():
            raise ValueError(
                f"rigid_transform: translation must be 3 finite numbers, got {v.tolist()}"
            )
        t[:3, 3] = v.reshape(3)
    return t


def invert_transform(transform: np.ndarray) -> np.ndarray:
    """Exact inverse of a rigid 4×4 transform (``Rᵀ``, ``-Rᵀ t``).

    Raises:
        ValueError: when ``transform`` is not a finite 4×4 or its inverse overflows.
    """
    t = check_transform(transform, "invert_transform: transform")
    out = np.eye(4)
    out[:3, :3] = t[:3, :3].T
    with np.errstate(over="ignore", invalid="ignore"):
        out[:3, 3] = -t[:3, :3].T @ t[:3, 3]
    if not np.isfinite(out).all():
        raise ValueError("invert_transform: the inverse overflows float64; check the transform")
    return out


def apply_transform(transform: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Map points ``[..., 3]`` through a 4×4 transform.

    Raises:
        ValueError: when ``transform`` is not a finite 4×4, ``points`` are not finite
            ``[..., 3]`` or the mapped points overflow float64.
    """
    t = check_transform(transform, "apply_transform: transform")
    pts = np.asarray(points, np.float64)
    if pts.shape[-1:] != (3,) or not np.isfinite(pts).all():
        raise ValueError(
            f"apply_transform: points must be finite [..., 3], got shape {pts.shape}"
            + ("" if pts.shape[-1:] != (3,) else " holding NaN or inf")
        )
    out = try_apply_transform(t, pts)
    if out is None:
        raise ValueError(
            "apply_transform: the mapped points overflow float64; check the units of the "
            "points and the transform"
        )
    return out


def try_apply_transform(transform: np.ndarray, points: np.ndarray) -> np.ndarray | None:
    """:func:`apply_transform` of a finite 4×4, or ``None`` where it would raise for the points
    (non-finite points, overflow): for results that carry a reason instead of raising."""
    t = np.asarray(transform, np.float64)
    pts = np.asarray(points, np.float64)
    with np.errstate(over="ignore", invalid="ignore"):
        out = pts @ t[:3, :3].T + t[:3, 3]
    return out if np.isfinite(out).all() else None


def check_transform(transform: np.ndarray, name: str = "transform") -> np.ndarray:
    """``transform`` as a float64 4×4 array.

    Raises:
        ValueError: naming ``name`` when the shape is not 4×4 or a value is NaN or infinite.
    """
    t = np.asarray(transform, np.float64)
    if t.shape != (4, 4):
        raise ValueError(f"{name}: expected a 4x4 transform, got shape {t.shape}")
    if not np.isfinite(t).all():
        raise ValueError(f"{name}: transform must be finite (no NaN or inf), got {t.tolist()}")
    return t


@dataclass
class HandEye:
    """Where the camera sits relative to the robot.

    The constructor refuses transforms that are not finite 4×4 arrays (``ValueError`` naming
    the field).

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
            self.cam_to_ee = check_transform(self.cam_to_ee, "HandEye: cam_to_ee")
        if self.cam_to_base is not None:
            self.cam_to_base = check_transform(self.cam_to_base, "HandEye: cam_to_base")

    def camera_to_base(self, ee_pose: np.ndarray | None = None) -> np.ndarray | None:
        """``T_base_cam`` for one frame.

        Args:
            ee_pose: ``T_base_ee``, the end-effector pose in the base frame (eye-in-hand only).

        Returns:
            The 4×4 transform, or ``None`` for eye-in-hand without an end-effector pose.

        Raises:
            ValueError: when ``ee_pose`` is not a finite 4×4 or the chain overflows.
        """
        if self.mode == "eye_to_hand":
            return self.cam_to_base
        if ee_pose is None:
            return None
        pose = check_transform(ee_pose, "HandEye.camera_to_base: ee_pose")
        with np.errstate(over="ignore", invalid="ignore"):
            chain = pose @ self.cam_to_ee
        if not np.isfinite(chain).all():
            raise ValueError("HandEye.camera_to_base: ee_pose @ cam_to_ee overflows float64")
        return chain

    def to_base(
        self, points_cam: np.ndarray, ee_pose: np.ndarray | None = None
    ) -> np.ndarray | None:
        """Camera points ``[..., 3]`` → base frame, or ``None`` when the chain is incomplete.

        Raises:
            ValueError: as :meth:`camera_to_base` and :func:`apply_transform`.
        """
        t = self.camera_to_base(ee_pose)
        return None if t is None else apply_transform(t, points_cam)
