"""Pinhole camera of the synthetic orchard (no distortion).

Camera frame: x right, y down, z forward (mm). Pixel centres sit at integer coordinates
(OpenCV convention), so the principal point of a W×H image is ``((W-1)/2, (H-1)/2)``.

Sphere projection: a sphere of diameter D at depth Z is drawn as the disc of radius
``r_px = fx · (D/2) / Z`` around the projection of its centre (the weak-perspective
approximation of the exact ellipse; used consistently for drawing, masks, depth and ground truth).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics in pixels.

    Attributes:
        fx: Focal length along x.
        fy: Focal length along y.
        cx: Principal point x.
        cy: Principal point y.
        width: Image width.
        height: Image height.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @classmethod
    def for_size(cls, width: int, height: int | None = None, hfov_deg: float = 50.0) -> Camera:
        """A camera with the given horizontal field of view (square pixels)."""
        height = height or width
        f = (width / 2) / math.tan(math.radians(hfov_deg) / 2)
        return cls(f, f, (width - 1) / 2, (height - 1) / 2, width, height)

    def project(self, points: np.ndarray) -> np.ndarray:
        """``[N, 3]`` camera-frame mm → ``[N, 2]`` pixel ``u, v``."""
        p = np.asarray(points, np.float64).reshape(-1, 3)
        return np.stack(
            [self.fx * p[:, 0] / p[:, 2] + self.cx, self.fy * p[:, 1] / p[:, 2] + self.cy], 1
        )

    def unproject(self, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Pixels ``[N, 2]`` at depths ``[N]`` (mm) → camera-frame ``[N, 3]`` mm."""
        uv = np.asarray(uv, np.float64).reshape(-1, 2)
        z = np.asarray(z, np.float64).reshape(-1)
        return np.stack(
            [(uv[:, 0] - self.cx) / self.fx * z, (uv[:, 1] - self.cy) / self.fy * z, z], 1
        )

    def sphere_radius_px(self, diameter_mm: float, depth_mm: float) -> float:
        """Projected radius ``fx · (D/2) / Z`` (module docstring)."""
        return self.fx * diameter_mm / 2 / depth_mm

    def to_dict(self) -> dict:
        """``camera.json`` form: intrinsics, size and zero distortion."""
        return {
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "width": self.width,
            "height": self.height,
            "dist": [0.0] * 5,
        }
