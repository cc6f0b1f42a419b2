"""Validator: GT and predictions in original pixels, perfect predictions score 1, the CLI table."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import torch.nn as nn
import yaml

import fruitnet
from fruitnet.data import build_dataloader, build_dataset, load_data_config
from fruitnet.evaluation.report import format_metrics_table
from fruitnet.evaluation.validator import (
    Validator,
    fitness,
    gt_in_original_pixels,
    validate,
)
from fruitnet.heads import Detect
from fruitnet.models.checkpoint import save_checkpoint

# Two non-square 80x60 images: letterboxed to 64x64 they are scaled by 0.8 and padded 8 px.
BOXES = {"a": [(0, 0.5, 0.5, 0.25, 0.3), (1, 0.2, 0.3, 0.1, 0.2)], "b": [(0, 0.7, 0.6, 0.3, 0.4)]}


@pytest.fixture(scope="module")
def rect_data(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("rect")
    for split in ("train", "val"):
        (root / "images" / split).mkdir(parents=True)
        (root / "labels" / split).mkdir(parents=True)
        for stem, rows in BOXES.items():
            img = np.full((60, 80, 3), 90, np.uint8)
            for _, cx, cy, w, h in rows:
                p1 = (int((cx - w / 2) * 80), int((cy - h / 2) * 60))
                cv2.rectangle(
                    img, p1, (int((cx + w / 2) * 80), int((cy + h / 2) * 60)), (0, 0, 200), -1
                )
            cv2.imwrite(str(root / "images" / split / f"{stem}.png"), img)
            lines = "".join(f"{c} {cx} {cy} {w} {h}\n" for c, cx, cy, w, h in rows)
            (root / "labels" / split / f"{stem}.txt").write_text(lines)
    data = {
        "path": str(root),
        "train": "images/train",
        "val": "images/val",
        "names": ["apple", "leaf"],
    }
    (root / "data.yaml").write_text(yaml.safe_dump(data))
    return root / "data.yaml"


def _loader(data: Path):
    ds = build_dataset(load_data_config(data), "val", imgsz=64, training=False, cache=False)
    return build_dataloader(ds, batch_size=2, workers=0, shuffle=False)


def _expected_xyxy(rows) -> np.ndarray:
    return np.array([[(cx - w / 2) * 80, (cy - h / 2) * 60, (cx + w / 2) * 80, (cy + h / 2) * 60]
                     for _, cx, cy, w, h in rows], np.float32)  # fmt: skip


def test_gt_mapped_back_to_original_pixels(rect_data):
    batch = next(iter(_loader(rect_data)))
    assert batch["img"].shape[2:] == (64, 64)
    for i, f in enumerate(batch["im_files"]):
        rows = BOXES[Path(f).stem]
        boxes, cls = gt_in_original_pixels(
            batch["targets"], i, (64, 64), batch["ori_shapes"][i], batch["ratio_pad"][i]
        )
        np.testing.assert_allclose(boxes, _expected_xyxy(rows), atol=1e-3)
        assert cls.tolist() == [r[0] for r in rows]


class Oracle(nn.Module):
    """Returns the loader's own labels as decoded ``[B, 4 + nc, A]`` predictions."""

    def __init__(self, loader, nc: int = 2) -> None:
        super().__init__()
        self.dummy = nn.Parameter(torch.zeros(1))
        self.head = Detect  # the layout of the outputs below
        self.outputs = []
        for batch in loader:
            b, (h, w) = len(batch["im_files"]), batch["img"].shape[2:]
            out = torch.zeros(b, 4 + nc, 4)
            for i in range(b):
                t = batch["targets"][batch["targets"][:, 0] == i]
                out[i, :4, : len(t)] = (t[:, 2:6] * torch.tensor([w, h, w, h])).T
                out[i, 4 + t[:, 1].long(), torch.arange(len(t))] = 0.9
            self.outputs.append(out)
        self.calls = 0

    def forward(self, x):
        self.calls += 1
        return self.outputs[self.calls - 1]


def test_perfect_predictions_score_one(rect_data):
    loader = _loader(rect_data)
    metrics = Validator(loader, {0: "apple", 1: "leaf"}).run(Oracle(loader))
    assert metrics["map50_95"] == pytest.approx(1.0)
    assert metrics["map50"] == pytest.approx(1.0)
    assert metrics["ul_map50"] == pytest.approx(0.995, abs=1e-3)
    assert metrics["n_images"] == 2
    assert metrics["fitness"] == pytest.approx(fitness(metrics)) == pytest.approx(1.0)


def test_validate_checkpoint_and_table(rect_data, tmp_path):
    model = fruitnet.build_model("yolov8n.yaml", nc=2, names=["apple", "leaf"])
    weights = tmp_path / "w.pt"
    save_checkpoint(weights, {"model_yaml": model.config(), "state_dict": model.state_dict(),
                              "names": model.names, "imgsz": 64})  # fmt: skip
    metrics = validate(weights, data=rect_data, batch=2)
    assert 0.0 <= metrics["map50"] <= 1.0 and metrics["n_images"] == 2
    table = format_metrics_table(metrics)
    lines = table.splitlines()
    assert lines[0].split()[:7] == ["class", "images", "labels", "P", "R", "mAP50", "mAP50-95"]
    assert lines[1].split()[:3] == ["all", "2", "3"]
    assert lines[2].split()[0] == "apple" and lines[3].split()[0] == "leaf"
