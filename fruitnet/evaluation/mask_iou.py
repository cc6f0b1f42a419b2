"""COCO ``segmentation`` fields as RLEs, and mask IoU of (detection, GT) pairs by group.

The IoU is pycocotools' own (``pycocotools.mask.iou``, C): for a crowd GT the denominator is the
detection's area, as in ``COCOeval.computeIoU`` for ``iouType="segm"``. It is called once per
(image, category) group that has both detections and GT, like pycocotools, and the results are
gathered into the flat pair list the vectorised matcher uses.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pycocotools import mask as mask_utils


def to_rle(segm: Any, size: tuple[int, int] | None, where: str) -> dict:
    """One COCO ``segmentation`` (polygons, uncompressed or compressed RLE) as a compressed RLE.

    Args:
        segm: ``[[x1, y1, x2, y2, ...], ...]`` polygons (their union), or an RLE dict ``{"size":
            [h, w], "counts": list | str | bytes}``.
        size: ``(height, width)`` of the image (needed for polygons), or None if unknown.
        where: The entry, for error messages (``"annotations[3]"``).

    Returns:
        ``{"size": [h, w], "counts": bytes}``.

    Raises:
        ValueError: A malformed segmentation, polygons on an image without height/width, or an
            RLE whose size is not the image's.
    """
    if isinstance(segm, list):
        if size is None:
            raise ValueError(f"{where} has polygons but its image has no 'height'/'width'")
        if not segm or not all(isinstance(p, (list, tuple)) and len(p) >= 4 for p in segm):
            raise ValueError(f"{where}.segmentation: expected polygons [[x1, y1, x2, y2, ...]]")
        try:  # as pycocotools' annToRLE (a first "polygon" of 4 numbers is read as a box)
            return mask_utils.merge(mask_utils.frPyObjects(segm, *size))
        except (TypeError, ValueError, IndexError):
            raise ValueError(f"{where}.segmentation has a malformed polygon") from None
    if not isinstance(segm, dict) or "counts" not in segm or "size" not in segm:
        raise ValueError(
            f"{where}.segmentation is {type(segm).__name__}; expected polygons or an RLE "
            f"{{'size': [h, w], 'counts': ...}}"
        )
    rle_size = [int(s) for s in segm["size"]]
    if size is not None and tuple(rle_size) != tuple(size):
        raise ValueError(f"{where}.segmentation has size {rle_size}, its image is {list(size)}")
    counts = segm["counts"]
    if isinstance(counts, list):
        return mask_utils.frPyObjects(segm, *rle_size)
    if isinstance(counts, str):
        counts = counts.encode()
    if not isinstance(counts, bytes):
        raise ValueError(f"{where}.segmentation counts is {type(counts).__name__}")
    return {"size": rle_size, "counts": counts}


def to_rles(items: list, sizes: list, what: str) -> list[dict]:
    """:func:`to_rle` of each item's ``segmentation`` (``sizes[i]``: its image's size or None);
    compressed RLEs with ``str`` counts at the image size are kept as they are (pycocotools reads
    both ``str`` and ``bytes`` counts)."""
    out = []
    for i, (item, size) in enumerate(zip(items, sizes)):
        segm = item.get("segmentation")
        # the common case, a compressed RLE with str counts at the image size, used as it is
        if type(segm) is dict and type(segm.get("counts")) is str and size is not None:
            rle_size = segm.get("size")
            if type(rle_size) is list and len(rle_size) == 2 and tuple(rle_size) == size:
                out.append(segm)
                continue
        if segm is None:
            raise ValueError(f"{what}[{i}] has no 'segmentation' (needed for iou_type='segm')")
        out.append(to_rle(segm, size, f"{what}[{i}]"))
    return out


def encode_masks(masks: Any, what: str) -> list[dict]:
    """Instance masks as compressed RLEs: ``[n, h, w]`` bool/0-1 arrays (numpy or torch), or a
    list of RLE / polygon-free ``segmentation`` dicts (checked with :func:`to_rle`)."""
    if isinstance(masks, (list, tuple)) and all(isinstance(m, dict) for m in masks):
        return [to_rle(m, None, f"{what}[{i}]") for i, m in enumerate(masks)]
    if hasattr(masks, "detach"):
        masks = masks.detach().cpu().numpy()
    arr = np.asarray(masks)
    if arr.ndim != 3:
        raise ValueError(f"{what}: expected [n, h, w] masks or a list of RLEs, got {arr.shape}")
    if not len(arr):
        return []
    return mask_utils.encode(np.asfortranarray(arr.transpose(1, 2, 0), dtype=np.uint8))


def image_rles(
    pred_masks: Any, gt_masks: Any, n_pred: int, n_gt: int
) -> tuple[list[dict], list[dict]]:
    """RLEs of one image's prediction and label masks, checked against the instance counts and
    for one common size (``None`` for an empty set)."""
    rles = []
    for masks, n, what in ((pred_masks, n_pred, "pred_masks"), (gt_masks, n_gt, "gt_masks")):
        rles.append([] if masks is None else encode_masks(masks, f"update: {what}"))
        if len(rles[-1]) != n:
            raise ValueError(f"update: {len(rles[-1])} {what} for {n} instances")
    sizes = {tuple(int(v) for v in r["size"]) for r in rles[0] + rles[1]}
    if len(sizes) > 1:
        raise ValueError(f"update: masks of one image differ in size: {sorted(sizes)}")
    return rles[0], rles[1]


def rle_areas(rles: list[dict]) -> np.ndarray:
    """Pixel area ``[N]`` (float64) of each compressed RLE."""
    # pycocotools' area() fails on lists longer than 255 under NumPy 2 (uint8 length): chunk
    chunks = [mask_utils.area(rles[i : i + 255]) for i in range(0, len(rles), 255)]
    return np.concatenate([np.zeros(0), *(np.asarray(c, np.float64).reshape(-1) for c in chunks)])


def group_pair_iou(
    dt_rle: list[dict], gt_rle: list[dict], gt_crowd: np.ndarray, key_d: np.ndarray,
    pair_d: np.ndarray, pair_g: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """Mask IoU of each (detection, GT) pair sharing a group key.

    The pairs must come as :func:`~fruitnet.evaluation.matching.key_pairs` gives them for
    detections sorted by group: each group one contiguous block, all its detections (in one order)
    each followed by all its GT (in one order), so a block is the group's IoU matrix, row-major.

    Args:
        dt_rle, gt_rle: Compressed RLEs of the detections and GT.
        gt_crowd: ``[G]`` bool, crowd GT (IoU denominator: the detection area).
        key_d: Group key (image and category) of each detection.
        pair_d, pair_g: The pairs, indices into the detections and GT.

    Returns:
        ``[len(pair_d)]`` float64 IoU.
    """
    iou = np.zeros(len(pair_d))
    bounds = np.flatnonzero(np.diff(key_d[pair_d], prepend=np.nan, append=np.nan))
    for lo, hi in zip(bounds[:-1].tolist(), bounds[1:].tolist()):
        n_g = int(np.argmax(pair_d[lo:hi] != pair_d[lo])) or hi - lo  # GT of the first detection
        dets, gts = pair_d[lo:hi:n_g], pair_g[lo : lo + n_g]
        if len(dets) * n_g != hi - lo:
            raise ValueError("group_pair_iou: pairs are not complete blocks per group")
        mat = mask_utils.iou(
            [dt_rle[d] for d in dets], [gt_rle[g] for g in gts], gt_crowd[gts].astype(np.uint8)
        )
        iou[lo:hi] = np.asarray(mat, dtype=np.float64).reshape(-1)
    return iou
