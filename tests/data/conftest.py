"""Shared helpers of the data tests: tiny image files and YOLO datasets written to tmp_path."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml


def write_image(path: Path, h: int = 64, w: int = 80, seed: int = 0, colour=None) -> bytes:
    """A random (or flat ``colour``) RGB image; returns the encoded bytes."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if colour is None:
        img = np.random.default_rng(seed).integers(0, 255, (h, w, 3), dtype=np.uint8)
    else:
        img = np.full((h, w, 3), colour, np.uint8)
    ok, buf = cv2.imencode(path.suffix, img)
    assert ok
    path.write_bytes(buf.tobytes())
    return buf.tobytes()


def write_yaml(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.fixture()
def box_dataset(tmp_path: Path) -> Path:
    """Images of flat grey with coloured rectangles, one colour per box across the dataset.

    Returns the data.yaml; boxes are listed in ``tmp_path / "boxes.yaml"`` as
    ``{stem: [[cls, x1, y1, x2, y2, r, g, b], ...]}`` in pixels.
    """
    rng = np.random.default_rng(0)
    boxes = {}
    colour_id = 0
    for i, (h, w) in enumerate([(120, 160), (160, 120), (128, 128), (100, 180)]):
        img = np.full((h, w, 3), 128, np.uint8)
        rows, lines = [], []
        for _ in range(3):
            bw, bh = int(rng.integers(18, 40)), int(rng.integers(18, 40))
            x1, y1 = int(rng.integers(2, w - bw - 2)), int(rng.integers(2, h - bh - 2))
            # distinct saturated colours, far from grey 114/128 and from each other
            colour = [
                [255, 0, 0],
                [0, 255, 0],
                [0, 0, 255],
                [255, 255, 0],
                [255, 0, 255],
                [0, 255, 255],
                [255, 128, 0],
                [128, 0, 255],
                [0, 128, 64],
                [255, 255, 255],
                [0, 0, 0],
                [128, 255, 128],
            ][colour_id]
            colour_id += 1
            img[y1 : y1 + bh, x1 : x1 + bw] = colour
            c = int(rng.integers(0, 2))
            rows.append([c, x1, y1, x1 + bw, y1 + bh, *colour])
            lines.append(
                f"{c} {(x1 + bw / 2) / w:.6f} {(y1 + bh / 2) / h:.6f} {bw / w:.6f} {bh / h:.6f}"
            )
        stem = f"im{i}"
        (tmp_path / "images" / "train").mkdir(parents=True, exist_ok=True)
        (tmp_path / "labels" / "train").mkdir(parents=True, exist_ok=True)
        cv2.imwrite(
            str(tmp_path / "images" / "train" / f"{stem}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
        )
        (tmp_path / "labels" / "train" / f"{stem}.txt").write_text("\n".join(lines) + "\n")
        boxes[stem] = rows
    (tmp_path / "boxes.yaml").write_text(yaml.safe_dump(boxes))
    return write_yaml(
        tmp_path / "data.yaml",
        {"path": ".", "train": "images/train", "val": "images/train", "names": ["a", "b"]},
    )


@pytest.fixture(scope="session")
def synthetic_yaml(tmp_path_factory) -> Path:
    """A small synthetic apple dataset (16 train, 8 val images at 160 px)."""
    from fruitnet.data import generate_dataset

    out = tmp_path_factory.mktemp("synthetic")
    return generate_dataset(out, train=16, val=8, imgsz=160, seed=3, workers=1)
