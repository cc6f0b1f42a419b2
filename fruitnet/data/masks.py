"""Ground-truth instance masks from label polygons, and Ultralytics-style overlap index maps.

Polygons are normalised ``x, y``; the two label formats place the pixel grid differently, and each
is filled by its own rule so that a dataset's masks are what its own tools see:

* ``"coco"``: the continuous image plane where pixel ``(i, j)`` covers ``[j, j + 1) x [i, i + 1)``;
  filled by pycocotools' polygon filler, exactly what ``COCO.annToMask`` and the ``segm``
  evaluation see.
* ``"yolo"``: vertices are pixel indices (pixel centres); scaled to pixels, truncated to int and
  filled by ``cv2.fillPoly``, edge pixels included, as Ultralytics' ``polygon2mask`` does. Filled
  by the COCO rule instead, such a polygon loses about half a pixel on every side.

A record's rule follows its label file (``.json``: COCO, else YOLO). Several polygons of one
instance are united.

Example:
    >>> import numpy as np
    >>> square = np.array([[0.25, 0.25], [0.75, 0.25], [0.75, 0.75], [0.25, 0.75]])
    >>> int(rasterize([square], (8, 8)).sum())
    16
"""

from __future__ import annotations

import cv2
import numpy as np
from pycocotools import mask as mask_utils

from fruitnet.data.formats import LabelRecord

CONVENTIONS = ("coco", "yolo")


def convention_of(record: LabelRecord) -> str:
    """The polygon convention of a record: ``"coco"`` for labels from a json, else ``"yolo"``."""
    return "coco" if str(record.label_file or "").endswith(".json") else "yolo"


def rasterize(
    polygons: list[np.ndarray], shape: tuple[int, int], convention: str = "coco"
) -> np.ndarray:
    """Fill the union of normalised polygons at ``shape``.

    Args:
        polygons: Each ``[K, 2]`` normalised ``x, y`` (``K >= 3``; shorter ones are ignored).
        shape: ``(h, w)`` of the mask.
        convention: ``"coco"`` or ``"yolo"`` (module docstring).

    Returns:
        ``[h, w]`` bool.
    """
    if convention not in CONVENTIONS:
        raise ValueError(f"rasterize: convention must be one of {CONVENTIONS}, got {convention!r}")
    h, w = int(shape[0]), int(shape[1])
    scale = np.array([w, h], np.float64)
    if convention == "yolo":
        pts = [
            (np.asarray(p, np.float64).reshape(-1, 2) * scale).astype(np.int32)
            for p in polygons
            if np.asarray(p).size >= 6
        ]
        m = np.zeros((h, w), np.uint8)
        for poly in pts if h and w else []:  # one by one: a joint call is even-odd (holes)
            cv2.fillPoly(m, [poly], 1)
        return m.astype(bool)
    flat = [
        (np.asarray(p, np.float64).reshape(-1, 2) * scale).reshape(-1).tolist()
        for p in polygons
        if np.asarray(p).size >= 6
    ]
    if not flat or h == 0 or w == 0:
        return np.zeros((h, w), bool)
    rle = mask_utils.merge(mask_utils.frPyObjects(flat, h, w))
    return mask_utils.decode(rle).astype(bool)


def box_mask(box_xywhn: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """The filled box ``cx, cy, w, h`` (normalised) at ``shape``: pixels whose centre is inside."""
    h, w = shape
    cx, cy, bw, bh = (float(v) for v in box_xywhn)
    x1, x2 = round((cx - bw / 2) * w), round((cx + bw / 2) * w)
    y1, y2 = round((cy - bh / 2) * h), round((cy + bh / 2) * h)
    m = np.zeros((h, w), bool)
    m[max(y1, 0) : max(y2, 0), max(x1, 0) : max(x2, 0)] = True
    return m


def instance_masks(
    record: LabelRecord, shape: tuple[int, int] | None = None, amodal: bool = False
) -> np.ndarray:
    """One mask per instance, in record order, whatever labels the record has.

    An instance without a polygon gets its filled box; with ``amodal``, an instance without an
    amodal polygon gets its visible mask (an unoccluded fruit's amodal mask is its visible one).

    Args:
        record: The labels of one image.
        shape: ``(h, w)`` of the masks (default: the image's ``record.shape``).
        amodal: Rasterise ``amodal_segments`` instead of ``segments``.

    Returns:
        ``[n, h, w]`` bool.
    """
    h, w = record.shape if shape is None else shape
    rule = convention_of(record)
    out = np.zeros((len(record), h, w), bool)
    for i in range(len(record)):
        amodal_polys = record.amodal_segments[i] if amodal and record.amodal_segments else []
        polys = amodal_polys or (record.segments[i] if record.segments else [])
        out[i] = rasterize(polys, (h, w), rule) if polys else box_mask(record.bboxes[i], (h, w))
    return out


def record_masks(
    record: LabelRecord, shape: tuple[int, int] | None = None, amodal: bool = False
) -> np.ndarray | None:
    """Ground-truth masks of a record at its original resolution (or ``shape``).

    Args:
        record: The labels of one image.
        shape: ``(h, w)`` of the masks (default: ``record.shape``).
        amodal: Amodal masks (instances without an amodal polygon: their visible mask).

    Returns:
        ``[n, h, w]`` bool in record order (an instance without a polygon: its filled box), or
        ``None`` when the record has no polygon (no amodal polygon, with ``amodal``).
    """
    segments = record.amodal_segments if amodal else record.segments
    if not any(segments):
        return None
    return instance_masks(record, shape, amodal)


def overlap_index_map(masks: np.ndarray) -> np.ndarray:
    """Ultralytics' ``overlap_mask`` target: one index map for the instances of an image.

    Masks are painted in order of decreasing area (stable: equal areas in instance order), so a
    smaller instance lies on top of a larger one; pixel value ``j + 1`` means instance ``j`` (the
    instance order is kept, unlike Ultralytics, which re-sorts the targets), 0 background.

    Args:
        masks: ``[n, h, w]`` per-instance masks (bool or 0/1).

    Returns:
        ``[h, w]`` uint8, or int32 for more than 255 instances.
    """
    n, h, w = masks.shape
    out = np.zeros((h, w), np.int32 if n > 255 else np.uint8)
    areas = masks.reshape(n, -1).astype(bool).sum(1)
    for j in np.argsort(-areas, kind="stable"):
        out[masks[j].astype(bool)] = j + 1
    return out
