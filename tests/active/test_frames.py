"""Simulator frames as a YOLO segmentation dataset that fruitnet's readers take back."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from fruitnet.active.frames import frame_labels, write_frames
from fruitnet.data.formats import read_yolo_label


def test_frames_dataset_reads_back_with_visible_and_amodal_polygons(fake_sim_class, tmp_path):
    path = write_frames(tmp_path / "f", 5, 1, workers=1, progress=False,
                        sim_config={"image_size": 64},
                        sim_factory=lambda cfg: fake_sim_class(**cfg))  # fmt: skip
    data = yaml.safe_load(path.read_text())
    assert data["train"] == "images/train" and data["val"] == "images/val"
    assert data["names"] == {0: "fruit"} and data["active_frames"]["n"] == 5
    train = sorted((tmp_path / "f" / "images" / "train").iterdir())
    val = sorted((tmp_path / "f" / "images" / "val").iterdir())
    assert [p.name for p in train] == [f"{i:06d}.png" for i in range(4)]
    assert [p.name for p in val] == ["000004.png"]
    total = 0
    for image in train + val:
        label = Path(str(image).replace("/images/", "/labels/")).with_suffix(".txt")
        record, issues = read_yolo_label(label, str(image), (64, 64), nc=1)
        assert not [i for i in issues if i[0] != "label_empty"], issues
        assert len(record.segments) == len(record) and len(record.amodal_segments) == len(record)
        total += len(record)
        for vis, amo in zip(record.segments, record.amodal_segments):
            # an amodal outline encloses its visible one
            v, a = np.concatenate(vis), np.concatenate(amo)
            assert a[:, 0].min() <= v[:, 0].min() + 1e-6 and a[:, 1].max() >= v[:, 1].max() - 1e-6
    assert total == data["active_frames"]["instances"] > 0


def test_frame_labels_keep_fruits_above_the_pixel_minimum(fake_sim_class):
    sim = fake_sim_class(image_size=96)
    sim.reset(0)
    pose = sim.start_pose(0, np.random.default_rng(0))
    frame = sim.render(pose)
    visible, amodal = frame_labels(frame, min_pixels=1)
    n = int((frame.visible_masks.sum((1, 2)) >= 1).sum())
    assert len(visible) == len(amodal) == n
    biggest = int(frame.visible_masks.sum((1, 2)).max())
    assert frame_labels(frame, min_pixels=biggest + 1) == ([], [])
    # the polygon fills back to the visible mask
    row = visible[0].split()
    pts = (np.array(row[1:], float).reshape(-1, 2) * 96).astype(np.int32)
    filled = np.zeros((96, 96), np.uint8)
    cv2.fillPoly(filled, [pts], 1)
    k = int(np.flatnonzero(frame.visible_masks.sum((1, 2)) >= 1)[0])
    mask = frame.visible_masks[k]
    assert (filled.astype(bool) & mask).sum() / (filled.astype(bool) | mask).sum() > 0.9
    with pytest.raises(ValueError, match="amodal=True"):
        frame_labels(sim.render(pose, amodal=False))
