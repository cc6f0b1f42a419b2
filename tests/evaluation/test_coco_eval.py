"""The COCO evaluator against pycocotools, hand-checked cases, errors and `fruitnet val`."""

from __future__ import annotations

import contextlib
import copy
import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from fruitnet.evaluation.coco_eval import STAT_NAMES, evaluate_coco

ROOT = Path(__file__).resolve().parents[2]


def random_coco(seed: int, n_img: int = 25, n_cat: int = 4, crowd: float = 0.15, decimals=1):
    """Random GT and results with every edge case: images without GT or detections, a category
    without GT, detections of it, crowd GT, duplicated GT boxes, ``area`` != box area, tied scores
    and, for even seeds, an annotation with id 0."""
    rng = np.random.default_rng(seed)
    images = [{"id": int(i)} for i in rng.permutation(np.arange(1, n_img + 1) * 7)]
    cats = [{"id": 2 * c + 1, "name": f"c{c}"} for c in range(n_cat)]
    with_gt = [c["id"] for c in cats[:-1]]  # the last category has no GT
    anns, dets = [], []
    next_id = 0 if seed % 2 == 0 else 1
    for k, img in enumerate(images):
        boxes = []
        for _ in range(0 if k % 6 == 2 else int(rng.integers(0, 12))):
            size = rng.choice([10, 28, 60, 140])
            box = [*rng.uniform(0, 400, 2).round(1), *(rng.uniform(0.6, 1.4, 2) * size).round(1)]
            cat = int(rng.choice(with_gt))
            if boxes and rng.random() < 0.1:
                box, cat = list(boxes[-1][0]), boxes[-1][1]
            area = box[2] * box[3] * (rng.uniform(0.5, 1.0) if rng.random() < 0.4 else 1.0)
            anns.append({
                "id": next_id, "image_id": img["id"], "category_id": cat, "bbox": box,
                "area": float(area), "iscrowd": int(rng.random() < crowd),
            })  # fmt: skip
            next_id += 1
            boxes.append((box, cat))
        if k % 6 == 4:
            continue  # an image without detections
        for _ in range(int(rng.integers(0, 25))):
            if boxes and rng.random() < 0.7:
                box, cat = boxes[rng.integers(len(boxes))]
                jitter = rng.normal(0, 0.12, 4) * np.array(box[2:] * 2)
                box = [box[0] + jitter[0], box[1] + jitter[1], *np.maximum(box[2:] + jitter[2:], 1)]
                cat = int(rng.choice([c["id"] for c in cats])) if rng.random() < 0.15 else cat
            else:
                box = [*rng.uniform(0, 400, 2), *rng.uniform(5, 150, 2)]
                cat = int(rng.choice([c["id"] for c in cats]))
            score = round(float(rng.random()), decimals) if decimals else float(rng.random())
            dets.append({"image_id": img["id"], "category_id": cat,
                         "bbox": [float(v) for v in box], "score": score})  # fmt: skip
    return {"images": images, "annotations": anns, "categories": cats}, dets


def pycoco(gt: dict, dets: list, max_dets: int | None = None) -> COCOeval:
    with contextlib.redirect_stdout(io.StringIO()):
        coco_gt = COCO()
        coco_gt.dataset = copy.deepcopy(gt)
        coco_gt.createIndex()
        evaluator = COCOeval(coco_gt, coco_gt.loadRes(copy.deepcopy(dets)), "bbox")
        if max_dets:
            evaluator.params.maxDets = [1, 10, max_dets]
        evaluator.evaluate()
        evaluator.accumulate()
        evaluator.summarize()
    return evaluator


@pytest.mark.parametrize("seed", range(8))
def test_equals_pycocotools_on_random_sets(seed):
    gt, dets = random_coco(seed, n_cat=2 + seed % 3, crowd=0.3 * (seed % 3), decimals=seed % 3)
    ref = pycoco(gt, dets)
    out = evaluate_coco(gt, dets)
    np.testing.assert_allclose([out[k] for k in STAT_NAMES], ref.stats, rtol=0, atol=1e-4)
    assert out["stats"] == [out[k] for k in STAT_NAMES]
    precision = ref.eval["precision"][:, :, :, 0, 2]  # [T, R, K] at area all, maxDets 100
    for k, cat in enumerate(ref.params.catIds):
        p = precision[:, :, k]
        expected = p[p > -1].mean() if (p > -1).any() else -1
        assert out["per_class"][cat]["map50_95"] == pytest.approx(expected, abs=1e-4)
    assert out["per_class"][gt["categories"][-1]["id"]]["map50_95"] == -1  # no GT: excluded


def test_equals_pycocotools_with_300_detections():
    gt, dets = random_coco(11, n_img=10, decimals=2)
    ref = pycoco(gt, dets, max_dets=300)
    out = evaluate_coco(gt, dets, max_dets=300)
    # pycocotools' first stat hard-codes maxDets=100 and reads -1 here; the others use 300.
    np.testing.assert_allclose([out[k] for k in STAT_NAMES][1:], ref.stats[1:], atol=1e-4)
    assert ref.stats[0] == -1 and out["map50_95"] > 0


def test_hand_checked_two_gt_three_detections():
    """GT A, B; d1 on A (IoU 7/8), d2 on B (IoU 5/8), d3 on nothing, scores 0.9 > 0.8 > 0.7."""
    gt = {
        "images": [{"id": 1}],
        "categories": [{"id": 1, "name": "apple"}],
        "annotations": [
            {"id": 1, "image_id": 1, "category_id": 1, "bbox": [0, 0, 10, 10], "area": 100},
            {"id": 2, "image_id": 1, "category_id": 1, "bbox": [20, 0, 10, 10], "area": 100},
        ],
    }
    dets = [
        {"image_id": 1, "category_id": 1, "bbox": [0, 0, 10, 8.75], "score": 0.9},
        {"image_id": 1, "category_id": 1, "bbox": [20, 0, 10, 6.25], "score": 0.8},
        {"image_id": 1, "category_id": 1, "bbox": [50, 50, 10, 10], "score": 0.7},
    ]
    out = evaluate_coco(gt, dets)
    # IoU <= 0.6: TP TP FP -> AP 1; 0.65..0.85: TP FP FP -> 51 of 101 recall points; >= 0.9: 0.
    assert out["map50"] == pytest.approx(1.0)
    assert out["map75"] == pytest.approx(51 / 101)
    assert out["map50_95"] == pytest.approx((3 + 5 * 51 / 101) / 10)
    assert out["map_small"] == out["map50_95"]
    assert out["map_medium"] == out["map_large"] == -1
    assert out["ar100"] == pytest.approx((3 * 1.0 + 5 * 0.5) / 10)
    assert out["ar1"] == pytest.approx(8 * 0.5 / 10)  # only d1 is kept
    assert out["per_class"][1] == {
        "name": "apple", "map50_95": out["map50_95"], "map50": out["map50"], "n_gt": 2,
    }  # fmt: skip


def test_crowd_region_detection_is_ignored():
    gt = {
        "images": [{"id": 1}],
        "categories": [{"id": 1, "name": "apple"}],
        "annotations": [
            {"id": 1, "image_id": 1, "category_id": 1, "bbox": [0, 0, 10, 10], "area": 100},
            {"id": 2, "image_id": 1, "category_id": 1, "bbox": [100, 100, 80, 80], "area": 6400,
             "iscrowd": 1},
        ],
    }  # fmt: skip
    dets = [
        {"image_id": 1, "category_id": 1, "bbox": [110, 110, 20, 20], "score": 0.9},  # in crowd
        {"image_id": 1, "category_id": 1, "bbox": [120, 120, 20, 20], "score": 0.85},  # in crowd
        {"image_id": 1, "category_id": 1, "bbox": [0, 0, 10, 10], "score": 0.5},
    ]
    assert evaluate_coco(gt, dets)["map50_95"] == pytest.approx(1.0)
    gt["annotations"][1]["iscrowd"] = 0  # now an ordinary GT the two detections miss
    assert evaluate_coco(gt, dets)["map50_95"] < 0.5


def test_paths_equal_dicts(tmp_path):
    gt, dets = random_coco(3, n_img=8)
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    (tmp_path / "dt.json").write_text(json.dumps(dets))
    assert evaluate_coco(tmp_path / "gt.json", str(tmp_path / "dt.json")) == evaluate_coco(gt, dets)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: d.pop("score"), "detections[1] is missing key 'score'"),
        (lambda d: d.update(bbox=[1, 2, 3]), "detections[1] has bbox [1, 2, 3]; expected 4"),
        (lambda d: d.update(bbox=[1, 2, "3", 4]), "detections[1] has bbox"),
        (lambda d: d.update(image_id=12345), "detections[1] has image_id 12345, not an image"),
        (lambda d: d.update(score=None), "detections[1] has score None; expected a number"),
    ],
)
def test_malformed_detections_raise_clear_value_error(change, message):
    gt, dets = random_coco(0, n_img=6)
    dets = copy.deepcopy(dets[:3])
    change(dets[1])
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]")):
        evaluate_coco(gt, dets)


def test_missing_file_and_bad_json(tmp_path):
    gt, dets = random_coco(0, n_img=4)
    with pytest.raises(FileNotFoundError, match="detections file not found"):
        evaluate_coco(gt, tmp_path / "none.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ValueError, match="is not valid JSON"):
        evaluate_coco(tmp_path / "bad.json", dets)
    with pytest.raises(ValueError, match="use 'bbox' or 'segm'"):
        evaluate_coco(gt, dets, iou_type="keypoints")
    with pytest.raises(ValueError, match="no 'segmentation'"):  # box GT cannot be scored as segm
        evaluate_coco(gt, dets, iou_type="segm")


def _val_module():
    sys.path.insert(0, str(ROOT / "tools"))
    try:
        import val
    finally:
        sys.path.remove(str(ROOT / "tools"))
    return val


def test_val_tool_json_and_table(tmp_path, capsys):
    val = _val_module()
    gt, dets = random_coco(5, n_img=8)
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    (tmp_path / "dt.json").write_text(json.dumps(dets))
    args = ["--coco-gt", str(tmp_path / "gt.json"), "--coco-dt", str(tmp_path / "dt.json")]
    assert val.main([*args, "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["stats"] == pytest.approx(list(pycoco(gt, dets).stats), abs=1e-4)
    assert val.main(args) == 0
    text = capsys.readouterr().out
    line = f"AP   IoU=0.50       area=all     maxDets=100   = {printed['map50']:.3f}"
    assert line in text and "c0" in text


def test_val_tool_bad_path_is_one_line_exit_2(tmp_path):
    (tmp_path / "gt.json").write_text(json.dumps(random_coco(1, n_img=3)[0]))
    missing = tmp_path / "nope.json"
    cmd = [sys.executable, str(ROOT / "tools" / "val.py"), "--coco-gt", str(tmp_path / "gt.json"),
           "--coco-dt", str(missing)]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines() == [f"error: detections file not found: {missing}"]


def test_val_tool_malformed_file_is_one_line_exit_2(tmp_path, capsys):
    val = _val_module()
    gt, dets = random_coco(2, n_img=4)
    del dets[0]["bbox"]
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    (tmp_path / "dt.json").write_text(json.dumps(dets))
    code = val.main(
        ["--coco-gt", str(tmp_path / "gt.json"), "--coco-dt", str(tmp_path / "dt.json")]
    )
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: detections[0] is missing key 'bbox' (need image_id, category_id, bbox, "
                   "score)"]  # fmt: skip
