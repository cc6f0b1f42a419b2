"""Detection metrics for the validator: COCO mAP (pycocotools-exact) and Ultralytics-style P/R/F1.

:class:`DetectionMetrics` accumulates per-image predictions and labels and reports both families
(pycocotools ``COCOeval`` and Ultralytics 8.4 ``ultralytics/utils/metrics.py``; see
``docs/reference.md``, "Metrics"):

- COCO (``map50_95``, ``map50``, ... and ``per_class``) from :mod:`fruitnet.evaluation.coco_eval`,
  so the numbers equal pycocotools on the same boxes (areas from the boxes, no crowd). COCO keeps
  the ``max_dets`` (default 100) best detections per image *and class*; the validator may keep 300
  per image after NMS, which the Ultralytics numbers use in full.
- Ultralytics 8.4 (``ul_*``): detections matched greedily in descending confidence to the best
  unclaimed same-class label (first on ties), AP by ``np.interp`` of the precision envelope at 101
  recall points and trapezoid integration, and P, R, F1 at the confidence that maximises the
  smoothed mean F1. Scores are sorted stably (Ultralytics: unstable), so ties are reproducible.
- Masks (when :meth:`DetectionMetrics.update` is given them): ``mask_map50``, ``mask_map50_95``
  and per class ``mask_map50``, ``mask_map50_95``, COCO ``segm`` as pycocotools at the masks'
  (original) resolution, areas from the masks. Only RLEs are kept between updates.
- A confusion matrix ``[nc + 1, nc + 1]`` indexed ``[predicted, true]``, the last row/column being
  background: class-agnostic greedy matching of detections with conf > 0.25 at IoU > 0.45.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fruitnet.evaluation.coco_eval import CocoArrays, evaluate_arrays
from fruitnet.evaluation.mask_iou import image_rles, rle_areas
from fruitnet.evaluation.matching import candidate_rows, key_pairs

UL_IOU_THRESHOLDS = np.linspace(0.5, 0.95, 10)
_AP_POINTS = np.linspace(0.0, 1.0, 101)


def box_iou_pairs(a: np.ndarray, b: np.ndarray, eps: float = 1e-7) -> np.ndarray:
    """IoU of paired ``x1, y1, x2, y2`` boxes ``a[i]``, ``b[i]`` (Ultralytics' ``box_iou`` eps)."""
    w = (np.minimum(a[:, 2], b[:, 2]) - np.maximum(a[:, 0], b[:, 0])).clip(0)
    h = (np.minimum(a[:, 3], b[:, 3]) - np.maximum(a[:, 1], b[:, 1])).clip(0)
    inter = w * h
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    return inter / (area_a + area_b - inter + eps)


def compute_ap(recall: np.ndarray, precision: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Ultralytics AP of one PR curve: 101-point interpolated envelope, trapezoid rule.

    Args:
        recall: Cumulative recall of the detections in descending confidence.
        precision: Cumulative precision, same length.

    Returns:
        AP, the precision envelope and the recall with its sentinels.

    Example:
        >>> round(compute_ap(np.array([0.5, 1.0]), np.array([1.0, 1.0]))[0], 3)
        0.995
    """
    last = recall[-1] if len(recall) else 1.0
    mrec = np.concatenate(([0.0], recall, [last, 1.0]))
    mpre = np.concatenate(([1.0], precision, [0.0, 0.0]))
    mpre = np.maximum.accumulate(mpre[::-1])[::-1]
    return float(np.trapezoid(np.interp(_AP_POINTS, mrec, mpre), _AP_POINTS)), mpre, mrec


def smooth(y: np.ndarray, fraction: float = 0.1) -> np.ndarray:
    """Box filter over ``fraction`` of the length, edges padded with the end values."""
    n = round(len(y) * fraction * 2) // 2 + 1
    padded = np.concatenate((np.full(n // 2, y[0]), y, np.full(n // 2, y[-1])))
    return np.convolve(padded, np.ones(n) / n, mode="valid")


def ap_per_class(
    tp: np.ndarray, conf: np.ndarray, pred_cls: np.ndarray, target_cls: np.ndarray,
    eps: float = 1e-16,
) -> dict[str, np.ndarray]:  # fmt: skip
    """Ultralytics-style AP per class, and P, R, F1 at the confidence maximising the mean F1.

    Args:
        tp: ``[N, T]`` bool, detection correct at each IoU threshold.
        conf: ``[N]`` confidences.
        pred_cls: ``[N]`` predicted classes.
        target_cls: ``[M]`` classes of all labels; only classes with labels are reported.

    Returns:
        ``classes [C]``, ``n_labels [C]``, ``ap [C, T]``, ``p, r, f1 [C]`` at the best confidence
        ``conf``, and curves over ``px`` (1000 points): ``p_curve, r_curve, f1_curve [C, 1000]``
        against confidence and ``pr_curve [C, 1000]`` (precision against recall ``px``, first
        threshold).
    """
    order = np.argsort(-conf, kind="stable")
    tp, conf, pred_cls = tp[order].astype(np.float64), conf[order], pred_cls[order]
    classes, n_labels = np.unique(target_cls, return_counts=True)
    px = np.linspace(0, 1, 1000)
    n_c, n_t = len(classes), tp.shape[1]
    ap, p_curve, r_curve, pr_curve = (np.zeros((n_c, n)) for n in (n_t, 1000, 1000, 1000))
    for ci, c in enumerate(classes):
        sel = pred_cls == c
        if not sel.any():
            continue
        tpc = tp[sel].cumsum(0)
        fpc = (1 - tp[sel]).cumsum(0)
        recall = tpc / (n_labels[ci] + eps)
        precision = tpc / (tpc + fpc)
        r_curve[ci] = np.interp(-px, -conf[sel], recall[:, 0], left=0)
        p_curve[ci] = np.interp(-px, -conf[sel], precision[:, 0], left=1)
        for t in range(n_t):
            ap[ci, t], mpre, mrec = compute_ap(recall[:, t], precision[:, t])
            if t == 0:
                pr_curve[ci] = np.interp(px, mrec, mpre)
    f1_curve = 2 * p_curve * r_curve / (p_curve + r_curve + eps)
    i = int(smooth(f1_curve.mean(0)).argmax()) if n_c else 0
    return {
        "classes": classes, "n_labels": n_labels, "ap": ap, "conf": px[i],
        "p": p_curve[:, i], "r": r_curve[:, i], "f1": f1_curve[:, i],
        "px": px, "p_curve": p_curve, "r_curve": r_curve, "f1_curve": f1_curve,
        "pr_curve": pr_curve,
    }  # fmt: skip


def match_by_confidence(
    rank: np.ndarray, pair_d: np.ndarray, pair_g: np.ndarray, iou: np.ndarray, n_det: int,
    n_gt: int, thresholds: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """Ultralytics 8.4 matching: each detection, in rank (confidence) order within its image,
    claims its best unclaimed label at each threshold; vectorised over images per rank.

    Args:
        rank: ``[n_det]`` confidence rank of each detection within its image.
        pair_d, pair_g, iou: Candidate (detection, label) pairs, labels in image order, and IoUs.
        n_det, n_gt: Numbers of detections and labels.
        thresholds: ``[T]`` IoU thresholds.

    Returns:
        ``[n_det, T]`` bool, detection correct at each threshold.
    """
    correct = np.zeros((n_det, len(thresholds)), dtype=bool)
    keep = iou >= thresholds.min()
    pair_d, pair_g, iou = pair_d[keep], pair_g[keep], iou[keep]
    if not len(pair_d):
        return correct
    # padding reads label row n_gt (never claimed); row n_gt + 1 is a bin for misses
    rows, _, cand_g, cand_iou, _ = candidate_rows(pair_d, pair_g, iou, rank, n_gt)
    claimed = np.zeros((n_gt + 2, len(thresholds)), dtype=bool)
    t_idx = np.arange(len(thresholds))
    bounds = np.flatnonzero(np.diff(rank[rows], prepend=-1, append=-1))
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        g = cand_g[lo:hi]
        avail = np.where(claimed[g], 0.0, cand_iou[lo:hi, :, None])  # [n, C, T]
        best = avail.argmax(axis=1)  # first best, as np.argmax in Ultralytics
        ok = np.take_along_axis(avail, best[:, None], 1)[:, 0] >= thresholds
        correct[rows[lo:hi]] = ok
        claimed[np.where(ok, np.take_along_axis(g, best, 1), n_gt + 1), t_idx] = True
    return correct


def confusion_update(
    matrix: np.ndarray, boxes: np.ndarray, scores: np.ndarray, classes: np.ndarray,
    gt_boxes: np.ndarray, gt_classes: np.ndarray, conf: float = 0.25, iou_thres: float = 0.45,
) -> None:  # fmt: skip
    """Add one image to an ``[nc + 1, nc + 1]`` ``[predicted, true]`` confusion matrix in place.

    Detections with ``score > conf``, in descending score, each claim the best unclaimed label
    (any class) with IoU > ``iou_thres``; unmatched detections count as background truth
    (last column), unmatched labels as background prediction (last row).
    """
    nc = matrix.shape[0] - 1
    keep = scores > conf
    boxes, classes = boxes[keep], classes[keep]
    gt_match = np.full(len(gt_classes), -1)
    if len(boxes) and len(gt_boxes):
        ii, jj = np.meshgrid(np.arange(len(gt_boxes)), np.arange(len(boxes)), indexing="ij")
        iou = box_iou_pairs(gt_boxes[ii.ravel()], boxes[jj.ravel()]).reshape(ii.shape)
        cands = np.flatnonzero((iou > iou_thres).any(0))
        for d in cands[np.argsort(-scores[keep][cands], kind="stable")]:
            g = iou[:, d].argmax()
            if iou[g, d] > iou_thres:
                gt_match[g] = d
                iou[g] = 0
    hit = gt_match >= 0
    np.add.at(matrix, (classes[gt_match[hit]], gt_classes[hit]), 1)
    np.add.at(matrix, (nc, gt_classes[~hit]), 1)
    unmatched = np.ones(len(boxes), dtype=bool)
    unmatched[gt_match[hit]] = False
    np.add.at(matrix, (classes[unmatched], nc), 1)


def _mean(v: np.ndarray) -> float:
    return float(v.mean()) if v.size else 0.0


def _as_numpy(x: Any, dtype: type, shape: tuple[int, ...]) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=dtype).reshape(shape)


class DetectionMetrics:
    """Accumulates per-image predictions and labels; :meth:`compute` reports every metric.

    Args:
        names: Class id → name; predictions and labels must use these ids.
        iou_thresholds: IoU thresholds of the Ultralytics metrics (COCO always uses 0.50:0.05:0.95).
        max_dets: Detections per image and class kept by the COCO metrics (COCO: 100).
        conf_matrix: Confidence above which detections enter the confusion matrix.
        iou_matrix: IoU above which a detection matches a label in the confusion matrix.

    Example:
        >>> m = DetectionMetrics({0: "apple"})
        >>> m.update([[10, 10, 50, 50]], [0.9], [0], [[10, 10, 50, 50]], [0])
        >>> r = m.compute()
        >>> round(r["map50_95"], 6), round(r["ul_map50"], 3), r["confusion_matrix"].tolist()
        (1.0, 0.995, [[1, 0], [0, 0]])
    """

    def __init__(
        self,
        names: dict[int, str],
        iou_thresholds: np.ndarray | None = None,
        max_dets: int = 100,
        conf_matrix: float = 0.25,
        iou_matrix: float = 0.45,
    ) -> None:
        self.names = {int(k): str(v) for k, v in names.items()}
        self.class_ids = np.array(sorted(self.names), dtype=np.int64)
        thr = UL_IOU_THRESHOLDS if iou_thresholds is None else iou_thresholds
        self.iou_thresholds = np.asarray(thr, dtype=np.float64).reshape(-1)
        self.max_dets = max_dets
        self.conf_matrix, self.iou_matrix = conf_matrix, iou_matrix
        self.reset()

    def reset(self) -> None:
        """Forget every image."""
        self._preds: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._gts: list[tuple[np.ndarray, np.ndarray]] = []
        self._pred_rles: list[dict] = []  # in score order, as the stored predictions
        self._gt_rles: list[dict] = []
        self._with_masks: bool | None = None
        self.image_ids: list[Any] = []
        self._seen: set = set()
        nc = len(self.class_ids)
        self.confusion_matrix = np.zeros((nc + 1, nc + 1), dtype=np.int64)

    def _index(self, classes: np.ndarray, what: str) -> np.ndarray:
        idx = np.searchsorted(self.class_ids, classes)
        idx = np.minimum(idx, max(len(self.class_ids) - 1, 0))
        bad = (self.class_ids[idx] != classes) if len(self.class_ids) else classes == classes
        if bad.any():
            known = self.class_ids.tolist()
            raise ValueError(f"{what} class {int(classes[bad][0])} is not in names (ids {known})")
        return idx

    def update(
        self, pred_boxes: Any, pred_scores: Any, pred_classes: Any, gt_boxes: Any,
        gt_classes: Any, image_id: Any = None, pred_masks: Any = None, gt_masks: Any = None,
    ) -> None:  # fmt: skip
        """Add one image.

        Args:
            pred_boxes: ``[n, 4]`` ``x1, y1, x2, y2`` (numpy, torch or lists).
            pred_scores: ``[n]`` confidences.
            pred_classes: ``[n]`` class ids (keys of ``names``).
            gt_boxes: ``[m, 4]`` ``x1, y1, x2, y2``.
            gt_classes: ``[m]`` class ids.
            image_id: Optional id, kept in :attr:`image_ids` (default: running index).
            pred_masks: ``[n, h, w]`` bool masks of the predictions at the original resolution,
                or their COCO RLEs; give them (and ``gt_masks``) for every image or for none.
                ``None`` stands for no masks on an image without predictions.
            gt_masks: ``[m, h, w]`` bool masks (or RLEs) of the labels, same resolution.

        Raises:
            ValueError: Mismatched lengths, a class not in ``names``, a repeated ``image_id``,
                masks given for some images only or of differing sizes.
        """
        boxes = _as_numpy(pred_boxes, np.float64, (-1, 4))
        scores = _as_numpy(pred_scores, np.float64, (-1,))
        classes = _as_numpy(pred_classes, np.int64, (-1,))
        g_boxes = _as_numpy(gt_boxes, np.float64, (-1, 4))
        g_classes = _as_numpy(gt_classes, np.int64, (-1,))
        if not len(boxes) == len(scores) == len(classes) or len(g_boxes) != len(g_classes):
            raise ValueError(
                f"update: {len(boxes)} boxes, {len(scores)} scores, {len(classes)} classes; "
                f"{len(g_boxes)} gt boxes, {len(g_classes)} gt classes: lengths must agree"
            )
        image_id = len(self.image_ids) if image_id is None else image_id
        if image_id in self._seen:
            raise ValueError(f"update: image_id {image_id!r} was already added")
        order = np.argsort(-scores, kind="stable")
        boxes, scores, classes = boxes[order], scores[order], self._index(classes[order], "pred")
        g_classes = self._index(g_classes, "gt")
        rles = self._mask_rles(pred_masks, gt_masks, len(boxes), len(g_boxes))
        confusion_update(
            self.confusion_matrix, boxes, scores, classes, g_boxes, g_classes,
            self.conf_matrix, self.iou_matrix,
        )  # fmt: skip
        self._preds.append((boxes, scores, classes))
        self._gts.append((g_boxes, g_classes))
        if rles is not None:
            self._pred_rles.extend(rles[0][i] for i in order)
            self._gt_rles.extend(rles[1])
        self.image_ids.append(image_id)
        self._seen.add(image_id)

    def _mask_rles(
        self, pred_masks: Any, gt_masks: Any, n_pred: int, n_gt: int
    ) -> tuple[list[dict], list[dict]] | None:
        """One image's mask RLEs, or None when it has none (allowed only without instances, or
        when no image has masks)."""
        if pred_masks is None and gt_masks is None:
            if n_pred or n_gt:
                if self._with_masks:
                    raise ValueError("update: no masks given, but earlier images had masks")
                self._with_masks = False
            return None
        if self._with_masks is False:
            raise ValueError("update: masks given, but earlier images were added without masks")
        rles = image_rles(pred_masks, gt_masks, n_pred, n_gt)
        self._with_masks = True
        return rles

    def _stacked(self) -> dict[str, np.ndarray]:
        """All images concatenated: ``x1, y1, x2, y2`` boxes, class indices, image indices."""
        n_d = [len(p[0]) for p in self._preds]
        n_g = [len(g[0]) for g in self._gts]
        empty = ((np.zeros((0, 4)), np.zeros(0), np.zeros(0, np.int64)),)
        d_box, d_score, d_cls = (np.concatenate(c) for c in zip(*(self._preds or empty)))
        g_box, g_cls = (np.concatenate(c) for c in zip(*(self._gts or [e[::2] for e in empty])))
        return {
            "d_box": d_box, "d_score": d_score, "d_cls": d_cls,
            "d_img": np.repeat(np.arange(len(n_d)), n_d),
            "d_rank": np.concatenate([np.arange(n) for n in n_d] or [np.zeros(0, np.int64)]),
            "g_box": g_box, "g_cls": g_cls, "g_img": np.repeat(np.arange(len(n_g)), n_g),
        }  # fmt: skip

    def coco_arrays(self) -> CocoArrays:
        """The accumulated images as :class:`CocoArrays` (``x, y, w, h`` boxes, areas ``w * h``)."""
        st = self._stacked()
        d_box, g_box = st["d_box"].copy(), st["g_box"].copy()
        d_box[:, 2:] -= d_box[:, :2]
        g_box[:, 2:] -= g_box[:, :2]
        return CocoArrays(
            n_images=len(self.image_ids),
            cat_ids=self.class_ids,
            cat_names=[self.names[int(c)] for c in self.class_ids],
            gt_image=st["g_img"],
            gt_cat=st["g_cls"],
            gt_box=g_box,
            gt_area=g_box[:, 2] * g_box[:, 3],
            gt_crowd=np.zeros(len(g_box), dtype=bool),
            gt_id=np.arange(1, len(g_box) + 1),
            dt_image=st["d_img"],
            dt_cat=st["d_cls"],
            dt_box=d_box,
            dt_score=st["d_score"],
        )

    def mask_arrays(self) -> CocoArrays | None:
        """The accumulated images as :class:`CocoArrays` for ``segm`` (RLEs, mask areas), or None
        when no masks were given."""
        if not self._with_masks:
            return None
        data = self.coco_arrays()
        data.gt_rle, data.dt_rle = self._gt_rles, self._pred_rles
        data.gt_area, data.dt_area = rle_areas(self._gt_rles), rle_areas(self._pred_rles)
        return data

    def compute(self) -> dict[str, Any]:
        """COCO and Ultralytics metrics, curves and the confusion matrix of all added images.

        Returns:
            The COCO stats of :func:`~fruitnet.evaluation.coco_eval.evaluate_arrays` (``map50_95``,
            ``map50``, ... ``per_class``, with ``ul_*`` per-class entries added for classes with
            labels); ``ul_precision``, ``ul_recall``, ``ul_f1``, ``ul_map50``, ``ul_map50_95`` and
            ``ul_conf`` (the confidence of max mean F1); ``ul_ap [C, T]``, ``curve_classes [C]``,
            ``px``, ``p_curve``, ``r_curve``, ``f1_curve``, ``pr_curve`` for the plots; and
            ``confusion_matrix`` with ``confusion_names`` (its rows; background last). With masks,
            also ``mask_map50``, ``mask_map50_95`` and the same per class (COCO segm).
        """
        out = evaluate_arrays(self.coco_arrays(), max_dets=self.max_dets)
        st, n_c = self._stacked(), len(self.class_ids)
        pair_d, pair_g = key_pairs(st["d_img"] * n_c + st["d_cls"], st["g_img"] * n_c + st["g_cls"])
        iou = box_iou_pairs(st["d_box"][pair_d], st["g_box"][pair_g])
        correct = match_by_confidence(
            st["d_rank"], pair_d, pair_g, iou, len(st["d_cls"]), len(st["g_cls"]),
            self.iou_thresholds,
        )  # fmt: skip
        ul = ap_per_class(correct, st["d_score"], st["d_cls"], st["g_cls"])
        out.update(
            ul_precision=_mean(ul["p"]), ul_recall=_mean(ul["r"]), ul_f1=_mean(ul["f1"]),
            ul_map50=_mean(ul["ap"][:, 0]), ul_map50_95=_mean(ul["ap"]), ul_conf=float(ul["conf"]),
            ul_ap=ul["ap"], curve_classes=self.class_ids[ul["classes"]],
            confusion_matrix=self.confusion_matrix.copy(),
            confusion_names=[self.names[int(c)] for c in self.class_ids] + ["background"],
            **{k: ul[k] for k in ("px", "p_curve", "r_curve", "f1_curve", "pr_curve")},
        )  # fmt: skip
        for i, k in enumerate(ul["classes"]):
            out["per_class"][int(self.class_ids[k])].update(
                ul_precision=float(ul["p"][i]), ul_recall=float(ul["r"][i]),
                ul_f1=float(ul["f1"][i]), ul_ap50=float(ul["ap"][i, 0]),
                ul_ap50_95=float(ul["ap"][i].mean()),
            )  # fmt: skip
        masks = self.mask_arrays()
        if masks is not None:
            seg = evaluate_arrays(masks, max_dets=self.max_dets)
            out.update(mask_map50=seg["map50"], mask_map50_95=seg["map50_95"])
            for c, row in seg["per_class"].items():
                out["per_class"][c].update(mask_map50=row["map50"], mask_map50_95=row["map50_95"])
        return out
