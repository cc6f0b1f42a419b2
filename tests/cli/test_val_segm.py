"""`tools/val.py --coco-gt GT --coco-dt DT --iou-type segm`: pycocotools' segm stats, errors."""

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

from fruitnet.cli import main
from fruitnet.ops import masks_to_rle

ROOT = Path(__file__).resolve().parents[2]


def segm_files(tmp_path: Path, seed: int = 0) -> tuple[Path, Path, dict, list]:
    """Polygon GT (one crowd RLE) and RLE results of shifted GT squares or random squares."""
    rng = np.random.default_rng(seed)
    images = [{"id": i, "height": 90, "width": 120} for i in range(1, 7)]
    anns, dets = [], []
    for img in images:
        for k in range(int(rng.integers(1, 5))):
            x, y = rng.integers(0, 80), rng.integers(0, 50)
            s = int(rng.choice([6, 20, 36]))
            poly = [float(v) for v in (x, y, x + s, y, x + s, y + s, x, y + s)]
            anns.append({"id": len(anns) + 1, "image_id": img["id"], "category_id": 1 + k % 2,
                         "segmentation": [poly], "area": float(s * s), "iscrowd": 0})  # fmt: skip
            for _ in range(int(rng.integers(0, 3))):
                m = np.zeros((90, 120), bool)
                dx, dy = rng.integers(-3, 4, 2)
                m[max(y + dy, 0) : y + dy + s, max(x + dx, 0) : x + dx + s] = True
                dets.append({"image_id": img["id"], "category_id": 1 + k % 2,
                             "segmentation": masks_to_rle(m[None])[0],
                             "score": round(float(rng.random()), 2)})  # fmt: skip
    crowd = np.zeros((90, 120), bool)
    crowd[60:90, 0:40] = True
    anns.append({"id": len(anns) + 1, "image_id": 1, "category_id": 1, "iscrowd": 1,
                 "segmentation": masks_to_rle(crowd[None])[0], "area": 1200.0})  # fmt: skip
    gt = {"images": images, "annotations": anns,
          "categories": [{"id": 1, "name": "apple"}, {"id": 2, "name": "pear"}]}  # fmt: skip
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    (tmp_path / "dt.json").write_text(json.dumps(dets))
    return tmp_path / "gt.json", tmp_path / "dt.json", gt, dets


def pycoco_stats(gt: dict, dets: list, iou_type: str) -> np.ndarray:
    with contextlib.redirect_stdout(io.StringIO()):
        coco_gt = COCO()
        coco_gt.dataset = copy.deepcopy(gt)
        coco_gt.createIndex()
        ev = COCOeval(coco_gt, coco_gt.loadRes(copy.deepcopy(dets)), iou_type)
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    return np.asarray(ev.stats)


def test_val_segm_json_equals_pycocotools(tmp_path, capsys):
    gt_path, dt_path, gt, dets = segm_files(tmp_path)
    args = ["val", "--coco-gt", str(gt_path), "--coco-dt", str(dt_path), "--iou-type", "segm"]
    assert main([*args, "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    ref = pycoco_stats(gt, dets, "segm")
    np.testing.assert_allclose(printed["stats"], ref, atol=1e-4)
    assert printed["iou_type"] == "segm" and 0.1 < printed["map50_95"] < 1
    assert main(args) == 0
    text = capsys.readouterr().out
    assert text.startswith("IoU type: segm")
    assert f"AP   IoU=0.50       area=all     maxDets=100   = {printed['map50']:.3f}" in text


def test_val_segm_tool_script_and_one_line_error(tmp_path):
    gt_path, dt_path, gt, dets = segm_files(tmp_path, seed=1)
    cmd = [sys.executable, str(ROOT / "tools" / "val.py"), "--coco-gt", str(gt_path),
           "--coco-dt", str(dt_path), "--iou-type", "segm", "--json"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    stats = json.loads(proc.stdout)["stats"]
    np.testing.assert_allclose(stats, pycoco_stats(gt, dets, "segm"), atol=1e-4)
    del dets[1]["segmentation"]
    dt_path.write_text(json.dumps(dets))
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines() == [
        "error: detections[1] has no 'segmentation' (needed for iou_type='segm')"
    ]


def test_val_iou_type_is_checked(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["val", "--coco-gt", "a.json", "--coco-dt", "b.json", "--iou-type", "keypoints"])
    assert exit_.value.code == 2
    assert "invalid choice: 'keypoints'" in capsys.readouterr().err
