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
        depth: ``[H, W]`` depth map in mm (uint16 or float); 0, NaN and inf are holes.
        box: ``x1, y1, x2, y2`` in pixels.
        central: Side fraction of the box kept around its centre (0.5 keeps the middle quarter of
            the area, which for a round fruit stays on the fruit surface).
        min_valid: Fewest valid pixels needed.

    Returns:
        The median depth in mm (finite, positive), or ``None`` when the box is not finite, the
        region is empty or has too few valid pixels, or the median overflows float64.

    Raises:
        ValueError: for a depth that is not a 2-D map, a ``central`` that is not a finite number
            > 0, or a ``min_valid`` that is NaN or negative.
    """
    depth = np.asarray(depth)
    if depth.ndim < 2:
        raise ValueError(f"robust_depth: depth must be an [H, W] map, got shape {depth.shape}")
    if not (np.isfinite(central) and central > 0):
        raise ValueError(f"robust_depth: central must be a finite fraction > 0, got {central}")
    if not min_valid >= 0:
        raise ValueError(f"robust_depth: min_valid must be a number >= 0, got {min_valid}")
    region = _central_region(depth.shape[:2], box, central)
    if region is None:
        return None
    y1, y2, x1, x2 = region
    patch = depth[y1:y2, x1:x2]
    values = patch[valid_depth(patch)]
    if values.size == 0 or values.size < min_valid:
        return None
    with np.errstate(over="ignore"):
        z = float(np.median(values))
    return z if np.isfinite(z) else None


def box_centre_depth(
    depth: np.ndarray, box: np.ndarray, focal: float, central: float = 0.5
) -> float | None:
    """Depth of a round fruit's centre from its box: :func:`robust_depth` corrected for the radius.

    The central box region sees the near surface of the fruit. For a sphere of radius ``R``
    (``r`` pixels, half the mean box side) the median surface depth over a central square of half
    side ``central · r`` is ``Z_c - κ R`` with ``κ`` the median of ``√(1 - ρ²)`` over that square
    (0.917 for ``central = 0.5``); with ``R = r Z_c / f``, ``Z_c = Z_s / (1 - κ r / f)``.

    Returns:
        The centre depth in mm (finite, positive), or ``None`` as :func:`robust_depth`.

    Raises:
        ValueError: for a ``focal`` that is not a finite number > 0, and as
            :func:`robust_depth`.
    """
    if not (np.isfinite(focal) and focal > 0):
        raise ValueError(f"box_centre_depth: focal must be a finite length > 0 px, got {focal}")
    surface = robust_depth(depth, box, central)
    if surface is None:
        return None
    b = np.asarray(box, np.float64).reshape(-1)
    with np.errstate(over="ignore", invalid="ignore"):
        half = 0.25 * (abs(b[2] - b[0]) + abs(b[3] - b[1]))
        z = surface / (1.0 - min(_sphere_kappa(round(central, 4)) * half / focal, 0.5))
    return z if np.isfinite(z) else None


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
    with np.errstate(over="ignore", invalid="ignore"):  # huge boxes are clipped below
        cx, cy = (b[0] + b[2]) / 2, (b[1] + b[3]) / 2
        hw = max(abs(b[2] - b[0]) * central / 2, 0.5)
        hh = max(abs(b[3] - b[1]) * central / 2, 0.5)
        edges = np.array([cx - hw + 0.5, cx + hw + 0.5, cy - hh + 0.5, cy + hh + 0.5])
    if np.isnan(edges).any():
        return None
    # clip before int(): the edges of an overflowing box are ±inf and clip to the image
    ex = np.clip(edges[:2], 0, shape[1])
    ey = np.clip(edges[2:], 0, shape[0])
    x1, x2 = int(np.floor(ex[0])), int(np.floor(ex[1]))
    y1, y2 = int(np.floor(ey[0])), int(np.floor(ey[1]))
    if x2 <= x1 or y2 <= y1:
        return None
    return y1, y2, x1, x2
