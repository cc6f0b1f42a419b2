"""Instance-mask assembly from prototypes, box cropping and COCO RLE conversion.

A segmentation head predicts ``nm`` prototype masks per image (``protos [nm, Hp, Wp]``, stride 4
of the network input) and ``nm`` coefficients per detection; an instance's mask is
``sigmoid(coeffs @ protos)``, upsampled to the network input, cropped to its box, mapped back to
the original image (undoing the letterbox) and thresholded at 0.5.

:func:`process_masks` gives that result without ever building a full-size float mask: for each
instance it takes the prototype window under its box (one pixel of margin), computes the logits
there only, and resamples them straight onto the box's original-image pixels with one bilinear
warp (``cv2.warpAffine``) whose affine map is the exact composition of both resizes on pixel
centres, ``x_proto = ((x0 + 0.5) * gain_w + pad_w) * Wp / W - 0.5``. Thresholding the logits at 0
equals thresholding the sigmoid at 0.5. Against the reference path (sigmoid, bilinear upsample
to the input, letterbox crop, bilinear resize to the original, crop, threshold) it differs only
where a pixel's probability is within rounding of 0.5 (one interpolation instead of two); the
tests require IoU >= 0.99 per instance.
"""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np
import torch
from pycocotools import mask as mask_utils


def _numpy(x: Any, dtype: type = np.float32) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    return np.ascontiguousarray(x, dtype=dtype)


def _ratio_pad(input_hw: tuple[int, int], ori_shape: tuple[int, int], ratio_pad: Any) -> tuple:
    """``((gain_h, gain_w), (pad_w, pad_h))``; computed as the centred letterbox when ``None``
    (the same rounding as :func:`fruitnet.data.letterbox.letterbox_params`)."""
    if ratio_pad is not None:
        (gain_h, gain_w), (pad_w, pad_h) = ratio_pad
        return (float(gain_h), float(gain_w)), (float(pad_w), float(pad_h))
    (h_in, w_in), (h0, w0) = input_hw, ori_shape
    r = min(h_in / h0, w_in / w0)
    nw, nh = min(round(w0 * r), w_in), min(round(h0 * r), h_in)
    left, top = round((w_in - nw) / 2 - 0.1), round((h_in - nh) / 2 - 0.1)
    return (nh / h0, nw / w0), (float(left), float(top))


def process_masks(
    protos: torch.Tensor | np.ndarray,
    coeffs: torch.Tensor | np.ndarray,
    boxes: torch.Tensor | np.ndarray,
    input_hw: tuple[int, int],
    ori_shape: tuple[int, int],
    ratio_pad: tuple | None = None,
) -> np.ndarray:
    """Binary instance masks at the original image resolution.

    Args:
        protos: ``[nm, Hp, Wp]`` prototypes of one image (``Hp = H / 4`` for a stride-4 head).
        coeffs: ``[n, nm]`` mask coefficients of its detections.
        boxes: ``[n, 4]`` ``x1, y1, x2, y2`` boxes in network-input pixels.
        input_hw: ``(H, W)`` of the network input.
        ori_shape: ``(h0, w0)`` of the original image.
        ratio_pad: ``((gain_h, gain_w), (pad_w, pad_h))`` as
            :func:`fruitnet.data.letterbox.letterbox` returns it; when ``None``, the centred
            letterbox of ``ori_shape`` into ``input_hw``.

    Returns:
        ``[n, h0, w0]`` bool: pixel ``(y, x)`` of instance ``i`` is set when its mask probability
        exceeds 0.5 and ``x1 <= x < x2``, ``y1 <= y < y2`` for its box mapped to original pixels.

    Example:
        >>> protos = torch.full((1, 16, 16), -4.0); protos[0, 4:12, 4:12] = 4.0  # a square
        >>> boxes = torch.tensor([[0, 0, 64, 64.0], [0, 0, 32, 64]])  # all; left half
        >>> m = process_masks(protos, torch.ones(2, 1), boxes, (64, 64), (32, 32))
        >>> m.shape, m.sum((1, 2)).tolist()
        ((2, 32, 32), [256, 128])
    """
    protos_np, boxes_np = _numpy(protos), _numpy(boxes, np.float64).reshape(-1, 4)
    coeffs_np = _numpy(coeffs).reshape(len(boxes_np), protos_np.shape[0])
    h0, w0 = int(ori_shape[0]), int(ori_shape[1])
    out = np.zeros((len(boxes_np), h0, w0), dtype=bool)
    if not len(boxes_np):
        return out
    (gain_h, gain_w), (pad_w, pad_h) = _ratio_pad(input_hw, ori_shape, ratio_pad)
    # the letterboxed image inside the input, as the reference crops it
    top, left = round(pad_h - 0.1), round(pad_w - 0.1)
    nh, nw = round(h0 * gain_h), round(w0 * gain_w)
    x0 = np.clip((boxes_np[:, [0, 2]] - pad_w) / gain_w, 0, w0)
    y0 = np.clip((boxes_np[:, [1, 3]] - pad_h) / gain_h, 0, h0)
    cols, rows = np.ceil(x0).astype(np.int64), np.ceil(y0).astype(np.int64)  # [lo, hi) pixels
    up_x = _Axis(protos_np.shape[2] / input_hw[1], left, nw / w0, nw)
    up_y = _Axis(protos_np.shape[1] / input_hw[0], top, nh / h0, nh)
    for i in range(len(boxes_np)):
        (c0, c1), (r0, r1) = cols[i], rows[i]
        if c1 > c0 and r1 > r0:
            out[i, r0:r1, c0:c1] = _instance(protos_np, coeffs_np[i], up_y, up_x, rows[i], cols[i])
    return out


class _Axis:
    """One axis of the two resamplings: proto -> network input -> original pixels.

    Both are bilinear with ``align_corners=False`` (source ``(dst + 0.5) * scale - 0.5``, clamped
    to the source), the first over the whole input, the second from the letterboxed image (input
    pixels ``offset .. offset + size - 1``) to the original.
    """

    def __init__(self, proto_scale: float, offset: int, scale: float, size: int) -> None:
        self.proto_scale, self.offset, self.scale, self.size = proto_scale, offset, scale, size
        self.identity = scale == 1.0

    def input_window(self, lo: int, hi: int) -> tuple[int, int]:
        """Letterboxed-image pixels ``[a, b)`` holding every tap of original pixels ``[lo, hi)``."""
        if self.identity:
            return lo, hi
        a = math.floor(max((lo + 0.5) * self.scale - 0.5, 0.0))
        b = math.floor(max((hi - 0.5) * self.scale - 0.5, 0.0)) + 2
        return min(a, self.size - 1), min(b, self.size)

    def proto_window(self, lo: int, hi: int, n: int) -> tuple[int, int, float]:
        """Proto pixels ``[a, b)`` for input pixels ``[lo, hi)`` (letterboxed-image coordinates),
        and the proto coordinate of pixel ``lo`` relative to ``a``."""
        src = (lo + self.offset + 0.5) * self.proto_scale - 0.5
        a = min(max(math.floor(src), 0), n - 1)
        b = (hi - 1 + self.offset + 0.5) * self.proto_scale - 0.5
        return a, min(max(math.floor(b) + 2, a + 1), n), src - a


def _warp(src: np.ndarray, scale_y: float, shift_y: float, scale_x: float, shift_x: float,
          size_hw: tuple[int, int]) -> np.ndarray:  # fmt: skip
    """Bilinear samples of ``src`` at ``(scale * dst + shift)``, edges clamped."""
    matrix = np.array([[scale_x, 0.0, shift_x], [0.0, scale_y, shift_y]], dtype=np.float64)
    return cv2.warpAffine(
        src, matrix, (int(size_hw[1]), int(size_hw[0])),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE,
    )  # fmt: skip


def _instance(
    protos: np.ndarray, coeffs: np.ndarray, ay: _Axis, ax: _Axis, rows: np.ndarray,
    cols: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """The thresholded mask of one instance on original pixels ``rows x cols`` of its box."""
    (ya, yb), (xa, xb) = ay.input_window(*rows), ax.input_window(*cols)
    (pya, pyb, sy), (pxa, pxb, sx) = (
        ay.proto_window(ya, yb, protos.shape[1]),
        ax.proto_window(xa, xb, protos.shape[2]),
    )
    window = protos[:, pya:pyb, pxa:pxb]
    logits = (coeffs @ window.reshape(len(coeffs), -1)).reshape(pyb - pya, pxb - pxa)
    # sigmoid without overflow (exp of a large -logit); interpolated after it, as the reference
    prob = 0.5 + 0.5 * np.tanh(0.5 * logits)
    prob = _warp(prob, ay.proto_scale, sy, ax.proto_scale, sx, (yb - ya, xb - xa))
    if not (ay.identity and ax.identity):
        shift_y = (rows[0] + 0.5) * ay.scale - 0.5 - ya
        shift_x = (cols[0] + 0.5) * ax.scale - 0.5 - xa
        size = (rows[1] - rows[0], cols[1] - cols[0])
        prob = _warp(prob, ay.scale, shift_y, ax.scale, shift_x, size)
    return prob > 0.5


def crop_mask(masks: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
    """Zero every mask outside its box.

    Args:
        masks: ``[n, h, w]`` masks (any dtype).
        boxes: ``[n, 4]`` ``x1, y1, x2, y2`` in the masks' pixels; pixel ``(y, x)`` is kept when
            ``x1 <= x < x2`` and ``y1 <= y < y2``.

    Returns:
        ``[n, h, w]`` masks of the same dtype.

    Example:
        >>> crop_mask(torch.ones(1, 4, 4), torch.tensor([[1.0, 0.0, 3.0, 2.0]]))[0].sum().item()
        4.0
    """
    _, h, w = masks.shape
    x1, y1, x2, y2 = boxes[:, :, None].to(torch.float32).unbind(1)  # [n, 1] each
    c = torch.arange(w, device=masks.device, dtype=torch.float32)[None]
    r = torch.arange(h, device=masks.device, dtype=torch.float32)[None]
    keep_c = (c >= x1) & (c < x2)  # [n, w]
    keep_r = (r >= y1) & (r < y2)  # [n, h]
    keep = keep_r[:, :, None] & keep_c[:, None, :]
    return masks * keep.to(masks.dtype) if masks.dtype != torch.bool else masks & keep


def masks_to_rle(masks: np.ndarray | torch.Tensor) -> list[dict]:
    """COCO compressed RLE of each mask, ``counts`` as ``str`` so the dicts are JSON-ready.

    Args:
        masks: ``[n, h, w]`` bool (or 0/1) masks.

    Returns:
        ``[{"size": [h, w], "counts": str}]``, one per mask.

    Example:
        >>> rle = masks_to_rle(np.ones((1, 2, 3), dtype=bool))[0]
        >>> rle["size"], isinstance(rle["counts"], str)
        ([2, 3], True)
    """
    arr = _numpy(masks, np.uint8)
    if arr.ndim != 3:
        raise ValueError(f"masks_to_rle: expected [n, h, w] masks, got shape {arr.shape}")
    if not len(arr):
        return []
    rles = mask_utils.encode(np.asfortranarray(arr.transpose(1, 2, 0)))
    return [{"size": [int(s) for s in r["size"]], "counts": r["counts"].decode()} for r in rles]


def rle_to_masks(rles: list[dict], h: int, w: int) -> np.ndarray:
    """Decode COCO RLEs (compressed, ``counts`` str or bytes, or uncompressed lists) to masks.

    Args:
        rles: RLE dicts with ``size`` ``[h, w]`` and ``counts``.
        h, w: Expected mask size (also the shape of the empty result).

    Returns:
        ``[n, h, w]`` bool.

    Raises:
        ValueError: An RLE whose ``size`` is not ``[h, w]``.
    """
    if not len(rles):
        return np.zeros((0, h, w), dtype=bool)
    objs = []
    for i, r in enumerate(rles):
        if [int(s) for s in r["size"]] != [h, w]:
            raise ValueError(f"rle_to_masks: rles[{i}] has size {r['size']}, expected {[h, w]}")
        counts = r["counts"]
        if isinstance(counts, list):
            objs.append(mask_utils.frPyObjects(r, h, w))
        else:
            counts = counts.encode() if isinstance(counts, str) else counts
            objs.append({"size": [h, w], "counts": counts})
    return mask_utils.decode(objs).transpose(2, 0, 1).astype(bool)
