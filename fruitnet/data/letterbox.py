"""Letterbox resizing, its inverse for boxes, and Ultralytics rectangular-batch shapes.

``letterbox`` scales an image to fit ``(H, W)`` keeping its aspect ratio and pads the rest with
grey 114, centred. The returned ``ratio_pad = ((rh, rw), (pad_w, pad_h))`` maps network pixels
back to original ones: ``x0 = (x - pad_w) / rw``, ``y0 = (y - pad_h) / rh``.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import torch

PAD_VALUE = 114


def letterbox_params(
    shape: tuple[int, int], new_shape: int | tuple[int, int], ratio: float | None = None
) -> tuple[tuple[int, int], tuple[float, float], tuple[int, int, int, int]]:
    """Resize size and padding for letterboxing.

    Args:
        shape: Original ``(h0, w0)``.
        new_shape: Target ``(H, W)`` (an int for a square).
        ratio: Scale to use (default: the largest that fits).

    Returns:
        ``((nh, nw), (rh, rw), (top, bottom, left, right))``.
    """
    h0, w0 = shape
    H, W = (new_shape, new_shape) if isinstance(new_shape, int) else new_shape
    r = min(H / h0, W / w0) if ratio is None else ratio
    nw, nh = min(round(w0 * r), W), min(round(h0 * r), H)
    dw, dh = (W - nw) / 2, (H - nh) / 2
    left, top = round(dw - 0.1), round(dh - 0.1)
    return (nh, nw), (nh / h0, nw / w0), (top, H - nh - top, left, W - nw - left)


def letterbox(
    img: np.ndarray,
    new_shape: int | tuple[int, int],
    boxes: np.ndarray | None = None,
    masks: list[np.ndarray] | None = None,
    ratio: float | None = None,
) -> tuple[np.ndarray, np.ndarray | None, list[np.ndarray] | None, tuple]:
    """Letterbox an image, its pixel ``x1y1x2y2`` boxes and its instance masks together.

    ``new_shape`` is ``(H, W)`` or an int for a square; ``ratio`` forces the scale (default: the
    largest that fits).

    Returns:
        ``(img, boxes, masks, ratio_pad)`` with ``ratio_pad = ((rh, rw), (pad_w, pad_h))``.
    """
    (nh, nw), (rh, rw), (top, bottom, left, right) = letterbox_params(
        img.shape[:2], new_shape, ratio
    )
    if (nh, nw) != img.shape[:2]:
        interp = cv2.INTER_AREA if nh < img.shape[0] else cv2.INTER_LINEAR
        img = cv2.resize(img, (nw, nh), interpolation=interp)
    img = cv2.copyMakeBorder(
        img, top, bottom, left, right, cv2.BORDER_CONSTANT, value=(PAD_VALUE,) * 3
    )
    if boxes is not None:
        boxes = boxes * np.array([rw, rh, rw, rh], np.float32) + np.array(
            [left, top, left, top], np.float32
        )
    if masks is not None:
        masks = [
            cv2.copyMakeBorder(
                cv2.resize(m, (nw, nh), interpolation=cv2.INTER_NEAREST),
                top,
                bottom,
                left,
                right,
                cv2.BORDER_CONSTANT,
                value=0,
            )
            for m in masks
        ]
    return img, boxes, masks, ((rh, rw), (float(left), float(top)))


def rect_batch_shapes(
    shapes: np.ndarray, batch_size: int, imgsz: int, stride: int = 32, pad: float = 0.5
) -> tuple[np.ndarray, np.ndarray]:
    """Ultralytics rectangular batches: sort by aspect ratio, one shape per batch.

    Args:
        shapes: ``[N, 2]`` original ``(h, w)``.
        batch_size: Images per batch.
        imgsz: Long side of the network input.
        stride: Shapes are rounded up to a multiple of it.
        pad: Extra stride fraction (Ultralytics uses 0.5 for validation).

    Returns:
        ``(order [N], batch_shape [N, 2])``: the image order (by aspect ratio ``h/w``) and, for
        each position in that order, its batch's ``(H, W)``.
    """
    ar = shapes[:, 0] / shapes[:, 1]
    order = np.argsort(ar, kind="stable")
    ar = ar[order]
    n = len(order)
    nb = math.ceil(n / batch_size)
    out = np.zeros((n, 2), np.int64)
    for b in range(nb):
        sl = slice(b * batch_size, min((b + 1) * batch_size, n))
        lo, hi = ar[sl].min(), ar[sl].max()
        rel = [hi, 1.0] if hi < 1 else ([1.0, 1 / lo] if lo > 1 else [1.0, 1.0])
        out[sl] = np.ceil(np.array(rel) * imgsz / stride + pad).astype(np.int64) * stride
    return order, out


def scale_boxes(
    boxes: torch.Tensor | np.ndarray,
    original_shape: tuple[int, int],
    ratio_pad: tuple | None = None,
    input_shape: tuple[int, int] | None = None,
) -> torch.Tensor | np.ndarray:
    """Map xyxy boxes from the letterboxed network input back to original image pixels.

    Args:
        boxes: ``[n, 4+]`` xyxy in network-input pixels (extra columns untouched).
        original_shape: ``(h0, w0)`` of the original image.
        ratio_pad: ``((rh, rw), (pad_w, pad_h))`` as :func:`letterbox` returns it; computed
            from ``input_shape`` when omitted.
        input_shape: ``(h, w)`` of the network input, needed when ``ratio_pad`` is omitted.

    Returns:
        Boxes in original pixels, clipped to the image (same type as ``boxes``).
    """
    if ratio_pad is None:
        if input_shape is None:
            raise ValueError("scale_boxes needs ratio_pad or input_shape")
        _, ratio, (top, _, left, _) = letterbox_params(original_shape, input_shape)
        ratio_pad = (ratio, (left, top))
    (gain_h, gain_w), (pad_w, pad_h) = ratio_pad
    out = boxes.clone() if isinstance(boxes, torch.Tensor) else np.array(boxes, dtype=np.float32)
    out[:, [0, 2]] = (out[:, [0, 2]] - pad_w) / gain_w
    out[:, [1, 3]] = (out[:, [1, 3]] - pad_h) / gain_h
    h0, w0 = original_shape
    if isinstance(out, torch.Tensor):
        out[:, [0, 2]] = out[:, [0, 2]].clamp(0, w0)
        out[:, [1, 3]] = out[:, [1, 3]].clamp(0, h0)
    else:
        out[:, [0, 2]] = out[:, [0, 2]].clip(0, w0)
        out[:, [1, 3]] = out[:, [1, 3]].clip(0, h0)
    return out
