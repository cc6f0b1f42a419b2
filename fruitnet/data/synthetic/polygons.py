"""Masks to polygon labels: contours, light simplification, one-row joins, exact YOLO numbers.

Polygon vertices are pixel centres in pixel-index coordinates (``cv2.findContours`` output, what
``cv2.fillPoly`` and Ultralytics' rasteriser take back): filling the polygon gives the mask again,
less what the ``approxPolyDP`` simplification shaves off (IoU at least :data:`MIN_IOU`) and with
holes filled. Hence a polygon's enclosing box is the mask's exclusive-end box less one pixel at the
right and bottom.

A mask in several pieces (a leaf cuts a fruit in two) has one polygon per piece. A YOLO row holds a
single polygon, so :func:`join_pieces` walks all pieces in one closed path, linking neighbours at
their closest vertices and coming back along the same link, so that the links enclose no area
(Ultralytics' COCO converter joins pieces the same way). The links are drawn when the row is
filled: a one-pixel line per link, a few pixels per split mask. The COCO json carries the exact
masks as RLE instead: pycocotools fills polygons in pixel-corner coordinates, so these pixel-centre
outlines would read back about half a pixel smaller on every side (mask IoU 0.77 at 160 px).
"""

from __future__ import annotations

import cv2
import numpy as np

from fruitnet.data.synthetic.groundtruth import decode_rle

#: ``cv2.approxPolyDP`` tolerances in pixels, tried in turn until the filled pieces reach
#: :data:`MIN_IOU` with the mask: most masks keep the first (small files); small or ragged ones
#: fall back to finer outlines, down to every corner of the pixel boundary.
EPSILONS_PX = (1.0, 0.5, 0.01)
MIN_IOU = 0.95
_SCALE = 10**6  # six decimals


def _simplify(contours: list[np.ndarray], epsilon: float) -> list[np.ndarray]:
    pieces = []
    for c in contours:
        simple = cv2.approxPolyDP(c, epsilon, True)
        poly = simple if len(simple) >= 3 else c  # a thin sliver: keep its full outline
        if len(poly) >= 3:
            pieces.append(poly.reshape(-1, 2).astype(np.int32))
    return pieces


def fill_iou(pieces: list[np.ndarray], mask: np.ndarray) -> float:
    """IoU of the union of filled polygons (``cv2.fillPoly``, pixel vertices) with a mask."""
    filled = np.zeros(mask.shape, np.uint8)
    cv2.fillPoly(filled, [np.asarray(p, np.int32).reshape(-1, 2) for p in pieces], 1)
    inter = np.count_nonzero(filled & mask)
    union = np.count_nonzero(filled | mask)
    return inter / union if union else 1.0


def mask_pieces(
    mask: np.ndarray, epsilons: tuple[float, ...] = EPSILONS_PX, min_iou: float = MIN_IOU
) -> list[np.ndarray]:
    """Outer contours of a mask, one polygon per connected piece, largest first.

    Args:
        mask: Bool ``[H, W]``.
        epsilons: Simplification tolerances in pixels, coarsest first; the first whose filled
            pieces reach ``min_iou`` with the mask is used, else the last.
        min_iou: The IoU the simplified outline must keep.

    Returns:
        int32 ``[K, 2]`` pixel ``x, y`` polygons with ``K >= 3``; holes are filled (outer contours
        only). Pieces of one or two pixels are dropped unless nothing else is left, when the largest
        is kept with its points repeated up to three. Empty for an empty mask.
    """
    mask = np.ascontiguousarray(mask, np.uint8)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return []
    contours = sorted(contours, key=lambda c: (cv2.contourArea(c), len(c)), reverse=True)
    x, y, w, h = cv2.boundingRect(np.concatenate(contours))
    crop = mask[y : y + h, x : x + w]
    for eps in epsilons:
        pieces = _simplify(contours, eps)
        if pieces and fill_iou([p - [x, y] for p in pieces], crop) >= min_iou:
            break
    if not pieces:
        pts = contours[0].reshape(-1, 2).astype(np.int32)
        pieces = [pts[np.arange(3) % len(pts)]]
    return pieces


def _closest(a: np.ndarray, b: np.ndarray) -> tuple[float, int, int]:
    """Squared distance and vertex indices of the closest pair between polygons ``a`` and ``b``."""
    d = ((a[:, None, :].astype(np.int64) - b[None, :, :]) ** 2).sum(-1)
    i, j = np.unravel_index(int(np.argmin(d)), d.shape)
    return float(d[i, j]), int(i), int(j)


def join_pieces(pieces: list[np.ndarray]) -> np.ndarray:
    """Join polygons into one closed path whose fill is theirs (plus the one-pixel-wide links).

    Pieces are chained greedily from the first: each next piece is the remaining one nearest to the
    last, entered at its vertex closest to the previous piece. The path goes round each piece once,
    leaving at its link vertex for the next piece and, after the whole rest of the chain, coming
    back to that vertex before finishing the round, so every link is traversed there and back.

    Args:
        pieces: Polygons ``[K_i, 2]`` (as from :func:`mask_pieces`), at least one.

    Returns:
        ``[K, 2]`` vertices of the joined path (the input itself for a single piece).
    """
    if len(pieces) == 1:
        return pieces[0]
    chain, left = [0], list(range(1, len(pieces)))
    exits, entries = {}, {0: 0}
    while left:
        cur = chain[-1]
        best = min(left, key=lambda k: _closest(pieces[cur], pieces[k])[0])
        _, i, j = _closest(pieces[cur], pieces[best])
        exits[cur], entries[best] = i, j
        chain.append(best)
        left.remove(best)
    # Built from the far end back: the tail of the chain is a closed loop starting at its entry;
    # each earlier piece runs entry → exit, then the tail, then exit → round → entry.
    tail = None
    for k in reversed(chain):
        p = np.roll(pieces[k], -entries[k], axis=0)
        if tail is None:
            tail = np.concatenate([p, p[:1]])
            continue
        at = (exits[k] - entries[k]) % len(p)
        tail = np.concatenate([p[: at + 1], tail, p[at:], p[:1]])
    return tail


def normalised_strings(points: np.ndarray, width: int, height: int) -> list[str]:
    """Six-decimal strings of integer pixel vertices divided by the image size, read back exactly.

    Each value is the smallest six-decimal number not below ``x / width`` whose product with
    ``width`` (in float64 and in float32) still truncates to ``x``, so that a reader who scales back
    and casts to int, as Ultralytics' ``polygon2mask`` does, lands on the original pixel.

    Args:
        points: Integer ``[K, 2]`` pixel ``x, y``.
        width: Image width.
        height: Image height.

    Returns:
        ``2K`` strings ``x1 y1 x2 y2 ...``.
    """
    pts = np.asarray(points, np.int64)
    size = np.array([width, height], np.int64)
    k = (pts * _SCALE + size - 1) // size  # ceil(x / size) at six decimals, in integers
    v = k / _SCALE
    v32 = v.astype(np.float32) * size.astype(np.float32)
    k = k + ((np.floor(v * size) < pts) | (np.floor(v32) < pts))
    return [f"{int(q) // _SCALE}.{int(q) % _SCALE:06d}" for q in k.reshape(-1)]


def polygon_row(class_id: int, points: np.ndarray, width: int, height: int) -> str:
    """A YOLO segment row ``cls x1 y1 ... xn yn`` (normalised, six decimals)."""
    return " ".join([str(class_id), *normalised_strings(points, width, height)])


def segment_labels(gt: dict) -> tuple[list[str], list[str], list[dict]]:
    """Polygon labels of a frame's labelled objects, in the order of :func:`yolo_lines`.

    Args:
        gt: A ground-truth dict of :func:`~fruitnet.data.synthetic.groundtruth.build_ground_truth`.

    Returns:
        ``(visible_rows, amodal_rows, annotations)``: YOLO segment rows of the visible and of the
        amodal masks, line for line, and COCO annotations without ``id``/``image_id``
        (``category_id`` is ``class_id + 1``; ``bbox`` the visible box, ``area`` the visible mask
        area, ``segmentation``/``amodal_segmentation`` the exact masks as compressed RLE, plus
        ``amodal_bbox``, ``amodal_area``, ``occlusion``, ``cultivar`` and the gt ``object_id``).
    """
    w, h = gt["width"], gt["height"]
    visible_rows, amodal_rows, anns = [], [], []
    for o in gt["objects"]:
        if not o["labeled"]:
            continue
        vis, amo = decode_rle(o["visible_mask"]), decode_rle(o["amodal_mask"])
        vp, ap = mask_pieces(vis), mask_pieces(amo)
        visible_rows.append(polygon_row(o["class_id"], join_pieces(vp), w, h))
        amodal_rows.append(polygon_row(o["class_id"], join_pieces(ap), w, h))
        x1, y1, x2, y2 = o["visible_box"]
        a1, b1, a2, b2 = o["amodal_box"]
        anns.append(
            {
                "category_id": o["class_id"] + 1,
                "bbox": [x1, y1, x2 - x1, y2 - y1],
                "area": int(vis.sum()),
                # RLE, exact: pycocotools fills polygon outlines in pixel-corner coordinates, so
                # pixel-centre contours would read back 0.5 px smaller on every side
                "segmentation": o["visible_mask"],
                "amodal_segmentation": o["amodal_mask"],
                "amodal_bbox": [a1, b1, a2 - a1, b2 - b1],
                "amodal_area": int(amo.sum()),
                "iscrowd": 0,
                "occlusion": o["occlusion"],
                "cultivar": o["cultivar"],
                "object_id": o["id"],
            }
        )
    return visible_rows, amodal_rows, anns
