"""COCO bbox mAP, vectorised, agreeing with pycocotools' ``COCOeval`` to float precision.

Semantics of pycocotools' ``cocoeval.py`` (``COCOeval.evaluate`` and ``accumulate``): images and
categories are those of the GT; per image and category the detections are sorted by score (stable)
and cut to ``max_dets``; each is greedily matched, at each IoU threshold 0.50:0.05:0.95, to the
unmatched GT of highest IoU (ties to the later GT, non-ignored GT first; crowd GT may be matched
repeatedly, uses the detection area as IoU denominator and makes the detection ignored); GT outside
an area range (``area`` field) is ignored, and so are unmatched detections whose box area is outside
it; precision is made monotone and sampled at 101 recall points (``searchsorted(side="left")``, as
pycocotools 2.0 does); AP is the mean over classes with GT. Here all (detection, GT) IoUs of a group
are computed at once, pairs below IoU 0.5 dropped, and the greedy matching loops over detection
*rank* only (≤ ``max_dets`` steps), each step vectorised over groups, area ranges and IoU
thresholds.

Where pycocotools has no answer, or an accident: a detection on an image absent from the GT raises
``ValueError`` (pycocotools asserts); a NaN or infinite ``bbox``, ``score`` or ``area`` raises
``ValueError`` naming the entry, where pycocotools silently computes with it; detections of a
category absent from the GT are dropped as in pycocotools, with one warning naming their count and
category ids; a match to a GT of annotation id 0 counts as no match, as in pycocotools; GT without
``iscrowd`` is not crowd, without ``area`` uses ``w * h`` (pycocotools: KeyError);
``max_dets`` other than 100 is used by every stat (pycocotools' ``map50_95`` is then -1: its
first summary line hard-codes 100), ``[1, 10, max_dets]`` sorted as pycocotools does; an empty
detection list gives zeros (pycocotools fails on it).
"""

from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from fruitnet.evaluation.matching import candidate_rows, key_pairs

IOU_THRESHOLDS = np.linspace(0.5, 0.95, 10)
RECALL_THRESHOLDS = np.linspace(0.0, 1.0, 101)
AREA_RANGES = np.array([[0, 1e5**2], [0, 32**2], [32**2, 96**2], [96**2, 1e5**2]], dtype=np.float64)
STAT_NAMES = (
    "map50_95", "map50", "map75", "map_small", "map_medium", "map_large",
    "ar1", "ar10", "ar100", "ar_small", "ar_medium", "ar_large",
)  # fmt: skip
_DT_KEYS = ("image_id", "category_id", "bbox", "score")
_GT_LISTS = ("images", "categories")


@dataclass
class CocoArrays:
    """A detection benchmark as flat arrays: the input of :func:`evaluate_arrays`.

    GT and detection arrays index images by ``0..n_images-1`` and categories by their position in
    ``cat_ids``; boxes are float64 ``[N, 4]`` ``x, y, w, h``.

    Attributes:
        n_images: Number of evaluated images.
        cat_ids: ``[K]`` category ids, ascending (``cat_names``: their names).
        gt_image, gt_cat, gt_box: Image index, category index and box of each GT.
        gt_area, gt_crowd, gt_id: COCO ``area`` (decides the area range), ``iscrowd`` and
            annotation id (only id 0 matters, see the module docstring) of each GT.
        dt_image, dt_cat, dt_box, dt_score: Image index, category index, box and float64
            confidence of each detection.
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
        box = item["bbox"]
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


def coco_to_arrays(gt: dict | str | os.PathLike, dt: list | str | os.PathLike) -> CocoArrays:
    """Check a COCO ground truth and a list of results, and convert them to :class:`CocoArrays`.

    Args:
        gt: COCO instances json (path or loaded dict with images, annotations, categories).
        dt: Result list ``[{"image_id", "category_id", "bbox": [x, y, w, h], "score"}]`` or a path.

    Raises:
        ValueError: Malformed input (missing key, bbox not 4 numbers, unknown image), named.
        FileNotFoundError: A path that does not exist.
    """
    gt, dt = _load_json(gt, "ground-truth"), _load_json(dt, "detections")
    if not isinstance(gt, dict) or not all(isinstance(gt.get(k), list) for k in _GT_LISTS):
        raise ValueError("ground truth must be a COCO dict with 'images' and 'categories' lists")
    if not isinstance(dt, list):
        raise ValueError(f"detections must be a list of result dicts, got {type(dt).__name__}")
    img_ids = sorted(set(_table(gt["images"], ("id",), "images")[0]))
    _table(gt["categories"], ("id",), "categories")
    cats = sorted({c["id"]: str(c.get("name", c["id"])) for c in gt["categories"]}.items())
    cat_ids = [c for c, _ in cats]
    anns, a_keys = gt.get("annotations", []), ("image_id", "category_id", "bbox")
    g_img, g_cat, g_box = _table(anns, a_keys, "annotations")
    try:
        g_area = np.array(
            [a.get("area", w * h) for a, (_, _, w, h) in zip(anns, g_box.tolist())], float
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
    d_img, d_cat, d_box, d_score = _table(dt, _DT_KEYS, "detections")
    try:
        d_img, d_cat = _lookup(d_img, img_ids), _lookup(d_cat, cat_ids)
    except TypeError:
        raise _bad_item(dt, _DT_KEYS, "detections") from None
    if (d_img < 0).any():
        i, n = int(np.argmax(d_img < 0)), int((d_img < 0).sum())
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
    dt_cols = {"dt_image": d_img, "dt_cat": d_cat, "dt_box": d_box, "dt_score": d_score}
    return CocoArrays(
        n_images=len(img_ids),
        cat_ids=np.array(cat_ids),
        cat_names=[n for _, n in cats],
        **{k: v.reshape(len(keep_g), *v.shape[1:])[keep_g] for k, v in gt_cols.items()},
        **{k: v[keep_d] for k, v in dt_cols.items()},
    )


def _pair_iou(dbox: np.ndarray, gbox: np.ndarray, crowd: np.ndarray) -> np.ndarray:
    """IoU of paired ``x, y, w, h`` boxes, with pycocotools' ``bbIou`` float operations."""
    w = np.minimum(dbox[:, 2] + dbox[:, 0], gbox[:, 2] + gbox[:, 0])
    w -= np.maximum(dbox[:, 0], gbox[:, 0])
    h = np.minimum(dbox[:, 3] + dbox[:, 1], gbox[:, 3] + gbox[:, 1])
    h -= np.maximum(dbox[:, 1], gbox[:, 1])
    inter = w * h
    d_area = dbox[:, 2] * dbox[:, 3]
    union = np.where(crowd, d_area, d_area + gbox[:, 2] * gbox[:, 3] - inter)
    ok = (w > 0) & (h > 0)
    return np.where(ok, inter / np.where(ok, union, 1.0), 0.0)


def _match(data: CocoArrays, det: np.ndarray, rank: np.ndarray, gt_ign: np.ndarray) -> np.ndarray:
    """Greedy matching of the kept detections ``det`` (grouped, by rank) to the GT.

    Returns:
        ``[3, n_matches]``: detection position in ``det``, row ``a * T + t``, matched GT index.
    """
    n_g, n_img = len(data.gt_image), data.n_images
    n_a, n_t = len(AREA_RANGES), len(IOU_THRESHOLDS)
    found = [np.zeros((3, 0), dtype=np.int64)]
    pair_d, pair_g = key_pairs(data.dt_cat[det] * n_img + data.dt_image[det],
                               data.gt_cat * n_img + data.gt_image)  # fmt: skip
    iou = _pair_iou(data.dt_box[det[pair_d]], data.gt_box[pair_g], data.gt_crowd[pair_g])
    cand = iou >= min(IOU_THRESHOLDS[0], 1 - 1e-10)  # no other pair can ever match
    pair_d, pair_g, iou = pair_d[cand], pair_g[cand], iou[cand]
    if not len(pair_d):
        return found[0]
    # One padded row of candidate GTs (in GT order) per detection, rows sorted by rank.
    rows_d, n_cand, cand_g, cand_iou, pad = candidate_rows(pair_d, pair_g, iou, rank, 0)
    # `used` rows: the GTs, then n_g (never set; crowd GT and padding read it), n_g + 1 (a bin).
    read_g = np.where(data.gt_crowd[cand_g] | pad, n_g, cand_g)
    write_g = np.where(read_g == n_g, n_g + 1, cand_g)
    qualifies = cand_iou[:, :, None] >= np.minimum(IOU_THRESHOLDS, 1 - 1e-10)  # [rows, C, T]
    # One key orders the candidates: regular GT by IoU (>= 0.5), ignored GT by IoU / 16 (exact,
    # < 0.5), so the best regular GT wins, else the best ignored one; ties go to the later GT.
    key = np.where(gt_ign[cand_g], cand_iou[:, :, None] * 0.0625, cand_iou[:, :, None])
    used = np.zeros((n_g + 2, n_a, n_t), dtype=bool)
    bounds = np.flatnonzero(np.diff(rank[rows_d], prepend=-1, append=-1))
    for lo_r, hi_r in zip(bounds[:-1], bounds[1:]):
        k = int(n_cand[lo_r:hi_r].max())
        ok = qualifies[lo_r:hi_r, :k, None, :] & ~used[read_g[lo_r:hi_r, :k]]  # [n, k, A, T]
        if k == 1:
            has, best = ok[:, 0], np.zeros(ok[:, 0].shape, dtype=np.int64)
        else:
            score = np.where(ok, key[lo_r:hi_r, :k, :, None], -1.0)
            best = k - 1 - np.argmax(score[:, ::-1], axis=1)
            has = ok.any(axis=1)
        r_i, a_i, t_i = np.nonzero(has)
        b_i = best[r_i, a_i, t_i]
        found.append(np.stack([rows_d[lo_r + r_i], a_i * n_t + t_i, cand_g[lo_r + r_i, b_i]]))
        used[write_g[lo_r + r_i, b_i], a_i, t_i] = True
    return np.concatenate(found, axis=1)


def _recall_needs(npig: np.ndarray) -> np.ndarray:
    """``[K, A, R]`` least TP count with ``tp / npig >= threshold`` in float64 (exact search)."""
    n = np.maximum(npig, 1)[..., None, None].astype(np.float64)
    thr = RECALL_THRESHOLDS[:, None]
    cands = np.maximum(np.floor(thr * n) - 1, 0) + np.arange(4)  # [K, A, R, 4]
    first = np.argmax(cands / n >= thr, axis=-1)
    return np.take_along_axis(cands, first[..., None], -1)[..., 0].astype(np.int64)


def _accumulate(
    data: CocoArrays, det: np.ndarray, rank: np.ndarray, match: np.ndarray, gt_ign: np.ndarray,
    max_dets: list[int],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Precision ``[T, R, K, A, M]``, recall ``[T, K, A, M]`` (-1 where no GT), ``npig [K, A]``.

    pycocotools' precision at a recall threshold is the monotone precision at the first detection
    reaching that recall, which is always a true positive; so only the TPs are kept, per
    (area, IoU threshold) row and category, with the FP count before each.
    """
    n_k, n_a, n_t = len(data.cat_ids), len(AREA_RANGES), len(IOU_THRESHOLDS)
    n_rows, n_d = n_a * n_t, len(det)
    npig = np.stack([np.bincount(data.gt_cat[~gt_ign[:, a]], minlength=n_k) for a in range(n_a)], 1)
    d_i, row_i, m_gt = match
    to_ign = gt_ign[m_gt, row_i // n_t]  # matched to a crowd / out-of-range GT: ignored
    eff = data.gt_id[m_gt] != 0  # pycocotools reads a match to GT id 0 as no match
    tp_flag = np.zeros((n_rows, n_d), dtype=bool)
    tp_flag[row_i[eff & ~to_ign], d_i[eff & ~to_ign]] = True
    area = data.dt_box[det, 2] * data.dt_box[det, 3]
    outside = (area < AREA_RANGES[:, :1]) | (area > AREA_RANGES[:, 1:])  # [A, D]
    fp_flag = np.repeat(~outside, n_t, axis=0)
    fp_flag[row_i[eff | to_ign], d_i[eff | to_ign]] = False
    cat = data.dt_cat[det]
    order = np.lexsort((rank, data.dt_image[det], -data.dt_score[det], cat))
    row_area = np.repeat(np.arange(n_a), n_t)
    needs, npig_rows = _recall_needs(npig)[:, row_area], npig[:, row_area]  # [K, rows, (R)]
    precision = -np.ones((n_t, len(RECALL_THRESHOLDS), n_k, n_a, len(max_dets)))
    recall = -np.ones((n_t, n_k, n_a, len(max_dets)))
    for mi, md in enumerate(max_dets):
        sel = order[rank[order] < md]
        cat_s = cat[sel]
        tps, fps = np.take(tp_flag, sel, axis=1), np.take(fp_flag, sel, axis=1)
        bounds = np.searchsorted(cat_s, np.arange(n_k + 1))
        for k in range(n_k):
            if npig[k].max() == 0:
                continue
            row, col = np.nonzero(tps[:, bounds[k] : bounds[k + 1]])
            counts = np.bincount(row, minlength=n_rows)
            j = np.arange(1, len(row) + 1) - np.repeat(np.cumsum(counts) - counts, counts)
            n_fp = np.cumsum(fps[:, bounds[k] : bounds[k + 1]], axis=1, dtype=np.int64)[row, col]
            pr = np.zeros((n_rows, max(int(counts.max()), 1)))
            pr[row, j - 1] = j / ((n_fp + j).astype(np.float64) + np.spacing(1))
            pr = np.maximum.accumulate(pr[:, ::-1], axis=1)[:, ::-1]
            q = np.take_along_axis(pr, np.clip(needs[k] - 1, 0, pr.shape[1] - 1), axis=1)
            q = np.where(needs[k] <= counts[:, None], q, 0.0)  # [rows, R]
            precision[:, :, k, :, mi] = q.reshape(n_a, n_t, -1).transpose(1, 2, 0)
            recall[:, k, :, mi] = (counts / np.maximum(npig_rows[k], 1)).reshape(n_a, n_t).T
    missing = npig == 0  # [K, A]
    precision[:, :, missing, :] = -1
    recall[:, missing, :] = -1
    return precision, recall, npig


def _mean_valid(s: np.ndarray) -> float:
    s = s[s > -1]
    return float(np.mean(s)) if s.size else -1.0


def evaluate_arrays(data: CocoArrays, max_dets: int = 100) -> dict:
    """COCO bbox evaluation of :class:`CocoArrays` (the engine behind :func:`evaluate_coco`).

    Args:
        data: Ground truth and detections as flat arrays.
        max_dets: Detections kept per image and category; recall stats use ``[1, 10, max_dets]``.

    Returns:
        The 12 COCO stats under :data:`STAT_NAMES`, ``stats`` (the same as a list, in
        pycocotools' order), ``per_class`` ``{cat_id: {"name", "map50_95", "map50", "n_gt"}}``
        (-1 for classes without GT), ``n_images``, ``n_gt``, ``n_dt``.
    """
    if int(max_dets) < 1:
        raise ValueError(f"max_dets must be >= 1, got {max_dets}")
    max_list = sorted([1, 10, int(max_dets)])
    group = data.dt_cat * data.n_images + data.dt_image
    order = np.lexsort((-data.dt_score, group))  # stable: ties keep the input order
    new = np.flatnonzero(np.diff(group[order], prepend=-1))
    rank_all = np.arange(len(order)) - np.repeat(new, np.diff(np.append(new, len(order))))
    det, rank = order[rank_all < max_list[-1]], rank_all[rank_all < max_list[-1]]
    area = data.gt_area[:, None]
    gt_ign = data.gt_crowd[:, None] | (area < AREA_RANGES[:, 0]) | (area > AREA_RANGES[:, 1])
    match = _match(data, det, rank, gt_ign)
    p, r = _accumulate(data, det, rank, match, gt_ign, max_list)[:2]
    every = slice(None)  # pycocotools' summarize(): AP at (IoU, area), AR at (area, max_dets)
    stats = [_mean_valid(p[t, :, :, a, 2]) for t, a in ((every, 0), (0, 0), (5, 0))]
    stats += [_mean_valid(p[:, :, :, a, 2]) for a in (1, 2, 3)]
    stats += [
        _mean_valid(r[:, :, a, m]) for a, m in ((0, 0), (0, 1), (0, 2), (1, 2), (2, 2), (3, 2))
    ]
    out: dict[str, Any] = dict(zip(STAT_NAMES, stats))
    out["stats"] = stats
    n_gt = np.bincount(data.gt_cat[~data.gt_crowd], minlength=len(data.cat_ids))
    keys = ("name", "map50_95", "map50", "n_gt")
    out["per_class"] = {
        c: dict(zip(keys, (name, _mean_valid(p[:, :, k, 0, 2]), _mean_valid(p[0, :, k, 0, 2]),
                           int(n_gt[k]))))
        for k, (c, name) in enumerate(zip(data.cat_ids.tolist(), data.cat_names))
    }  # fmt: skip
    out.update(n_images=data.n_images, n_gt=len(data.gt_image), n_dt=len(data.dt_image))
    return out


def evaluate_coco(
    gt: dict | str | os.PathLike,
    dt: list | str | os.PathLike,
    iou_type: str = "bbox",
    max_dets: int = 100,
) -> dict:
    """COCO mAP of detection results, equal to pycocotools' ``COCOeval`` stats.

    Args:
        gt: COCO instances json: a path or the loaded dict.
        dt: Results ``[{"image_id", "category_id", "bbox": [x, y, w, h], "score"}]`` or a path.
        iou_type: Only ``"bbox"`` is supported.
        max_dets: Detections kept per image and category (COCO: 100).

    Returns:
        The 12 COCO stats by name and as ``stats``, ``per_class`` and counts; see
        :func:`evaluate_arrays`.

    Raises:
        ValueError: Malformed input (the message names the entry), including a NaN or infinite
            ``bbox``, ``score`` or ``area``: fruitnet rejects these where pycocotools would
            silently compute with them; or an unsupported ``iou_type``.
        FileNotFoundError: A path that does not exist.

    Warns:
        UserWarning: Once, for detections whose category is not in the ground truth (their count
            and category ids); they are left out, as pycocotools leaves them out.

    Example:
        >>> gt = {"images": [{"id": 1}], "categories": [{"id": 1, "name": "apple"}],
        ...       "annotations": [{"id": 1, "image_id": 1, "category_id": 1,
        ...                        "bbox": [10, 10, 50, 50], "area": 2500, "iscrowd": 0}]}
        >>> dt = [{"image_id": 1, "category_id": 1, "bbox": [10, 10, 50, 50], "score": 0.9}]
        >>> round(evaluate_coco(gt, dt)["map50_95"], 6)
        1.0
    """
    if iou_type != "bbox":
        raise ValueError(f"iou_type {iou_type!r} is not supported; only 'bbox' is")
    return evaluate_arrays(coco_to_arrays(gt, dt), max_dets=max_dets)
