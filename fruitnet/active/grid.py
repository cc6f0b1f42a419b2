"""The seed's 5 × 5 × 3 viewpoint grid, view scores and the 9-D direction label.

Around a start pose the camera visits a grid of viewpoints 30 mm apart, expressed in the
*approach frame* (the start pose's camera frame, OpenCV axes: x right, y down, z forward; the
simulator's ``offset_pose`` re-aims every grid view at the target). Each view gets a score
(:data:`SCORES`); the best one gives the label, the displacement toward it split into three steps
of at most ±30 mm per axis (:func:`direction_label`).

Grid order: index ``i = (ix · ny + iy) · nz + iz`` over ``x, y, z`` offsets in increasing order,
so the zero offset (the start view) is the middle index (37 of 75).

Example:
    >>> grid = ViewGrid()
    >>> grid.offsets.shape, grid.center_index
    ((75, 3), 37)
    >>> direction_label([60.0, -30.0, 0.0]).reshape(3, 3).tolist()
    [[30.0, -30.0, 0.0], [30.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "SCORES",
    "ViewGrid",
    "best_view",
    "combine_score",
    "direction_label",
    "moves_needed",
    "neighbour_directions",
]

#: View scores: ``visibility`` (the target's visible fraction in the simulator's ground truth),
#: ``confidence`` (a detector's confidence on the target, 0 when it misses it), ``product``.
SCORES = ("visibility", "confidence", "product")


@dataclass(frozen=True)
class ViewGrid:
    """A centred grid of viewpoint offsets in the approach frame.

    Args:
        shape: Points along ``x, y, z``; each odd so that the start view is a grid point.
        spacing_mm: Distance between neighbouring points.

    Raises:
        ValueError: A shape that is not three odd positive integers, or a spacing that is not a
            positive finite number.
    """

    shape: tuple[int, int, int] = (5, 5, 3)
    spacing_mm: float = 30.0

    def __post_init__(self) -> None:
        shape = tuple(int(s) for s in self.shape)
        if len(shape) != 3 or any(s < 1 or s % 2 == 0 for s in shape) or shape != tuple(self.shape):
            raise ValueError(
                f"ViewGrid: shape must be three odd positive integers, got {self.shape}"
            )
        if not (math.isfinite(self.spacing_mm) and self.spacing_mm > 0):
            raise ValueError(f"ViewGrid: spacing_mm must be > 0, got {self.spacing_mm}")
        object.__setattr__(self, "shape", shape)
        object.__setattr__(self, "spacing_mm", float(self.spacing_mm))

    def __len__(self) -> int:
        return int(np.prod(self.shape))

    @property
    def offsets(self) -> np.ndarray:
        """``[N, 3]`` float64 offsets in mm (x, y, z), in grid order."""
        axes = [(np.arange(n) - n // 2) * self.spacing_mm for n in self.shape]
        return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)

    @property
    def center_index(self) -> int:
        """Index of the zero offset (the start view)."""
        nx, ny, nz = self.shape
        return ((nx // 2) * ny + ny // 2) * nz + nz // 2

    def to_dict(self) -> dict:
        """JSON-ready ``{"shape": [5, 5, 3], "spacing_mm": 30.0}``."""
        return {"shape": list(self.shape), "spacing_mm": self.spacing_mm}

    @classmethod
    def from_dict(cls, data: dict) -> ViewGrid:
        """Inverse of :meth:`to_dict`."""
        return cls(tuple(data["shape"]), float(data["spacing_mm"]))


def neighbour_directions(connectivity: int = 26, step_mm: float = 30.0) -> np.ndarray:
    """Unit moves of one step: the 26 lattice neighbours (faces, edges, corners) or the 6 faces.

    Returns:
        ``[connectivity, 3]`` float64 displacements in mm, each coordinate in ``{-step, 0, step}``.
    """
    if connectivity not in (6, 26):
        raise ValueError(f"connectivity must be 6 or 26, got {connectivity}")
    d = np.stack(np.meshgrid(*[np.arange(-1, 2)] * 3, indexing="ij"), -1).reshape(-1, 3)
    nonzero = np.abs(d).sum(1)
    keep = nonzero == 1 if connectivity == 6 else nonzero > 0
    return d[keep].astype(np.float64) * step_mm


def moves_needed(offset_mm: ArrayLike, step_mm: float = 30.0) -> int:
    """Moves of at most ``step_mm`` per axis that reach ``offset_mm`` (0 for the zero offset)."""
    off = np.asarray(offset_mm, np.float64).reshape(3)
    return int(math.ceil(float(np.abs(off).max()) / step_mm - 1e-6))  # float noise is no move


def direction_label(offset_mm: ArrayLike, steps: int = 3, step_mm: float = 30.0) -> np.ndarray:
    """The 9-D label: ``steps`` displacements, each clipped to ±``step_mm`` per axis, summing to
    ``offset_mm``.

    Each step goes as far as it may toward the remaining offset on every axis, so the first step
    is the most useful one (the closed loop executes it and predicts again); steps after the
    target is reached are zero.

    Args:
        offset_mm: ``(x, y, z)`` displacement to the best viewpoint, approach frame, mm.
        steps: Number of steps in the label.
        step_mm: Largest displacement of one step along one axis.

    Returns:
        ``[3 · steps]`` float64: ``x1, y1, z1, x2, ...`` in mm.

    Raises:
        ValueError: A non-finite offset, or one farther than ``steps`` steps on some axis.
    """
    off = np.asarray(offset_mm, np.float64).reshape(-1)
    if off.shape != (3,) or not np.isfinite(off).all():
        raise ValueError(
            f"direction_label: offset must be 3 finite numbers (mm), got {offset_mm!r}"
        )
    if moves_needed(off, step_mm) > steps:
        raise ValueError(
            f"direction_label: offset {off.tolist()} mm needs {moves_needed(off, step_mm)} steps "
            f"of ±{step_mm:g} mm per axis; the label has {steps}"
        )
    remaining, out = off.copy(), []
    for _ in range(steps):
        step = np.clip(remaining, -step_mm, step_mm)
        out.append(step)
        remaining = remaining - step
    return np.concatenate(out)


def combine_score(kind: str, visibility: float, confidence: float) -> float:
    """The score of a view of kind ``kind`` (:data:`SCORES`) from its two measurements."""
    if kind == "visibility":
        return float(visibility)
    if kind == "confidence":
        return float(confidence)
    if kind == "product":
        return float(visibility) * float(confidence)
    raise ValueError(f"unknown view score {kind!r}; expected one of {', '.join(SCORES)}")


def best_view(scores: ArrayLike, grid: ViewGrid | None = None, tolerance: float = 1e-3) -> int:
    """Index of the best view of a grid; NaN (unreachable) views are never chosen.

    Views within ``tolerance`` of the top score count as equally good; among them the one reached
    in the fewest moves wins, then the shortest displacement, then the lowest index, so a start
    view as good as any other gives the zero label (stay).

    Raises:
        ValueError: Scores of the wrong length, or none finite.
    """
    grid = grid or ViewGrid()
    s = np.asarray(scores, np.float64).reshape(-1)
    if len(s) != len(grid):
        raise ValueError(f"best_view: {len(s)} scores for a grid of {len(grid)} views")
    finite = np.isfinite(s)
    if not finite.any():
        raise ValueError("best_view: no reachable view (every score is NaN)")
    top = s[finite].max()
    offsets = grid.offsets
    candidates = np.flatnonzero(finite & (s >= top - tolerance))
    return int(
        min(
            candidates,
            key=lambda i: (
                moves_needed(offsets[i], grid.spacing_mm),
                np.linalg.norm(offsets[i]),
                i,
            ),
        )
    )
