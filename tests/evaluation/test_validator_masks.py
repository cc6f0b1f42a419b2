"""The validator's mask metrics: GT masks through the data pipeline, predicted masks through the
mask assembly, scored as pycocotools scores the same predictions against the json's own RLE."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
import torch
import yaml
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from fruitnet.data.config import load_data_config
from fruitnet.data.dataset import build_dataset
from fruitnet.data.loader import build_dataloader
from fruitnet.data.masks import record_masks
from fruitnet.evaluation.validator import Validator, fitness
from fruitnet.heads.segment import Segment
from fruitnet.inference.predictor import Predictor

_spec = importlib.util.spec_from_file_location(
    "seg_models", Path(__file__).parents[1] / "inference" / "seg_models.py"
)
seg_models = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(seg_models)

SIZES = ((96, 96), (72, 120), (130, 70))  # letterboxed both ways


class ColourOracle(torch.nn.Module):
    """A "segmentation model" that finds the scenes' red fruit by colour: each connected red region
    is one detection (score 0.9, 0.8, ...), its mask given as one prototype (logits ±8 at stride
    4) with a one-hot coefficient. Its masks are close to, not equal to, the GT after the
    letterbox and the assembly's resampling: mask AP is neither 0 nor 1 at high IoU."""

    stride = torch.tensor([8.0, 16.0, 32.0])
    names = {0: "apple"}
    nm = 2

    def __init__(self) -> None:
        super().__init__()
        self.dummy = torch.nn.Parameter(torch.zeros(1))
        self.head = SimpleNamespace(
            mask_count=1, nms_free=Segment.nms_free, split_decoded=Segment.split_decoded,
            split_masks=Segment.split_masks,
        )  # fmt: skip

    def fuse(self):
        return self

    def forward(self, x: torch.Tensor):
        b, _, h, w = x.shape
        decoded = torch.zeros(b, 5, self.nm)
        coeffs = torch.eye(self.nm).expand(b, self.nm, self.nm).clone()
        protos = torch.full((b, self.nm, h // 4, w // 4), -8.0)
        for i in range(b):
            rgb = (x[i].permute(1, 2, 0).numpy() * 255).astype(np.uint8)
            red = ((rgb[..., 0] > 150) & (rgb[..., 1] < 100)).astype(np.uint8)
            # one fruit = one red region once the (horizontal) bar's gap is closed vertically
            n, labels = cv2.connectedComponents(cv2.dilate(red, np.ones((h // 6, 1), np.uint8)))
            for k in range(1, min(n, self.nm + 1)):
                part = (labels == k) & (red > 0)
                ys, xs = np.nonzero(part)
                x0, y0, x1, y1 = xs.min(), ys.min(), xs.max() + 1, ys.max() + 1
                decoded[i, :4, k - 1] = torch.tensor([x0 + x1, y0 + y1, 0, 0]) / 2
                decoded[i, 2:4, k - 1] = torch.tensor([x1 - x0, y1 - y0], dtype=torch.float32)
                decoded[i, 4, k - 1] = 1.0 - 0.1 * k
                small = cv2.resize(part.astype(np.float32), (w // 4, h // 4))
                protos[i, k - 1] = torch.from_numpy(np.where(small > 0.5, 8.0, -8.0))
        return decoded, coeffs, protos


def _rle(mask: np.ndarray) -> dict:
    rle = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
    return {"size": list(rle["size"]), "counts": rle["counts"].decode()}


@pytest.fixture(scope="module")
def coco_data(tmp_path_factory) -> Path:
    """Three scenes at three sizes, GT = the exact visible masks as RLE in a COCO json."""
    root = tmp_path_factory.mktemp("seg_val")
    (root / "images").mkdir()
    images, anns = [], []
    for i, (h, w) in enumerate(SIZES, start=1):
        img, visible, _ = seg_models.scene(h, w)
        cv2.imwrite(str(root / "images" / f"{i}.png"), img)
        images.append({"id": i, "file_name": f"{i}.png", "height": h, "width": w})
        for m in visible:
            ys, xs = np.nonzero(m)
            box = [int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1),
                   int(ys.max() - ys.min() + 1)]  # fmt: skip
            anns.append({"id": len(anns) + 1, "image_id": i, "category_id": 1,
                         "bbox": box, "area": int(m.sum()), "segmentation": _rle(m),
                         "iscrowd": 0})  # fmt: skip
    cats = [{"id": 1, "name": "apple"}]
    gt = root / "instances.json"
    gt.write_text(json.dumps({"images": images, "annotations": anns, "categories": cats}))
    data = root / "data.yaml"
    data.write_text(yaml.safe_dump({"path": str(root), "train": "instances.json",
                                    "val": "instances.json", "names": ["apple"]}))  # fmt: skip
    return data


def test_gt_masks_from_coco_rle_are_the_exact_masks(coco_data):
    ds = build_dataset(load_data_config(coco_data), "val", 96, training=False, cache=False)
    for rec in ds.labels:
        h, w = rec.shape
        visible = seg_models.scene(h, w)[1]
        np.testing.assert_array_equal(record_masks(rec), visible)


def test_mask_map_equals_pycocotools_on_the_same_predictions(coco_data):
    model = ColourOracle()
    cfg = load_data_config(coco_data)
    ds = build_dataset(cfg, "val", 96, training=False, cache=False)
    loader = build_dataloader(ds, batch_size=2, workers=0, shuffle=False)
    metrics = Validator(loader, cfg.names, "cpu", conf=0.001, iou=0.7).run(model)
    assert 0.3 < metrics["mask_map50_95"] < 0.99 and metrics["mask_map50"] > 0.9
    assert metrics["fitness"] == pytest.approx(fitness(metrics))
    assert metrics["fitness"] > 0.1 * metrics["map50"] + 0.9 * metrics["map50_95"]
    # the same model through the predictor, scored by pycocotools against the json's RLE
    predictor = Predictor(model, 96, conf=0.001, iou=0.7, max_det=300)
    coco = COCO(str(coco_data.parent / "instances.json"))
    dt = []
    for im in coco.dataset["images"]:
        det = predictor.predict(str(coco_data.parent / "images" / im["file_name"]))
        assert det.masks.shape[1:] == (im["height"], im["width"])
        for score, m in zip(det.scores, det.masks):
            dt.append({"image_id": im["id"], "category_id": 1, "score": float(score),
                       "segmentation": _rle(m)})  # fmt: skip
    ev = COCOeval(coco, coco.loadRes(dt), "segm")
    ev.evaluate()
    ev.accumulate()
    ev.summarize()
    assert metrics["mask_map50_95"] == pytest.approx(ev.stats[0], abs=1e-4)
    assert metrics["mask_map50"] == pytest.approx(ev.stats[1], abs=1e-4)
