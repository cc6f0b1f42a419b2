"""Reading a COCO ground truth and result list into flat arrays (:class:`CocoArrays`).

Checks the input the way pycocotools would need it and names the first malformed entry. For
``iou_type="segm"`` the ``segmentation`` of every GT annotation (polygons, uncompressed or
compressed RLE; crowd regions are RLE) and of every detection (RLE; polygons also accepted) is
converted to a compressed RLE at the image's resolution. As in pycocotools' ``loadRes``, a
detection's area (which decides its area range when unmatched) is its ``bbox`` area when the
result list carries boxes (its first entry has a non-empty ``bbox``), else its mask area; GT use
their ``area`` field (the mask area when it is missing, where pycocotools raises KeyError).
"""

from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from fruitnet.evaluation.mask_iou import rle_areas, to_rles

_DT_KEYS = ("image_id", "category_id", "bbox", "score")
_GT_LISTS = ("images", "categories")


@dataclass
class CocoArrays:
    """A detection benchmark as flat arrays: the input of
    :func:`~fruitnet.evaluation.coco_eval.evaluate_arrays`.

    GT and detection arrays index images by ``0..n_images-1`` and categories by their position in
    ``cat_ids``; boxes are float64 ``[N, 4]`` ``x, y, w, h`` (for ``segm``, where only masks
    and areas count, zeros except detection boxes of results that carry them).

    Attributes:
        n_images: Number of evaluated images.
        cat_ids: ``[K]`` category ids, ascending (``cat_names``: their names).
        gt_image, gt_cat, gt_box: Image index, category index and box of each GT.
        gt_area, gt_crowd, gt_id: COCO ``area`` (decides the area range), ``iscrowd`` and
            annotation id (only id 0 matters, see the module docstring) of each GT.
        dt_image, dt_cat, dt_box, dt_score: Image index, category index, box and float64
            confidence of each detection.
        gt_rle, dt_rle: Compressed RLEs (``{"size", "counts": bytes}``) of each GT and detection
            for mask IoU (``segm``); None for box IoU.
        dt_area: ``[D]`` area of each detection for the area ranges; None: the box area.
    """

    n_images: int
    cat_ids: np.ndarray
    cat_names: list[str]
    gt_image: np.ndarray
    gt_cat: np.ndarray
    gt_box: np.ndarray
    gt_area: np.ndarray
    gt_crowd: np.ndarray
    gt_id: np.ndarray
    dt_image: np.ndarray
    dt_cat: np.ndarray
    dt_box: np.ndarray
    dt_score: np.ndarray
    gt_rle: list[dict] | None = None
    dt_rle: list[dict] | None = None
    dt_area: np.ndarray | None = None


def _load_json(src: Any, what: str) -> Any:
    if isinstance(src, (str, os.PathLike)):
        try:
            with open(src, encoding="utf-8") as f:
                return json.load(f)
        except FileNotFoundError:
            raise FileNotFoundError(f"{what} file not found: {os.fspath(src)}") from None
        except json.JSONDecodeError as e:
            raise ValueError(f"{what} file {os.fspath(src)} is not valid JSON: {e}") from None
    return src


def _bad_item(items: list, keys: tuple[str, ...], what: str) -> ValueError:
    """The error for the first entry of ``items`` lacking a key or holding a malformed value."""
    for i, item in enumerate(items):
        if not isinstance(item, dict):
            return ValueError(f"{what}[{i}] is a {type(item).__name__}, expected a dict")
        missing = [k for k in keys if k not in item]
        if missing:
            return ValueError(f"{what}[{i}] is missing key {missing[0]!r} (need {', '.join(keys)})")
        box = item["bbox"] if "bbox" in keys else [0, 0, 0, 0]
        if not isinstance(box, (list, tuple)) or len(box) != 4 or not all(map(_is_number, box)):
            return ValueError(f"{what}[{i}] has bbox {box!r}; expected 4 numbers [x, y, w, h]")
        bad = [k for k in keys if k != "bbox" and not _is_number(item[k])]
        if bad and (bad[0] == "score" or not isinstance(item[bad[0]], str)):
            return ValueError(f"{what}[{i}] has {bad[0]} {item[bad[0]]!r}; expected a number")
    return ValueError(f"{what}: malformed entries")


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)


def _table(items: list, keys: tuple[str, ...], what: str) -> list:
    """Columns ``keys`` of a list of dicts, ``bbox`` and ``score`` as float64 arrays.

    Raises:
        ValueError: Naming the first entry that lacks a key or holds a malformed value.
    """
    try:
        cols = [[item[k] for item in items] for k in keys]
        for i, k in enumerate(keys):
            if k in ("bbox", "score"):
                shape = (len(items), 4)[: 2 if k == "bbox" else 1]
                arr = np.asarray(cols[i]) if items else np.zeros(shape)
                if arr.dtype.kind not in "iuf" or arr.shape != shape:
                    raise TypeError(k)
                cols[i] = arr.astype(np.float64)
    except (KeyError, TypeError, ValueError):
        raise _bad_item(items, keys, what) from None
    for i, k in enumerate(keys):
        if k in ("bbox", "score"):
            _check_finite(cols[i], what, k)
    return cols


def _check_finite(values: np.ndarray, what: str, key: str) -> None:
    """Refuse NaN/inf (pycocotools computes with them and gives numbers that mean nothing)."""
    finite = np.isfinite(values)
    bad = ~(finite.all(axis=1) if finite.ndim == 2 else finite)
    if bad.any():
        i = int(np.argmax(bad))
        value = values[i].tolist()
        raise ValueError(
            f"{what}[{i}].{key} has a non-finite value ({_show(value)}); pycocotools would "
            f"silently compute with it"
            + (f" ({int(bad.sum())} such entries)" if bad.sum() > 1 else "")
        )


def _show(value: Any) -> str:
    if isinstance(value, list):
        bad = [v for v in value if not np.isfinite(v)]
        return ", ".join(map(str, bad))
    return str(value)


def _lookup(values: list, ids: list) -> np.ndarray:
    """Index of each of ``values`` in ``ids``; -1 where absent."""
    lut = {v: i for i, v in enumerate(ids)}
    return np.array([lut.get(v, -1) for v in values], dtype=np.int64).reshape(-1)


def _image_sizes(images: list) -> dict:
    """Image id -> ``(height, width)`` for images that state both."""
    return {
        im["id"]: (int(im["height"]), int(im["width"]))
        for im in images
        if _is_number(im.get("height")) and _is_number(im.get("width"))
    }


def _sizes_of(ids: list, sizes: dict) -> list:
    try:
        return [sizes.get(i) for i in ids]
    except TypeError:  # an unhashable id: reported by the id lookup
        return [None] * len(ids)


def coco_to_arrays(
    gt: dict | str | os.PathLike, dt: list | str | os.PathLike, iou_type: str = "bbox"
) -> CocoArrays:
    """Check a COCO ground truth and a list of results, and convert them to :class:`CocoArrays`.

    Args:
        gt: COCO instances json (path or loaded dict with images, annotations, categories).
        dt: Result list ``[{"image_id", "category_id", "bbox": [x, y, w, h], "score"}]`` or a path;
            with ``iou_type="segm"`` each result needs a ``segmentation`` and ``bbox`` is optional.
        iou_type: ``"bbox"``, or ``"segm"`` to also read the masks as RLEs (``gt_rle``, ``dt_rle``).

    Raises:
        ValueError: Malformed input (missing key, bbox not 4 numbers, unknown image, a malformed
            or missing segmentation), named.
        FileNotFoundError: A path that does not exist.
    """
    gt, dt = _load_json(gt, "ground-truth"), _load_json(dt, "detections")
    if not isinstance(gt, dict) or not all(isinstance(gt.get(k), list) for k in _GT_LISTS):
        raise ValueError("ground truth must be a COCO dict with 'images' and 'categories' lists")
    if not isinstance(dt, list):
        raise ValueError(f"detections must be a list of result dicts, got {type(dt).__name__}")
    segm = iou_type == "segm"
    img_ids = sorted(set(_table(gt["images"], ("id",), "images")[0]))
    _table(gt["categories"], ("id",), "categories")
    cats = sorted({c["id"]: str(c.get("name", c["id"])) for c in gt["categories"]}.items())
    cat_ids = [c for c, _ in cats]
    sizes = _image_sizes(gt["images"]) if segm else {}
    anns = gt.get("annotations", [])
    if segm:
        g_img, g_cat = _table(anns, ("image_id", "category_id"), "annotations")
        g_rle = to_rles(anns, _sizes_of(g_img, sizes), "annotations")
        default_area, g_box = rle_areas(g_rle), np.zeros((len(anns), 4))
    else:
        g_img, g_cat, g_box = _table(anns, ("image_id", "category_id", "bbox"), "annotations")
        default_area = g_box[:, 2] * g_box[:, 3]
    try:
        g_area = np.array(
            [a.get("area", d) for a, d in zip(anns, default_area.tolist())], float
        ).reshape(len(anns))
    except (TypeError, ValueError):
        bad = next(i for i, a in enumerate(anns) if not _is_number(a.get("area", 0)))
        raise ValueError(
            f"annotations[{bad}] has area {anns[bad]['area']!r}; expected a number"
        ) from None
    _check_finite(g_area, "annotations", "area")
    gt_cols = {
        "gt_box": g_box,
        "gt_area": g_area,
        "gt_crowd": np.array([bool(a.get("iscrowd", 0)) for a in anns], dtype=bool),
        "gt_id": np.array([a.get("id", i + 1) for i, a in enumerate(anns)]),
        "gt_image": _lookup(g_img, img_ids),
        "gt_cat": _lookup(g_cat, cat_ids),
    }
    keep_g = (gt_cols["gt_image"] >= 0) & (gt_cols["gt_cat"] >= 0)
    # pycocotools' loadRes: results whose first entry has a bbox are box results (area w * h)
    with_box = not segm or (bool(dt) and isinstance(dt[0], dict) and dt[0].get("bbox", []) != [])
    keys = _DT_KEYS if with_box else ("image_id", "category_id", "score")
    d_img, d_cat, *d_box, d_score = _table(dt, keys, "detections")
    try:
        d_idx, d_cat = _lookup(d_img, img_ids), _lookup(d_cat, cat_ids)
    except TypeError:
        raise _bad_item(dt, keys, "detections") from None
    if (d_idx < 0).any():
        i, n = int(np.argmax(d_idx < 0)), int((d_idx < 0).sum())
        raise ValueError(
            f"detections[{i}] has image_id {dt[i]['image_id']!r}, not an image of "
            f"the ground truth ({n} such detections; pycocotools rejects them too)"
        )
    keep_d = d_cat >= 0  # detections of categories outside the GT are dropped, as in pycocotools
    if not keep_d.all():
        unknown = sorted({dt[i]["category_id"] for i in np.flatnonzero(~keep_d)}, key=str)
        shown = ", ".join(map(repr, unknown[:10])) + (", ..." if len(unknown) > 10 else "")
        warnings.warn(
            f"{int((~keep_d).sum())} detections have category ids [{shown}] that are not "
            f"categories of the ground truth; they are not evaluated (as in pycocotools)",
            stacklevel=3,
        )
    masks: dict[str, Any] = {}
    if segm:
        d_rle = to_rles(dt, _sizes_of(d_img, sizes), "detections")
        d_box = d_box[0] if with_box else np.zeros((len(dt), 4))
        d_area = d_box[:, 2] * d_box[:, 3] if with_box else rle_areas(d_rle)
        masks = {
            "gt_rle": [g_rle[i] for i in np.flatnonzero(keep_g)],
            "dt_rle": [d_rle[i] for i in np.flatnonzero(keep_d)],
            "dt_area": d_area[keep_d],
        }
    else:
        d_box = d_box[0]
    dt_cols = {"dt_image": d_idx, "dt_cat": d_cat, "dt_box": d_box, "dt_score": d_score}
    return CocoArrays(
        n_images=len(img_ids),
        cat_ids=np.array(cat_ids),
        cat_names=[n for _, n in cats],
        **{k: v.reshape(len(keep_g), *v.shape[1:])[keep_g] for k, v in gt_cols.items()},
        **{k: v[keep_d] for k, v in dt_cols.items()},
        **masks,
    )
