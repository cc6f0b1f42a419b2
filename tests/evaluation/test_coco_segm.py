"""COCO segm evaluation against pycocotools: random property cases, crowd, formats and errors."""

from __future__ import annotations

import contextlib
import copy
import io

import cv2
import numpy as np
import pytest
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from fruitnet.evaluation.coco_eval import STAT_NAMES, evaluate_coco
from fruitnet.evaluation.mask_iou import to_rle
from fruitnet.ops import masks_to_rle


def _polygon(rng, h, w, radius):
    """A random star-shaped polygon (flat ``[x1, y1, ...]``) inside an ``h x w`` image."""
    cx, cy = rng.uniform(radius, w - radius), rng.uniform(radius, h - radius)
    angles = np.sort(rng.uniform(0, 2 * np.pi, int(rng.integers(5, 10))))
    r = radius * rng.uniform(0.5, 1.0, len(angles))
    pts = np.stack([cx + r * np.cos(angles), cy + r * np.sin(angles)], 1)
    return np.clip(pts, 0, [w - 1, h - 1]).round(2)


def _mask(polys, h, w):
    m = np.zeros((h, w), dtype=np.uint8)
    cv2.fillPoly(m, [np.round(p).astype(np.int32) for p in polys], 1)
    return m.astype(bool)


def _uncompressed(mask):
    """COCO uncompressed RLE (counts list, column-major, starting with zeros)."""
    flat = mask.ravel(order="F").astype(np.int8)
    edges = np.flatnonzero(np.diff(flat)) + 1
    runs = np.diff(np.concatenate(([0], edges, [flat.size])))
    counts = ([0] if flat[0] else []) + runs.tolist()
    return {"size": list(mask.shape), "counts": counts}


def random_segm(seed, n_img=12, n_cat=3, crowd=0.15, decimals=1, with_bbox=False):
    """Random GT (polygons, uncompressed and compressed RLE; crowd as uncompressed RLE) and
    RLE results (jittered GT masks and random blobs), with images without GT or detections, a
    category without GT, tied scores and ``area`` fields that differ from the mask area."""
    rng = np.random.default_rng(seed)
    images = [
        {"id": int(i), "height": int(rng.integers(60, 140)), "width": int(rng.integers(60, 160))}
        for i in rng.permutation(np.arange(1, n_img + 1) * 3)
    ]
    cats = [{"id": 10 + c, "name": f"c{c}"} for c in range(n_cat)]
    with_gt = [c["id"] for c in cats[:-1]]
    anns, dets = [], []
    for k, img in enumerate(images):
        h, w = img["height"], img["width"]
        objs = []
        for _ in range(0 if k % 5 == 2 else int(rng.integers(1, 8))):
            radius = float(rng.choice([4, 12, 25])) * rng.uniform(0.8, 1.2)
            polys = [_polygon(rng, h, w, radius) for _ in range(1 + int(rng.random() < 0.2))]
            mask, cat = _mask(polys, h, w), int(rng.choice(with_gt))
            is_crowd = rng.random() < crowd
            kind = 2 if is_crowd else int(rng.integers(0, 3))
            segm = (
                [p.ravel().tolist() for p in polys] if kind == 0
                else _uncompressed(mask) if kind == 2
                else masks_to_rle(mask[None])[0]
            )  # fmt: skip
            if kind == 0:
                mask = mask_utils.decode(mask_utils.merge(mask_utils.frPyObjects(segm, h, w)))
            area = float(mask.sum()) * (rng.uniform(0.6, 1.0) if rng.random() < 0.3 else 1.0)
            anns.append({
                "id": len(anns) + 1, "image_id": img["id"], "category_id": cat,
                "segmentation": segm, "area": area, "iscrowd": int(is_crowd),
                "bbox": [0, 0, 1, 1],  # not used by segm
            })  # fmt: skip
            objs.append((mask.astype(bool), cat))
        if k % 5 == 4:
            continue  # no detections on this image
        for _ in range(int(rng.integers(0, 15))):
            if objs and rng.random() < 0.7:
                mask, cat = objs[rng.integers(len(objs))]
                dy, dx = rng.integers(-3, 4, 2)
                mask = np.roll(mask, (dy, dx), (0, 1))
                if rng.random() < 0.3:
                    mask = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
                cat = int(rng.choice([c["id"] for c in cats])) if rng.random() < 0.1 else cat
            else:
                mask = _mask([_polygon(rng, h, w, rng.uniform(3, 20))], h, w)
                cat = int(rng.choice([c["id"] for c in cats]))
            score = round(float(rng.random()), decimals) if decimals else float(rng.random())
            det = {"image_id": img["id"], "category_id": cat, "score": score,
                   "segmentation": masks_to_rle(mask[None])[0]}  # fmt: skip
            if with_bbox:
                det["bbox"] = [float(v) for v in rng.uniform(1, 30, 4)]  # area from the box
            dets.append(det)
    return {"images": images, "annotations": anns, "categories": cats}, dets


def pycoco_segm(gt, dets):
    with contextlib.redirect_stdout(io.StringIO()):
        coco_gt = COCO()
        coco_gt.dataset = copy.deepcopy(gt)
        coco_gt.createIndex()
        evaluator = COCOeval(coco_gt, coco_gt.loadRes(copy.deepcopy(dets)), "segm")
        evaluator.evaluate()
        evaluator.accumulate()
        evaluator.summarize()
    return evaluator


@pytest.mark.parametrize("seed", range(8))
def test_segm_equals_pycocotools_on_random_sets(seed):
    gt, dets = random_segm(
        seed, n_cat=2 + seed % 3, crowd=0.3 * (seed % 3), decimals=seed % 3,
        with_bbox=seed % 4 == 3,
    )  # fmt: skip
    ref = pycoco_segm(gt, dets)
    out = evaluate_coco(gt, dets, iou_type="segm")
    np.testing.assert_allclose([out[k] for k in STAT_NAMES], ref.stats, rtol=0, atol=1e-4)
    assert max(ref.stats) > 0.05  # a non-trivial comparison
    precision = ref.eval["precision"][:, :, :, 0, 2]
    for k, cat in enumerate(ref.params.catIds):
        p = precision[:, :, k]
        expected = p[p > -1].mean() if (p > -1).any() else -1
        assert out["per_class"][cat]["map50_95"] == pytest.approx(expected, abs=1e-4)


def test_segm_differs_from_bbox_and_perfect_masks_score_one():
    gt, dets = random_segm(1, crowd=0.0)
    perfect = []
    for a in gt["annotations"]:
        img = next(i for i in gt["images"] if i["id"] == a["image_id"])
        mask = mask_utils.decode(to_rle(a["segmentation"], (img["height"], img["width"]), ""))
        mask = mask.astype(bool)
        perfect.append({"image_id": a["image_id"], "category_id": a["category_id"], "score": 0.9,
                        "segmentation": masks_to_rle(mask[None])[0]})  # fmt: skip
    out = evaluate_coco(gt, perfect, iou_type="segm")
    assert out["map50_95"] == pytest.approx(1.0) and out["ar100"] == pytest.approx(1.0)
    # the box of a ring covers its hole: box IoU 1, mask IoU = ring area / disc area
    ring = np.zeros((64, 64), np.uint8)
    cv2.circle(ring, (32, 32), 20, 1, -1)
    disc = ring.astype(bool)
    cv2.circle(ring, (32, 32), 14, 0, -1)
    gt = {"images": [{"id": 1, "height": 64, "width": 64}], "categories": [{"id": 1}],
          "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "iscrowd": 0,
                           "segmentation": masks_to_rle(disc[None])[0], "area": 1.0}]}  # fmt: skip
    det = [{"image_id": 1, "category_id": 1, "score": 0.5,
            "segmentation": masks_to_rle(ring[None].astype(bool))[0]}]  # fmt: skip
    iou = ring.sum() / disc.sum()
    assert 0.5 < iou < 0.55
    assert evaluate_coco(gt, det, iou_type="segm")["map50"] == pytest.approx(1.0)
    assert evaluate_coco(gt, det, iou_type="segm")["map75"] == 0.0
    assert pycoco_segm(gt, det).stats[1] == pytest.approx(1.0)


def test_crowd_rle_region_ignores_detections_inside():
    h = w = 80
    crowd, fruit = np.zeros((h, w), bool), np.zeros((h, w), bool)
    crowd[40:80, 40:80] = True
    fruit[5:20, 5:20] = True
    gt = {"images": [{"id": 1, "height": h, "width": w}], "categories": [{"id": 1}],
          "annotations": [
              {"id": 1, "image_id": 1, "category_id": 1, "iscrowd": 0, "area": 225.0,
               "segmentation": masks_to_rle(fruit[None])[0]},
              {"id": 2, "image_id": 1, "category_id": 1, "iscrowd": 1, "area": 1600.0,
               "segmentation": _uncompressed(crowd)}]}  # fmt: skip
    inside = np.zeros((h, w), bool)
    inside[50:60, 50:60] = True
    dets = [{"image_id": 1, "category_id": 1, "score": s, "segmentation": masks_to_rle(m[None])[0]}
            for s, m in ((0.9, inside), (0.8, np.roll(inside, 8, 1)), (0.5, fruit))]  # fmt: skip
    assert evaluate_coco(gt, dets, iou_type="segm")["map50_95"] == pytest.approx(1.0)
    gt["annotations"][1]["iscrowd"] = 0
    assert evaluate_coco(gt, dets, iou_type="segm")["map50_95"] < 0.5


def test_empty_detections_and_images_without_gt():
    gt, _ = random_segm(2)
    out = evaluate_coco(gt, [], iou_type="segm")
    assert out["map50_95"] == 0.0 and out["n_dt"] == 0


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda gt, d: d[0].pop("segmentation"), r"detections\[0\] has no 'segmentation'"),
        (lambda gt, d: d[0]["segmentation"].update(size=[5, 5]),
         r"detections\[0\].segmentation has size \[5, 5\], its image is"),
        (lambda gt, d: gt["annotations"][0].update(segmentation=7),
         r"annotations\[0\].segmentation is int; expected polygons or an RLE"),
        (lambda gt, d: [i.pop("height") for i in gt["images"]],
         r"annotations\[\d+\] has polygons but its image has no 'height'/'width'"),
    ],
)  # fmt: skip
def test_malformed_segm_input_is_named(change, message):
    gt, dets = random_segm(0, n_img=6, crowd=0.0)
    gt["annotations"][0]["segmentation"] = [[1, 1, 20, 1, 20, 20]]
    change(gt, dets)
    with pytest.raises(ValueError, match=message):
        evaluate_coco(gt, dets, iou_type="segm")
    with pytest.raises(ValueError, match="use 'bbox' or 'segm'"):
        evaluate_coco(gt, dets, iou_type="keypoints")
