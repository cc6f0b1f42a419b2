"""The synthetic orchard's camera: an undistorted :class:`~fruitnet.structures.camera.Intrinsics`.

Camera frame: x right, y down, z forward (mm). Pixel centres sit at integer coordinates
(OpenCV convention), so the principal point of a W×H image is ``((W-1)/2, (H-1)/2)``. The
generator projects and back-projects with the same ``Intrinsics`` the harvest code reads from
``camera.json``, so the two cannot drift apart.

Sphere projection: a sphere of diameter D at depth Z is drawn as the disc of radius
``r_px = fx · (D/2) / Z`` around the projection of its centre (the weak-perspective
approximation of the exact ellipse; used consistently for drawing, masks, depth and ground truth).
"""

from __future__ import annotations

import math

import numpy as np

from fruitnet.structures.camera import Intrinsics


def camera_for_size(width: int, height: int | None = None, hfov_deg: float = 50.0) -> Intrinsics:
    """Square-pixel intrinsics of a ``width × height`` image with the given horizontal field of view
    and zero distortion (``dist`` holds five zeros, the ``camera.json`` layout)."""
    height = height or width
    f = (width / 2) / math.tan(math.radians(hfov_deg) / 2)
    return Intrinsics(f, f, (width - 1) / 2, (height - 1) / 2, width, height, np.zeros(5))


def sphere_radius_px(camera: Intrinsics, diameter_mm: float, depth_mm: float) -> float:
    """Projected radius ``fx · (D/2) / Z`` of a sphere (module docstring)."""
    return camera.fx * diameter_mm / 2 / depth_mm
