"""The target crop: the part of a frame the direction model sees for one fruit.

Training (:mod:`fruitnet.active.dataset`), the closed loop (:mod:`fruitnet.active.policies`) and
:class:`~fruitnet.harvest.pipeline.HarvestPipeline` crop the same way, so the model is per fruit:
a square centred on the fruit's box, ``scale`` times its longer side (at least
:data:`MIN_SIDE_PX`), zero-padded where it leaves the frame, resized to the model's input size.
The padding is black on purpose: "there is nothing to see on this side" is information the model
can use near the frame's edge.

Example:
    >>> import numpy as np
    >>> frame = np.full((240, 320, 3), 255, np.uint8)
    >>> target_crop(frame, [300, 100, 340, 140], scale=2.0, size=64)[:, -1].max()  # padded side
    0
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np
import torch

__all__ = ["MIN_SIDE_PX", "crop_window", "check_rgb", "target_crop", "to_tensor"]

#: Smallest crop side in frame pixels: a far or mostly hidden fruit still shows its surroundings.
MIN_SIDE_PX = 64


def check_rgb(rgb: np.ndarray, where: str = "target_crop") -> np.ndarray:
    """``rgb`` as a uint8 ``[H, W, 3]`` array.

    Raises:
        ValueError: Another dtype, shape, or an empty frame (the message names ``where``).
    """
    img = np.asarray(rgb)
    if img.ndim != 3 or img.shape[2] != 3 or img.shape[0] == 0 or img.shape[1] == 0:
        raise ValueError(f"{where}: expected an [H, W, 3] RGB frame, got shape {img.shape}")
    if img.dtype != np.uint8:
        raise ValueError(f"{where}: expected a uint8 RGB frame, got dtype {img.dtype}")
    return img


def crop_window(
    box: Sequence[float] | np.ndarray | None, scale: float, frame_hw: tuple[int, int]
) -> tuple[int, int, int]:
    """The square window ``(x0, y0, side)`` in frame pixels that :func:`target_crop` takes.

    Args:
        box: ``x1, y1, x2, y2`` in pixels (pixel-edge coordinates), or ``None`` for the whole
            frame (a square of side ``max(H, W)`` centred on it, so the aspect ratio is kept).
        scale: Crop side over the box's longer side; must be a finite number > 0.
        frame_hw: ``(H, W)`` of the frame.

    Raises:
        ValueError: A box that is not 4 finite numbers with ``x2 >= x1`` and ``y2 >= y1``, or a
            bad ``scale``.
    """
    h, w = frame_hw
    if box is None:
        side = max(h, w)
        return int(round((w - side) / 2)), int(round((h - side) / 2)), side
    if isinstance(scale, bool) or not (isinstance(scale, (int, float)) and math.isfinite(scale)):
        raise ValueError(f"target_crop: scale must be a finite number > 0, got {scale!r}")
    if scale <= 0:
        raise ValueError(f"target_crop: scale must be a finite number > 0, got {scale!r}")
    b = np.asarray(box, np.float64).reshape(-1)
    if b.shape != (4,) or not np.isfinite(b).all():
        raise ValueError(f"target_crop: box must be 4 finite numbers x1, y1, x2, y2, got {box!r}")
    x1, y1, x2, y2 = b.tolist()
    if x2 < x1 or y2 < y1:
        raise ValueError(f"target_crop: box {b.tolist()} has x2 < x1 or y2 < y1")
    # The window never needs to be larger than what covers the frame from any centre inside it:
    # a huge scale would otherwise allocate a canvas of padding only.
    side = max(scale * max(x2 - x1, y2 - y1), MIN_SIDE_PX)
    side = int(round(min(side, 4 * max(h, w, MIN_SIDE_PX))))
    cx, cy = (x1 + x2) / 2, (y1 + y2) / 2
    return int(round(cx - side / 2)), int(round(cy - side / 2)), side


def target_crop(
    rgb: np.ndarray, box: Sequence[float] | np.ndarray | None, scale: float, size: int
) -> np.ndarray:
    """A ``(size, size, 3)`` uint8 crop of ``rgb`` around ``box`` (module docstring).

    Args:
        rgb: ``[H, W, 3]`` uint8 RGB frame.
        box: ``x1, y1, x2, y2`` pixels (the fruit's visible box), or ``None``: the whole frame.
        scale: Crop side over the box's longer side (the model config's ``crop_scale``).
        size: Output side (the model's input size).

    Raises:
        ValueError: A frame, box, scale or size that cannot give a crop.
    """
    img = check_rgb(rgb)
    if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 1:
        raise ValueError(f"target_crop: size must be a positive integer, got {size!r}")
    h, w = img.shape[:2]
    x0, y0, side = crop_window(box, scale, (h, w))
    canvas = np.zeros((side, side, 3), np.uint8)
    sx0, sy0, sx1, sy1 = max(x0, 0), max(y0, 0), min(x0 + side, w), min(y0 + side, h)
    if sx1 > sx0 and sy1 > sy0:
        canvas[sy0 - y0 : sy1 - y0, sx0 - x0 : sx1 - x0] = img[sy0:sy1, sx0:sx1]
    if side == size:
        return canvas
    # INTER_AREA averages when shrinking (no aliasing of leaf texture); linear when enlarging.
    interp = cv2.INTER_AREA if side > size else cv2.INTER_LINEAR
    return cv2.resize(canvas, (int(size), int(size)), interpolation=interp)


def to_tensor(crops: np.ndarray | Sequence[np.ndarray]) -> torch.Tensor:
    """Crops ``[N, S, S, 3]`` (or one ``[S, S, 3]``) uint8 RGB → float32 ``[N, 3, S, S]`` in
    ``[0, 1]``, the direction model's input (normalisation happens inside the model)."""
    array = np.asarray(crops)
    if array.ndim == 3:
        array = array[None]
    tensor = torch.from_numpy(np.ascontiguousarray(array)).permute(0, 3, 1, 2)
    return tensor.float().div_(255.0).contiguous()
