"""fruitnet.evaluation.metrics: hand-checked AP, P/R/F1, matching, confusion matrix, COCO parity."""

from __future__ import annotations

import contextlib
import io

import cv2
import numpy as np
import pytest
import torch
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from fruitnet.evaluation.coco_eval import STAT_NAMES
from fruitnet.evaluation.metrics import DetectionMetrics, compute_ap, match_by_confidence
from fruitnet.ops import masks_to_rle
from fruitnet.plots.metrics import plot_metrics

GT_AB = np.array([[0, 0, 10, 10], [20, 0, 30, 10]], dtype=np.float64)  # two 10x10 labels


def test_compute_ap_hand_values():
    # Perfect: the envelope is 1 up to recall 1, where the sentinel drops it -> 1 - 0.01 / 2.
    assert compute_ap(np.array([0.5, 1.0]), np.array([1.0, 1.0]))[0] == pytest.approx(0.995)
    # Recall stops at 0.5 with precision 1: 50 points at 1, the trapezoid to 0 at 0.5.
    ap = compute_ap(np.array([0.5, 0.5, 0.5]), np.array([1.0, 0.5, 1 / 3]))[0]
    assert ap == pytest.approx(0.495)
    assert compute_ap(np.zeros(3), np.zeros(3))[0] == 0.0


def test_two_gt_three_detections_hand_checked():
    """d1 on A (IoU 7/8, 0.9), d2 on B (IoU 5/8, 0.8), d3 on nothing (0.7)."""
    m = DetectionMetrics({0: "apple"})
    dets = [[0, 0, 10, 8.75], [20, 0, 30, 6.25], [50, 50, 60, 60]]
    m.update(dets, [0.9, 0.8, 0.7], [0, 0, 0], GT_AB, [0, 0])
    r = m.compute()
    # COCO: IoU <= 0.6 -> AP 1, 0.65..0.85 -> 51/101 (recall 0.5 reached at precision 1), else 0.
    assert r["map50_95"] == pytest.approx((3 + 5 * 51 / 101) / 10)
    assert r["map50"] == pytest.approx(1.0)
    assert r["per_class"][0]["n_gt"] == 2
    # Ultralytics: 0.995 where both match, 0.495 where only d1 does, 0 above 0.85.
    np.testing.assert_allclose(r["ul_ap"][0], [0.995] * 3 + [0.495] * 5 + [0.0] * 2, atol=1e-12)
    assert r["ul_map50"] == pytest.approx(0.995)
    assert r["ul_map50_95"] == pytest.approx(0.546)
    assert r["per_class"][0]["ul_ap50_95"] == pytest.approx(0.546)


def test_precision_recall_f1_at_best_confidence():
    """A false positive above two exact hits: below conf 0.8, P = 2/3, R = 1, F1 = 0.8 (max)."""
    m = DetectionMetrics({0: "apple"})
    m.update([[50, 50, 60, 60], *GT_AB], [0.95, 0.9, 0.8], [0, 0, 0], GT_AB, [0, 0])
    r = m.compute()
    assert r["ul_precision"] == pytest.approx(2 / 3)
    assert r["ul_recall"] == pytest.approx(1.0)
    assert r["ul_f1"] == pytest.approx(0.8)
    assert r["ul_conf"] < 0.8
    assert r["ul_map50"] == pytest.approx(0.995 * 2 / 3)  # envelope 2/3 up to recall 1
    assert r["map50_95"] == pytest.approx(2 / 3)  # COCO: monotone precision 2/3 everywhere
    assert r["p_curve"].shape == r["r_curve"].shape == r["f1_curve"].shape == (1, 1000)
    assert r["pr_curve"].shape == (1, 1000) and r["curve_classes"].tolist() == [0]


def test_match_by_confidence_differs_from_iou_greedy():
    """One label; d1 (conf 0.9, IoU 0.64) claims it first up to 0.6, d2 (IoU 0.92) above."""
    thr = np.linspace(0.5, 0.95, 10)
    correct = match_by_confidence(
        rank=np.array([0, 1]), pair_d=np.array([0, 1]), pair_g=np.array([0, 0]),
        iou=np.array([0.64, 0.92]), n_det=2, n_gt=1, thresholds=thr,
    )  # fmt: skip
    assert correct[0].tolist() == [True] * 3 + [False] * 7
    assert correct[1].tolist() == [False] * 3 + [True] * 6 + [False]


def test_confusion_matrix_hand_checked():
    m = DetectionMetrics({0: "apple", 1: "pear"})
    boxes = [GT_AB[0], GT_AB[1], [50, 50, 60, 60], GT_AB[0]]
    m.update(boxes, [0.9, 0.8, 0.7, 0.1], [0, 0, 1, 1], GT_AB, [0, 1])
    m.update(np.zeros((0, 4)), [], [], [[0, 0, 5, 5]], [0])  # a missed apple
    m.update([[0, 0, 5, 5]], [0.6], [1], np.zeros((0, 4)), [])  # a pear on background
    r = m.compute()
    # rows: predicted apple, pear, background; columns: true apple, pear, background.
    assert r["confusion_matrix"].tolist() == [[1, 1, 0], [0, 0, 2], [1, 0, 0]]
    assert r["confusion_names"] == ["apple", "pear", "background"]


def _random_images(seed: int, n: int = 30, nc: int = 3):
    rng = np.random.default_rng(seed)
    for k in range(n):
        n_gt = 0 if k % 9 == 4 else int(rng.integers(0, 9))
        xy = rng.uniform(0, 500, (n_gt, 2))
        gt = np.concatenate([xy, xy + rng.uniform(6, 150, (n_gt, 2))], 1)
        gt_cls = rng.integers(0, nc - 1, n_gt)  # the last class has no labels
        n_d = 0 if k % 9 == 6 else int(rng.integers(0, 40))
        if n_gt:
            src = rng.integers(0, n_gt, n_d)
            dets = gt[src] + rng.normal(0, 4, (n_d, 4))
            cls = np.where(rng.random(n_d) < 0.8, gt_cls[src], rng.integers(0, nc, n_d))
        else:
            xy = rng.uniform(0, 500, (n_d, 2))
            dets = np.concatenate([xy, xy + rng.uniform(6, 150, (n_d, 2))], 1)
            cls = rng.integers(0, nc, n_d)
        yield dets, rng.random(n_d).round(2), cls, gt, gt_cls


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_coco_numbers_equal_pycocotools(seed):
    m = DetectionMetrics({0: "apple", 1: "pear", 2: "leaf"})
    images, anns, results = [], [], []
    for i, (dets, scores, cls, gt, gt_cls) in enumerate(_random_images(seed)):
        m.update(dets, scores, cls, gt, gt_cls, image_id=i + 1)
        images.append({"id": i + 1})
        for box, c in zip(gt, gt_cls):
            wh = box[2:] - box[:2]
            anns.append(
                {
                    "id": len(anns) + 1,
                    "image_id": i + 1,
                    "category_id": int(c),
                    "bbox": [*box[:2], *wh],
                    "area": float(wh[0] * wh[1]),
                    "iscrowd": 0,
                }
            )
        for box, s, c in zip(dets, scores, cls):
            results.append(
                {
                    "image_id": i + 1,
                    "category_id": int(c),
                    "bbox": [*box[:2], *(box[2:] - box[:2])],
                    "score": float(s),
                }
            )
    cats = [{"id": c, "name": n} for c, n in enumerate(("apple", "pear", "leaf"))]  # fmt: skip
    with contextlib.redirect_stdout(io.StringIO()):
        coco_gt = COCO()
        coco_gt.dataset = {"images": images, "annotations": anns, "categories": cats}
        coco_gt.createIndex()
        ev = COCOeval(coco_gt, coco_gt.loadRes(results), "bbox")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    r = m.compute()
    np.testing.assert_allclose([r[k] for k in STAT_NAMES], ev.stats, atol=1e-4)
    assert r["per_class"][2]["map50_95"] == -1 and "ul_ap50" not in r["per_class"][2]
    assert 0 < r["ul_map50_95"] < r["ul_map50"] <= 1
    assert r["curve_classes"].tolist() == [0, 1]


def test_torch_inputs_and_input_errors():
    a, b = DetectionMetrics({1: "apple"}), DetectionMetrics({1: "apple"})
    dets, scores = [[0, 0, 10, 9], [20, 0, 30, 10]], [0.9, 0.3]
    a.update(dets, scores, [1, 1], GT_AB, [1, 1])
    b.update(torch.tensor(dets), torch.tensor(scores), torch.tensor([1, 1]), torch.tensor(GT_AB),
             torch.tensor([1, 1]))  # fmt: skip
    assert a.compute()["map50_95"] == b.compute()["map50_95"] > 0
    with pytest.raises(ValueError, match="pred class 3 is not in names"):
        a.update(dets, scores, [1, 3], GT_AB, [1, 1])
    with pytest.raises(ValueError, match="lengths must agree"):
        a.update(dets, [0.9], [1, 1], GT_AB, [1, 1])
    a.update([], [], [], [], [], image_id="img7")
    with pytest.raises(ValueError, match="image_id 'img7' was already added"):
        a.update([], [], [], [], [], image_id="img7")


def test_empty_metrics():
    r = DetectionMetrics({0: "apple"}).compute()
    assert r["map50_95"] == -1 and r["ul_map50_95"] == 0.0 and r["n_images"] == 0


def test_plots_written(tmp_path):
    m = DetectionMetrics({0: "apple", 1: "pear", 2: "leaf"})
    for dets, scores, cls, gt, gt_cls in _random_images(3, n=8):
        m.update(dets, scores, cls, gt, gt_cls)
    paths = plot_metrics(m.compute(), tmp_path / "plots")
    names = sorted(p.name for p in paths)
    assert names == sorted(["PR_curve.png", "F1_curve.png", "P_curve.png", "R_curve.png",
                            "confusion_matrix.png", "confusion_matrix_normalized.png"])  # fmt: skip
    for p in paths:
        data = p.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000


@pytest.mark.slow
def test_ultralytics_parity_without_ties():
    """Against the installed ultralytics (8.4 matching, ap_per_class, ConfusionMatrix)."""
    metrics = pytest.importorskip("ultralytics.utils.metrics")
    validator = pytest.importorskip("ultralytics.engine.validator")

    class _V:
        iouv = torch.linspace(0.5, 0.95, 10)

    names = {0: "apple", 1: "pear", 2: "leaf"}
    m, cm = DetectionMetrics(names), metrics.ConfusionMatrix(names=names)
    stats = []
    for dets, _, cls, gt, gt_cls in _random_images(4):
        scores = np.random.default_rng(len(stats)).random(len(dets))  # no ties
        m.update(dets, scores, cls, gt, gt_cls)
        order = np.argsort(-scores)
        d, s, c = (torch.tensor(v[order]) for v in (dets, scores, cls))
        g, gc = torch.tensor(gt), torch.tensor(gt_cls)
        iou = metrics.box_iou(g, d)
        correct = validator.BaseValidator.match_predictions(_V(), c, gc, iou).numpy()
        stats.append((correct, s.numpy(), c.numpy(), gt_cls))
        cm.process_batch({"bboxes": d, "conf": s, "cls": c}, {"bboxes": g, "cls": gc})
    tp, conf, pred_cls, target_cls = (np.concatenate(v) for v in zip(*stats))
    _, _, p, rec, f1, ap = metrics.ap_per_class(tp, conf, pred_cls, target_cls)[:6]
    r = m.compute()
    assert r["ul_precision"] == pytest.approx(p.mean(), abs=1e-6)
    assert r["ul_recall"] == pytest.approx(rec.mean(), abs=1e-6)
    assert r["ul_f1"] == pytest.approx(f1.mean(), abs=1e-6)
    assert r["ul_map50_95"] == pytest.approx(ap.mean(), abs=1e-6)
    np.testing.assert_array_equal(r["confusion_matrix"], cm.matrix)


def _masked_images(seed: int, n: int = 10, shape=(120, 160)):
    """Random images whose instances are ellipses filling their boxes (GT and predictions)."""
    h, w = shape
    for dets, scores, cls, gt, gt_cls in _random_images(seed, n=n):
        scale = np.array([w, h, w, h]) / 650
        dets, gt = dets * scale, gt * scale

        def ellipses(boxes):
            out = np.zeros((len(boxes), h, w), np.uint8)
            for m, (x1, y1, x2, y2) in zip(out, boxes):
                centre = (int((x1 + x2) / 2), int((y1 + y2) / 2))
                axes = (max(int((x2 - x1) / 2), 1), max(int((y2 - y1) / 2), 1))
                cv2.ellipse(m, centre, axes, 0, 0, 360, 1, -1)
            return out.astype(bool)

        yield dets, scores, cls, gt, gt_cls, ellipses(dets), ellipses(gt)


@pytest.mark.parametrize("seed", [0, 1])
def test_mask_map_equals_pycocotools_segm(seed):
    names = {0: "apple", 1: "pear", 2: "leaf"}
    m, m_rle, box_only = DetectionMetrics(names), DetectionMetrics(names), DetectionMetrics(names)
    images, anns, results = [], [], []
    for i, (dets, scores, cls, gt, gt_cls, d_m, g_m) in enumerate(_masked_images(seed)):
        m.update(dets, scores, cls, gt, gt_cls, pred_masks=d_m, gt_masks=g_m)
        m_rle.update(dets, scores, cls, gt, gt_cls, pred_masks=masks_to_rle(d_m),
                     gt_masks=torch.from_numpy(g_m))  # fmt: skip
        box_only.update(dets, scores, cls, gt, gt_cls)
        images.append({"id": i, "height": 120, "width": 160})
        for c, rle in zip(gt_cls, masks_to_rle(g_m)):
            anns.append(
                {
                    "id": len(anns) + 1,
                    "image_id": i,
                    "category_id": int(c),
                    "segmentation": rle,
                    "area": float(mask_utils_area(rle)),
                    "iscrowd": 0,
                }
            )
        for s, c, rle in zip(scores, cls, masks_to_rle(d_m)):
            results.append({"image_id": i, "category_id": int(c), "segmentation": rle,
                            "score": float(s)})  # fmt: skip
    with contextlib.redirect_stdout(io.StringIO()):
        coco_gt = COCO()
        coco_gt.dataset = {
            "images": images,
            "annotations": anns,
            "categories": [{"id": c, "name": n} for c, n in names.items()],
        }
        coco_gt.createIndex()
        ev = COCOeval(coco_gt, coco_gt.loadRes(results), "segm")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    r, r_rle, r_box = m.compute(), m_rle.compute(), box_only.compute()
    assert r["mask_map50_95"] == pytest.approx(ev.stats[0], abs=1e-4)
    assert r["mask_map50"] == pytest.approx(ev.stats[1], abs=1e-4)
    assert 0 < r["mask_map50_95"] < r["mask_map50"] and r["mask_map50_95"] != r["map50_95"]
    precision = ev.eval["precision"][:, :, :, 0, 2]
    for k in (0, 1):
        assert r["per_class"][k]["mask_map50_95"] == pytest.approx(
            precision[:, :, k].mean(), abs=1e-4
        )
    assert r["per_class"][2]["mask_map50_95"] == -1
    assert r_rle["mask_map50_95"] == r["mask_map50_95"]
    # box metrics are unchanged by masks, and box-only runs have no mask keys
    assert r["map50_95"] == r_box["map50_95"] and r["ul_map50"] == r_box["ul_map50"]
    assert not any(k.startswith("mask_") for k in r_box)
    assert not any(k.startswith("mask_") for row in r_box["per_class"].values() for k in row)


def mask_utils_area(rle):
    return mask_utils.area({"size": rle["size"], "counts": rle["counts"].encode()})


def test_mask_update_errors():
    m = DetectionMetrics({0: "apple"})
    one = np.zeros((1, 8, 8), bool)
    one[0, 2:5, 2:5] = True
    m.update([], [], [], [], [])  # no instances: no masks needed, mode still open
    m.update([[2, 2, 5, 5]], [0.9], [0], [[2, 2, 5, 5]], [0], pred_masks=one, gt_masks=one)
    m.update([], [], [], [], [])
    with pytest.raises(ValueError, match="no masks given, but earlier images had masks"):
        m.update([[2, 2, 5, 5]], [0.9], [0], [], [])
    with pytest.raises(ValueError, match="2 pred_masks for 1 instances"):
        m.update([[2, 2, 5, 5]], [0.9], [0], [], [], pred_masks=np.repeat(one, 2, 0))
    with pytest.raises(ValueError, match="masks of one image differ in size"):
        m.update([[2, 2, 5, 5]], [0.9], [0], [[2, 2, 5, 5]], [0], pred_masks=one,
                 gt_masks=np.zeros((1, 9, 8), bool))  # fmt: skip
    assert m.compute()["mask_map50_95"] == pytest.approx(1.0)
    boxes = DetectionMetrics({0: "apple"})
    boxes.update([[2, 2, 5, 5]], [0.9], [0], [[2, 2, 5, 5]], [0])
    with pytest.raises(ValueError, match="earlier images were added without masks"):
        boxes.update([[2, 2, 5, 5]], [0.9], [0], [[2, 2, 5, 5]], [0], pred_masks=one, gt_masks=one)
