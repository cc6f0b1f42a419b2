"""COCO bbox and segm mAP, vectorised, agreeing with pycocotools' ``COCOeval`` to float precision.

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
thresholds. For ``segm`` the IoUs are pycocotools' mask IoUs of the RLEs (C, one call per group
with detections and GT, see :mod:`fruitnet.evaluation.mask_iou`) and everything else is shared;
reading the inputs is :mod:`fruitnet.evaluation.coco_inputs`.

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

import os
from typing import Any

import numpy as np

from fruitnet.evaluation.coco_inputs import CocoArrays, coco_to_arrays
from fruitnet.evaluation.mask_iou import group_pair_iou
from fruitnet.evaluation.matching import candidate_rows, key_pairs

__all__ = [
    "AREA_RANGES", "IOU_THRESHOLDS", "RECALL_THRESHOLDS", "STAT_NAMES", "CocoArrays",
    "coco_to_arrays", "evaluate_arrays", "evaluate_coco",
]  # fmt: skip
IOU_THRESHOLDS = np.linspace(0.5, 0.95, 10)
RECALL_THRESHOLDS = np.linspace(0.0, 1.0, 101)
AREA_RANGES = np.array([[0, 1e5**2], [0, 32**2], [32**2, 96**2], [96**2, 1e5**2]], dtype=np.float64)
STAT_NAMES = (
    "map50_95", "map50", "map75", "map_small", "map_medium", "map_large",
    "ar1", "ar10", "ar100", "ar_small", "ar_medium", "ar_large",
)  # fmt: skip
IOU_TYPES = ("bbox", "segm")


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
    key_d = data.dt_cat * n_img + data.dt_image
    pair_d, pair_g = key_pairs(key_d[det], data.gt_cat * n_img + data.gt_image)
    if data.gt_rle is None:
        iou = _pair_iou(data.dt_box[det[pair_d]], data.gt_box[pair_g], data.gt_crowd[pair_g])
    else:
        iou = group_pair_iou(data.dt_rle, data.gt_rle, data.gt_crowd, key_d, det[pair_d], pair_g)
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
    box_area = data.dt_box[:, 2] * data.dt_box[:, 3]
    area = (box_area if data.dt_area is None else data.dt_area)[det]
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
    """COCO evaluation of :class:`CocoArrays` (the engine behind :func:`evaluate_coco`): mask
    IoU when the arrays carry RLEs (``gt_rle``), else box IoU.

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
        dt: Results ``[{"image_id", "category_id", "bbox": [x, y, w, h], "score"}]`` or a path;
            for ``"segm"``, each with a ``segmentation`` RLE (``bbox`` optional).
        iou_type: ``"bbox"`` or ``"segm"`` (masks at the original resolution; GT
            ``segmentation`` as polygons or RLE; see :mod:`fruitnet.evaluation.coco_inputs`).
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
    if iou_type not in IOU_TYPES:
        raise ValueError(f"iou_type {iou_type!r} is not supported; use 'bbox' or 'segm'")
    return evaluate_arrays(coco_to_arrays(gt, dt, iou_type=iou_type), max_dets=max_dets)
