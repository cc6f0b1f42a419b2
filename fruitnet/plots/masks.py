"""Instance masks drawn onto an image: a semi-transparent fill in the class colour with a solid
outline for each visible mask, and a dashed outline for each amodal mask (the occluded extent).

Drawing is OpenCV on a copy of the array (no display, no matplotlib backend involved), so it
runs headless inside the predictor's image writer.

Example:
    >>> import numpy as np
    >>> img = np.zeros((40, 60, 3), np.uint8)
    >>> masks = np.zeros((1, 40, 60), bool)
    >>> masks[0, 10:30, 20:40] = True
    >>> out = draw_masks(img, masks, [(0, 0, 255)], alpha=0.5)
    >>> out[20, 30].tolist(), out[0, 0].tolist()
    ([0, 0, 128], [0, 0, 0])
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

Colour = tuple[int, int, int]


def _contours(mask: np.ndarray) -> list[np.ndarray]:
    """Outer and hole boundaries of a bool mask as ``[K, 2]`` int point arrays."""
    found, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    return [c.reshape(-1, 2) for c in found if len(c) > 1]


def draw_dashed_contour(
    image: np.ndarray,
    points: np.ndarray,
    colour: Colour,
    thickness: int = 1,
    dash: int = 6,
    gap: int = 4,
) -> None:
    """Draw a closed polygon of dense boundary points as a dashed line, in place.

    Args:
        image: ``HxWx3`` uint8 array drawn on.
        points: ``[K, 2]`` ``x, y`` boundary points, neighbours about a pixel apart (as
            ``cv2.findContours`` with ``CHAIN_APPROX_NONE`` returns them).
        colour: Line colour in the image's channel order.
        thickness: Line width in pixels.
        dash: Boundary points per drawn dash.
        gap: Boundary points skipped between dashes.
    """
    closed = np.concatenate([points, points[:1]]).astype(np.int32)
    period = dash + gap
    for start in range(0, len(closed) - 1, period):
        piece = closed[start : start + dash + 1]
        if len(piece) > 1:
            cv2.polylines(image, [piece], False, colour, thickness, cv2.LINE_AA)


def draw_masks(
    image: np.ndarray,
    masks: np.ndarray,
    colours: Sequence[Colour],
    *,
    alpha: float = 0.4,
    amodal_masks: np.ndarray | None = None,
    thickness: int = 1,
) -> np.ndarray:
    """A copy of ``image`` with instance masks drawn.

    Each visible mask is blended with its colour (``(1 - alpha)·pixel + alpha·colour``) and
    outlined with a solid line; each amodal mask gets a dashed outline in the same colour and no
    fill (its visible part is already filled). Masks are drawn largest first, so a small instance
    in front of a big one stays visible.

    Args:
        image: ``HxWx3`` uint8 image (any channel order; ``colours`` use the same).
        masks: ``[N, H, W]`` bool visible masks.
        colours: One colour per mask.
        alpha: Fill opacity in ``[0, 1]``.
        amodal_masks: Optional ``[N, H, W]`` bool amodal masks.
        thickness: Outline width in pixels (the dashed amodal outline uses the same width).

    Returns:
        The drawn copy (``image`` is not changed).

    Raises:
        ValueError: Masks whose size is not the image's, or fewer colours than masks.
    """
    out = image.copy()
    masks = np.asarray(masks, dtype=bool)
    if masks.ndim != 3 or masks.shape[1:] != image.shape[:2]:
        h, w = image.shape[:2]
        raise ValueError(f"draw_masks: masks {masks.shape} do not match the {h}x{w} image; "
                         f"expected [N, {h}, {w}]")  # fmt: skip
    if amodal_masks is not None and np.shape(amodal_masks) != masks.shape:
        raise ValueError(f"draw_masks: amodal masks {np.shape(amodal_masks)} differ from the "
                         f"visible masks {masks.shape}")  # fmt: skip
    if len(colours) < len(masks):
        raise ValueError(f"draw_masks: {len(colours)} colours for {len(masks)} masks")
    if not len(masks):
        return out
    order = np.argsort(-masks.reshape(len(masks), -1).sum(1), kind="stable")
    for i in order:
        colour = np.asarray(colours[i], dtype=np.float32)
        region = masks[i]
        out[region] = ((1 - alpha) * out[region] + alpha * colour).round().astype(np.uint8)
    for i in order:
        colour = tuple(int(c) for c in colours[i])
        cv2.polylines(out, [c.astype(np.int32) for c in _contours(masks[i])], True, colour,
                      thickness, cv2.LINE_AA)  # fmt: skip
        if amodal_masks is not None:
            for contour in _contours(np.asarray(amodal_masks[i], dtype=bool)):
                draw_dashed_contour(out, contour, colour, thickness)
    return out
