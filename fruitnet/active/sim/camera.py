"""Camera geometry of the simulator: poses, pybullet view/projection matrices, exact sphere masks.

Conventions follow :mod:`fruitnet.structures.camera`: the camera frame is OpenCV's (``X`` right,
``Y`` down, ``Z`` forward), pixel centres sit at integer ``(u, v)`` and everything a user sees is
in millimetres, while the pybullet world is in metres with ``z`` up.

pybullet's TinyRenderer samples pixel ``u`` where normalised device ``x = 2u / W - 1`` and flips
rows (``v = H - 1 - (y_ndc + 1) H / 2``), so the OpenGL projection built by
:func:`projection_matrix` carries a half-pixel shift that makes a rendered sphere's silhouette
coincide with :func:`sphere_mask`, the exact perspective projection of the same sphere.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from fruitnet.structures.camera import Intrinsics

__all__ = [
    "CameraPose",
    "linearize_depth",
    "projection_matrix",
    "sphere_area",
    "sphere_box",
    "sphere_boxes",
    "sphere_mask",
    "view_matrix",
]


def _vec3(value: ArrayLike, name: str) -> np.ndarray:
    arr = np.asarray(value, np.float64).reshape(-1)
    if arr.shape != (3,) or not np.isfinite(arr).all():
        raise ValueError(f"CameraPose: {name} must be 3 finite numbers (metres), got {value!r}")
    return arr


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


@dataclass
class CameraPose:
    """A camera looking from ``position`` at ``look_at`` (world metres, ``z`` up).

    Attributes:
        position: Optical centre in the world, metres.
        look_at: The point the optical axis passes through, metres.
        up: World direction that appears up in the image (must not be parallel to the axis).
        robot_base: Where a robot carrying the camera has its base for this approach:
            ``(x, y, z, yaw)`` (metres, radians), or ``None``. :meth:`OrchardSim.start_pose`
            sets it when the Panda's base follows the target and
            :meth:`OrchardSim.offset_pose` keeps it, so reachability depends on the pose alone.
    """

    position: np.ndarray
    look_at: np.ndarray
    up: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    robot_base: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.position = _vec3(self.position, "position")
        self.look_at = _vec3(self.look_at, "look_at")
        self.up = _vec3(self.up, "up")
        if self.robot_base is not None:
            base = np.asarray(self.robot_base, np.float64).reshape(-1)
            if base.shape != (4,) or not np.isfinite(base).all():
                raise ValueError(
                    f"CameraPose: robot_base must be (x, y, z, yaw), got {self.robot_base!r}"
                )
            self.robot_base = base
        forward = self.look_at - self.position
        if np.linalg.norm(forward) < 1e-9:
            raise ValueError(
                "CameraPose: position and look_at coincide; the optical axis is undefined"
            )
        if np.linalg.norm(_cross(forward, self.up)) < 1e-9 * np.linalg.norm(
            forward
        ) * np.linalg.norm(self.up):
            raise ValueError(
                "CameraPose: up is parallel to the optical axis; pick another up vector"
            )

    @property
    def rotation(self) -> np.ndarray:
        """World → camera rotation ``R`` (3×3): rows = the camera ``x, y, z`` axes in the world."""
        key = (*self.position.tolist(), *self.look_at.tolist(), *self.up.tolist())
        if getattr(self, "_rotation_key", None) != key:  # fields may be reassigned
            z = self.look_at - self.position
            z /= np.linalg.norm(z)
            x = _cross(z, self.up)
            x /= np.linalg.norm(x)
            self._rotation = np.stack([x, _cross(z, x), z])
            self._rotation_key = key
        return self._rotation.copy()

    @property
    def distance_mm(self) -> float:
        """Distance from the optical centre to ``look_at`` in millimetres."""
        return float(np.linalg.norm(self.look_at - self.position) * 1000.0)

    def world_to_camera_mm(self, points: ArrayLike) -> np.ndarray:
        """World points ``[..., 3]`` (metres) → camera-frame points ``[..., 3]`` in millimetres."""
        pts = np.asarray(points, np.float64)
        return (pts - self.position) @ self.rotation.T * 1000.0

    def camera_mm_to_world(self, points: ArrayLike) -> np.ndarray:
        """Camera-frame points ``[..., 3]`` (millimetres) → world points ``[..., 3]`` in metres."""
        pts = np.asarray(points, np.float64)
        return pts / 1000.0 @ self.rotation + self.position

    def to_dict(self) -> dict:
        """JSON-ready mapping (lists of floats, metres; ``robot_base`` only when set)."""
        out = {k: getattr(self, k).tolist() for k in ("position", "look_at", "up")}
        if self.robot_base is not None:
            out["robot_base"] = self.robot_base.tolist()
        return out

    @classmethod
    def from_dict(cls, data: dict) -> CameraPose:
        """Inverse of :meth:`to_dict`."""
        keys = ("position", "look_at", "up", "robot_base")
        return cls(**{k: data[k] for k in keys if k in data})


def view_matrix(pose: CameraPose) -> list[float]:
    """pybullet (OpenGL, column-major) view matrix of ``pose``.

    The OpenGL eye frame is the OpenCV camera frame with ``y`` and ``z`` negated.
    """
    r = pose.rotation * np.array([[1.0], [-1.0], [-1.0]])
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = -r @ pose.position
    return m.T.reshape(-1).tolist()


def projection_matrix(intrinsics: Intrinsics, near: float, far: float) -> list[float]:
    """pybullet (OpenGL, column-major) projection matrix reproducing ``intrinsics`` exactly.

    Args:
        intrinsics: Pinhole intrinsics with ``width`` and ``height`` set; distortion is refused.
        near: Near clipping plane, metres.
        far: Far clipping plane, metres.
    """
    w, h = intrinsics.width, intrinsics.height
    if w <= 0 or h <= 0:
        raise ValueError("projection_matrix: intrinsics need width and height > 0")
    if intrinsics.has_distortion:
        raise ValueError(
            "projection_matrix: the renderer is a pinhole; distortion is not supported"
        )
    if not 0 < near < far:
        raise ValueError(f"projection_matrix: need 0 < near < far, got near={near}, far={far}")
    p = np.zeros((4, 4))
    p[0, 0] = 2.0 * intrinsics.fx / w
    p[1, 1] = 2.0 * intrinsics.fy / h
    p[0, 2] = 1.0 - 2.0 * intrinsics.cx / w  # TinyRenderer: u = (x_ndc + 1) W / 2
    p[1, 2] = 2.0 * (intrinsics.cy + 1.0) / h - 1.0  # v = H - 1 - (y_ndc + 1) H / 2
    p[2, 2] = -(far + near) / (far - near)
    p[2, 3] = -2.0 * far * near / (far - near)
    p[3, 2] = -1.0
    return p.T.reshape(-1).tolist()


def linearize_depth(buffer: np.ndarray, near: float, far: float) -> np.ndarray:
    """OpenGL depth buffer ``d`` in [0, 1] → depth along the optical axis in millimetres (float32).

    ``z = far · near / (far − (far − near) · d)``; pixels at the far plane (nothing hit) are 0.
    float32 is exact enough: at 0.3 m the rounding error is below a micrometre.
    """
    d = np.asarray(buffer, np.float32)
    z = np.float32(far * near * 1000.0) / (np.float32(far) - np.float32(far - near) * d)
    z[d >= 1.0] = 0.0
    return z


def sphere_boxes(centers_mm: ArrayLike, radii_mm: ArrayLike, intrinsics: Intrinsics) -> np.ndarray:
    """Pixel ranges ``(K, 4)`` = ``u0, v0, u1, v1`` (exclusive ends) of spheres' projections.

    Closed form: the planes ``x = a·z`` through the optical centre tangent to a sphere ``(c, r)``
    have ``a = (X Z ± r √(X² + Z² − r²)) / (Z² − r²)``, and likewise in ``y``. The ranges are not
    clipped to the image. Rows of spheres not entirely in front of the camera (``Z <= r``: an
    unbounded projection) are ``-1``.
    """
    c = np.asarray(centers_mm, np.float64).reshape(-1, 3)
    r = np.asarray(radii_mm, np.float64).reshape(-1)
    out = np.full((len(c), 4), -1, np.int64)
    ok = c[:, 2] > r
    if not ok.any():
        return out
    x, y, z, rr = c[ok, 0], c[ok, 1], c[ok, 2], r[ok]
    den = z * z - rr * rr
    cols = []
    for t, f, cc in ((x, intrinsics.fx, intrinsics.cx), (y, intrinsics.fy, intrinsics.cy)):
        half = rr * np.sqrt(np.maximum(t * t + z * z - rr * rr, 0.0))
        cols.append(
            (np.floor(f * (t * z - half) / den + cc), np.ceil(f * (t * z + half) / den + cc) + 1)
        )
    (u0, u1), (v0, v1) = cols
    out[ok] = np.stack([u0, v0, u1, v1], 1).astype(np.int64)
    return out


def sphere_box(
    center_mm: ArrayLike, radius_mm: float, intrinsics: Intrinsics
) -> tuple[int, int, int, int] | None:
    """:func:`sphere_boxes` of one sphere as a tuple, ``None`` when ``Z <= r``."""
    box = sphere_boxes(center_mm, [radius_mm], intrinsics)[0]
    return None if box[0] == -1 and box[2] == -1 else tuple(int(v) for v in box)


def sphere_area(centers_mm: ArrayLike, radii_mm: ArrayLike, intrinsics: Intrinsics) -> np.ndarray:
    """Area in pixels² of spheres' full projections (ellipses; ``inf`` where ``Z <= r``).

    ``π fx fy r² √(|c|² − r²) / (Z² − r²)^(3/2)``, from the image conic ``(|c|² − r²) I − c cᵀ``.
    """
    c = np.asarray(centers_mm, np.float64).reshape(-1, 3)
    r = np.asarray(radii_mm, np.float64).reshape(-1)
    out = np.full(len(c), np.inf)
    ok = c[:, 2] > r
    d2, z2, r2 = (c[ok] ** 2).sum(1), c[ok, 2] ** 2, r[ok] ** 2
    out[ok] = np.pi * intrinsics.fx * intrinsics.fy * r2 * np.sqrt(d2 - r2) / (z2 - r2) ** 1.5
    return out


def sphere_mask(
    center_mm: ArrayLike, radius_mm: float, intrinsics: Intrinsics, box: tuple[int, int, int, int]
) -> np.ndarray:
    """Exact projection of a sphere on the pixel grid of ``box`` (from :func:`sphere_box`).

    A pixel is inside iff its ray passes within ``radius_mm`` of the centre (in front of the
    camera): ``|c|²|x|² − (c·x)² <= r²|x|²`` with ``x = ((u − cx)/fx, (v − cy)/fy, 1)``.

    Returns:
        Bool array ``(v1 − v0, u1 − u0)`` for the rows ``v0..v1`` and columns ``u0..u1``.
    """
    c = np.asarray(center_mm, np.float64)
    u0, v0, u1, v1 = box
    xs = (np.arange(u0, u1, dtype=np.float64) - intrinsics.cx) / intrinsics.fx
    ys = (np.arange(v0, v1, dtype=np.float64) - intrinsics.cy) / intrinsics.fy
    x, y = xs[None, :], ys[:, None]
    norm2 = x * x + y * y + 1.0
    dot = c[0] * x + c[1] * y + c[2]
    return ((c @ c - radius_mm**2) * norm2 <= dot * dot) & (dot > 0)
