"""Depth read-outs for detected fruit: valid depth pixels, a box's robust depth, its centre depth.

Conventions as :mod:`fruitnet.structures.camera` (depth ``Z`` in millimetres along the optical
axis); :class:`~fruitnet.structures.camera.Intrinsics` is re-exported here for the harvest API.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from fruitnet.structures.camera import Intrinsics

__all__ = ["Intrinsics", "box_centre_depth", "robust_depth", "valid_depth"]


def valid_depth(depth: np.ndarray) -> np.ndarray:
    """Bool mask of usable depth pixels: finite and strictly positive (0 marks a hole)."""
    d = np.asarray(depth)
    if np.issubdtype(d.dtype, np.floating):
        return np.isfinite(d) & (d > 0)
    return d > 0


def robust_depth(
    depth: np.ndarray, box: np.ndarray, central: float = 0.5, min_valid: int = 5
) -> float | None:
    """Median of the valid depths in the central part of a box.

    Args:
        depth: ``[H, W]`` depth map in mm (uint16 or float); 0 and NaN are holes.
        box: ``x1, y1, x2, y2`` in pixels.
        central: Side fraction of the box kept around its centre (0.5 keeps the middle quarter of
            the area, which for a round fruit stays on the fruit surface).
        min_valid: Fewest valid pixels needed.

    Returns:
        The median depth in mm, or ``None`` when the region is empty or has too few valid pixels.
    """
    region = _central_region(depth.shape[:2], box, central)
    if region is None:
        return None
    y1, y2, x1, x2 = region
    patch = np.asarray(depth[y1:y2, x1:x2])
    values = patch[valid_depth(patch)]
    if values.size < min_valid:
        return None
    return float(np.median(values))


def box_centre_depth(
    depth: np.ndarray, box: np.ndarray, focal: float, central: float = 0.5
) -> float | None:
    """Depth of a round fruit's centre from its box: :func:`robust_depth` corrected for the radius.

    The central box region sees the near surface of the fruit. For a sphere of radius ``R``
    (``r`` pixels, half the mean box side) the median surface depth over a central square of half
    side ``central · r`` is ``Z_c - κ R`` with ``κ`` the median of ``√(1 - ρ²)`` over that square
    (0.917 for ``central = 0.5``); with ``R = r Z_c / f``, ``Z_c = Z_s / (1 - κ r / f)``.
    """
    surface = robust_depth(depth, box, central)
    if surface is None:
        return None
    b = np.asarray(box, np.float64).reshape(-1)
    half = 0.25 * (abs(b[2] - b[0]) + abs(b[3] - b[1]))
    return surface / (1.0 - min(_sphere_kappa(round(central, 4)) * half / focal, 0.5))


@lru_cache(maxsize=16)
def _sphere_kappa(central: float) -> float:
    """Median of ``√(1 - x² - y²)`` over the square ``|x|, |y| ≤ central`` (clipped to the disc)."""
    x = np.linspace(-central, central, 201)
    rho2 = x[None, :] ** 2 + x[:, None] ** 2
    return float(np.median(np.sqrt(np.clip(1.0 - rho2, 0.0, 1.0))))


def _central_region(
    shape: tuple[int, int], box: np.ndarray, central: float
) -> tuple[int, int, int, int] | None:
    """Integer ``y1, y2, x1, x2`` of the central ``central`` fraction of ``box``, clipped."""
    b = np.asarray(box, np.float64).reshape(-1)
    if b.size != 4 or not np.all(np.isfinite(b)):
        return None
    cx, cy = (b[0] + b[2]) / 2, (b[1] + b[3]) / 2
    hw = max(abs(b[2] - b[0]) * central / 2, 0.5)
    hh = max(abs(b[3] - b[1]) * central / 2, 0.5)
    x1, x2 = int(np.floor(cx - hw + 0.5)), int(np.floor(cx + hw + 0.5))
    y1, y2 = int(np.floor(cy - hh + 0.5)), int(np.floor(cy + hh + 0.5))
    x1, y1 = max(x1, 0), max(y1, 0)
    x2, y2 = min(x2, shape[1]), min(y2, shape[0])
    if x2 <= x1 or y2 <= y1:
        return None
    return y1, y2, x1, x2
