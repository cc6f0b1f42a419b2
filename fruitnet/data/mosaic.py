"""Four-image mosaic on a 2s×2s canvas (Ultralytics ``Mosaic``, n=4).

Each image (already resized so that its long side is s) is placed in one quadrant around a random
centre ``(xc, yc)`` drawn from ``[s/2, 3s/2]``; the part beyond the canvas is cut. The random
affine and centre crop that follow (:mod:`fruitnet.data.augment`) bring the canvas back to s×s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fruitnet.data.letterbox import PAD_VALUE


@dataclass
class Sample:
    """One image and its labels in pixel coordinates.

    Attributes:
        img: ``[h, w, 3]`` uint8 RGB.
        boxes: ``[N, 4]`` float32 pixel ``x1, y1, x2, y2``.
        cls: ``[N]`` int64.
        masks: ``N`` ``[h, w]`` uint8 visible instance masks, or ``None``.
        amodal: ``N`` ``[h, w]`` uint8 amodal instance masks, or ``None``.
    """

    img: np.ndarray
    boxes: np.ndarray
    cls: np.ndarray
    masks: list[np.ndarray] | None = None
    amodal: list[np.ndarray] | None = None


def _place(masks: list[np.ndarray], s2: int, dst: tuple, src: tuple) -> list[np.ndarray]:
    """Each mask's ``src`` window copied to the ``dst`` window of an empty ``s2`` canvas."""
    out = []
    for m in masks:
        big = np.zeros((s2, s2), np.uint8)
        big[dst] = m[src]
        out.append(big)
    return out


def mosaic4(samples: list[Sample], size: int, center: tuple[int, int]) -> Sample:
    """Tile four samples around ``center`` on a ``2·size`` square canvas.

    Args:
        samples: Exactly four samples, each no larger than ``size`` on either side.
        size: s, the network input size.
        center: ``(xc, yc)`` canvas position where the four images meet.

    Returns:
        The canvas sample; boxes are shifted (not yet clipped), masks (visible and amodal, when
        every sample has them) placed on the canvas.
    """
    if len(samples) != 4:
        raise ValueError(f"mosaic4 needs 4 samples, got {len(samples)}")
    s2 = 2 * size
    xc, yc = center
    canvas = np.full((s2, s2, 3), PAD_VALUE, np.uint8)
    with_masks = all(s.masks is not None for s in samples)
    with_amodal = all(s.amodal is not None for s in samples)
    boxes, cls, masks, amodal = [], [], [], []
    for i, smp in enumerate(samples):
        h, w = smp.img.shape[:2]
        if i == 0:  # top-left: the image's bottom-right corner sits at the centre
            x1a, y1a, x2a, y2a = max(xc - w, 0), max(yc - h, 0), xc, yc
            x1b, y1b = w - (x2a - x1a), h - (y2a - y1a)
        elif i == 1:  # top-right
            x1a, y1a, x2a, y2a = xc, max(yc - h, 0), min(xc + w, s2), yc
            x1b, y1b = 0, h - (y2a - y1a)
        elif i == 2:  # bottom-left
            x1a, y1a, x2a, y2a = max(xc - w, 0), yc, xc, min(s2, yc + h)
            x1b, y1b = w - (x2a - x1a), 0
        else:  # bottom-right
            x1a, y1a, x2a, y2a = xc, yc, min(xc + w, s2), min(s2, yc + h)
            x1b, y1b = 0, 0
        x2b, y2b = x1b + (x2a - x1a), y1b + (y2a - y1a)
        canvas[y1a:y2a, x1a:x2a] = smp.img[y1b:y2b, x1b:x2b]
        dx, dy = x1a - x1b, y1a - y1b
        boxes.append(smp.boxes + np.array([dx, dy, dx, dy], np.float32))
        cls.append(smp.cls)
        dst, src = np.s_[y1a:y2a, x1a:x2a], np.s_[y1b:y2b, x1b:x2b]
        if with_masks:
            masks += _place(smp.masks, s2, dst, src)
        if with_amodal:
            amodal += _place(smp.amodal, s2, dst, src)
    return Sample(
        img=canvas,
        boxes=np.concatenate(boxes).reshape(-1, 4).astype(np.float32),
        cls=np.concatenate(cls).astype(np.int64),
        masks=masks if with_masks else None,
        amodal=amodal if with_amodal else None,
    )
