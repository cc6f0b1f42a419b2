"""Pinhole camera intrinsics and pixel ↔ camera (back-)projection.

Conventions: pixel ``(u, v)`` with ``u`` to the right and ``v`` down, pixel centres at integer
coordinates (OpenCV); camera frame ``X`` right, ``Y`` down, ``Z`` forward along the optical axis;
depth ``Z`` and camera coordinates in millimetres. Distortion follows OpenCV's
``(k1, k2, p1, p2[, k3, ...])`` model.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import yaml

__all__ = ["Intrinsics"]

# undistortPoints runs a fixed 5 iterations by default; iterate to convergence so that
# pixel → camera → pixel round trips are exact to well below a micro-pixel.
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)


@dataclass
class Intrinsics:
    """Pinhole intrinsics with optional OpenCV distortion.

    The constructor refuses non-finite values (``ValueError`` naming the field), non-positive
    focal lengths and image sizes that are not non-negative integers.

    Attributes:
        fx: Focal length along ``u`` in pixels.
        fy: Focal length along ``v`` in pixels.
        cx: Principal point ``u`` in pixels.
        cy: Principal point ``v`` in pixels.
        width: Image width in pixels (0 when unknown).
        height: Image height in pixels (0 when unknown).
        dist: OpenCV distortion coefficients ``(k1, k2, p1, p2[, k3, ...])``; empty for none.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int = 0
    height: int = 0
    dist: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        # a robot turns these into millimetres: NaN or inf here would reach every 3-D output
        for name in ("fx", "fy", "cx", "cy"):
            value = float(getattr(self, name))
            if not math.isfinite(value):
                raise ValueError(f"Intrinsics: {name} must be a finite number, got {value}")
            setattr(self, name, value)
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(
                f"Intrinsics: focal lengths must be positive, got fx={self.fx}, fy={self.fy}"
            )
        self.width, self.height = _size(self.width, "width"), _size(self.height, "height")
        self.dist = np.asarray(self.dist if self.dist is not None else [], np.float64).reshape(-1)
        if not np.isfinite(self.dist).all():
            raise ValueError(f"Intrinsics: dist must be finite, got {self.dist.tolist()}")

    @property
    def matrix(self) -> np.ndarray:
        """The 3×3 camera matrix ``K``."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], np.float64)

    @property
    def focal(self) -> float:
        """Mean focal length ``(fx + fy) / 2`` in pixels (for isotropic sizes)."""
        return 0.5 * self.fx + 0.5 * self.fy  # the same number as (fx + fy) / 2, never overflows

    @property
    def has_distortion(self) -> bool:
        """True when any distortion coefficient is non-zero."""
        return bool(np.any(self.dist != 0))

    @classmethod
    def from_dict(cls, data: dict, source: str = "dict") -> Intrinsics:
        """Build from a mapping with ``fx, fy, cx, cy`` (or a 3×3 ``K``) and optional extras.

        Accepts the synthetic generator's ``camera.json`` (``fx, fy, cx, cy, width, height,
        dist``), a ground-truth json holding a ``camera`` entry, and OpenCV-style ``K`` /
        ``camera_matrix`` with ``dist`` / ``dist_coeffs`` / ``D``.

        Raises:
            ValueError: naming ``source`` and the missing key or the bad value.
        """
        if "camera" in data and isinstance(data["camera"], dict):
            merged = {k: data[k] for k in ("width", "height") if k in data}
            merged.update(data["camera"])
            data = merged
        matrix = data.get("K", data.get("camera_matrix"))
        if isinstance(matrix, dict):  # OpenCV FileStorage style {rows, cols, data}
            matrix = matrix.get("data")
        values = {}
        if matrix is not None:
            k = np.asarray(matrix, np.float64).reshape(3, 3)
            values = {"fx": k[0, 0], "fy": k[1, 1], "cx": k[0, 2], "cy": k[1, 2]}
        for key in ("fx", "fy", "cx", "cy"):
            if key in data:
                values[key] = data[key]
            if key not in values:
                raise ValueError(f"{source}: camera intrinsics need '{key}' (or a 3x3 'K')")
        dist = data.get("dist", data.get("dist_coeffs", data.get("D")))
        if isinstance(dist, dict):
            dist = dist.get("data")
        try:
            return cls(
                **values,
                width=data.get("width", 0),
                height=data.get("height", 0),
                dist=np.zeros(0) if dist is None else dist,
            )
        except ValueError as err:
            raise ValueError(f"{source}: {err}") from err

    @classmethod
    def from_file(cls, path: str | Path) -> Intrinsics:
        """Load from a ``.json`` or ``.yaml``/``.yml`` file (see :meth:`from_dict`).

        Raises:
            FileNotFoundError: when ``path`` does not exist.
            ValueError: when the file cannot be parsed or lacks a key.
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"camera file not found: {path}")
        text = path.read_text()
        try:
            data = json.loads(text) if path.suffix.lower() == ".json" else yaml.safe_load(text)
        except (json.JSONDecodeError, yaml.YAMLError) as err:
            raise ValueError(f"{path}: cannot parse camera file ({err})") from err
        if not isinstance(data, dict):
            raise ValueError(f"{path}: expected a mapping of camera intrinsics")
        return cls.from_dict(data, source=str(path))

    def to_dict(self) -> dict:
        """JSON-ready mapping in the ``camera.json`` layout."""
        return {
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "width": self.width,
            "height": self.height,
            "dist": self.dist.tolist(),
        }

    def normalize(self, pixels: np.ndarray) -> np.ndarray:
        """Pixels ``[..., 2]`` → undistorted normalised coordinates ``[..., 2]`` (``X/Z, Y/Z``)."""
        pts = np.asarray(pixels, np.float64)
        flat = pts.reshape(-1, 2)
        if self.has_distortion and len(flat):
            out = cv2.undistortPoints(
                flat.reshape(-1, 1, 2), self.matrix, self.dist, criteria=_UNDISTORT_CRITERIA
            ).reshape(-1, 2)
        else:
            out = np.stack(
                [(flat[:, 0] - self.cx) / self.fx, (flat[:, 1] - self.cy) / self.fy], axis=1
            )
        return out.reshape(pts.shape)

    def pixel_to_camera(self, pixels: np.ndarray, depth: np.ndarray | float) -> np.ndarray:
        """Back-project pixels ``[..., 2]`` at depths ``Z`` (mm, broadcastable) to ``[..., 3]``."""
        xy = self.normalize(pixels)
        z = np.broadcast_to(np.asarray(depth, np.float64), xy.shape[:-1])
        return np.concatenate([xy * z[..., None], z[..., None]], axis=-1)

    def camera_to_pixel(self, points: np.ndarray) -> np.ndarray:
        """Project camera points ``[..., 3]`` (``Z > 0``) to pixels ``[..., 2]``."""
        pts = np.asarray(points, np.float64)
        flat = pts.reshape(-1, 3)
        x, y = flat[:, 0] / flat[:, 2], flat[:, 1] / flat[:, 2]
        if self.has_distortion:
            x, y = _distort(x, y, self.dist)
        uv = np.stack([self.fx * x + self.cx, self.fy * y + self.cy], axis=1)
        return uv.reshape(pts.shape[:-1] + (2,))


def _size(value, name: str) -> int:
    """An image side in pixels: a non-negative integer (``640.0`` from JSON is fine)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    if not (math.isfinite(v) and v >= 0 and v == int(v)):
        raise ValueError(f"Intrinsics: {name} must be an integer >= 0 (0: unknown), got {value!r}")
    return int(v)


def _distort(x: np.ndarray, y: np.ndarray, dist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV's radial-tangential model (k1, k2, p1, p2, k3, k4, k5, k6) on normalised points."""
    d = np.zeros(8)
    d[: min(8, len(dist))] = dist[:8]
    k1, k2, p1, p2, k3, k4, k5, k6 = d
    r2 = x * x + y * y
    radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return xd, yd
