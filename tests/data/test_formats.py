"""COCO json and YOLO txt read into the same record type; data YAML variants and errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from pycocotools import mask as mask_utils

from fruitnet.data import (
    DataConfigError,
    LabelRecord,
    build_dataset,
    load_data_config,
    read_coco_json,
    read_yolo_label,
)
from fruitnet.data.config import image_to_label_path, list_images

from .conftest import write_image, write_yaml


@pytest.fixture()
def coco_dataset(tmp_path: Path) -> Path:
    write_image(tmp_path / "images" / "a.jpg", 100, 200)
    write_image(tmp_path / "images" / "b.jpg", 50, 50, seed=1)
    rle_mask = np.zeros((100, 200), np.uint8)
    rle_mask[10:30, 100:140] = 1
    rle = mask_utils.encode(np.asfortranarray(rle_mask))
    crowd = np.zeros((100, 200), np.uint8)
    crowd[60:90, 0:50] = 1
    crowd_rle = mask_utils.encode(np.asfortranarray(crowd))
    crowd_uncompressed = {
        "size": [100, 200],
        "counts": [
            int(v)
            for v in _uncompressed_counts(crowd)  # list form
        ],
    }
    data = {
        "images": [
            {"id": 1, "file_name": "a.jpg", "width": 200, "height": 100},
            {"id": 2, "file_name": "b.jpg", "width": 50, "height": 50},
        ],
        "categories": [{"id": 7, "name": "calyx"}, {"id": 3, "name": "fruit"}],
        "annotations": [
            {"id": 1, "image_id": 1, "category_id": 3, "bbox": [20, 10, 40, 20], "iscrowd": 0},
            {
                "id": 2,
                "image_id": 1,
                "category_id": 7,
                "bbox": [50, 50, 20, 30],
                "iscrowd": 0,
                "segmentation": [[50, 50, 70, 50, 70, 80, 50, 80]],
            },
            {
                "id": 3,
                "image_id": 1,
                "category_id": 3,
                "bbox": [100, 10, 40, 20],
                "iscrowd": 0,
                "segmentation": {"size": rle["size"], "counts": rle["counts"].decode()},
            },
            {
                "id": 4,
                "image_id": 1,
                "category_id": 3,
                "bbox": [0, 60, 50, 30],
                "iscrowd": 1,
                "segmentation": crowd_uncompressed,
            },
            {"id": 5, "image_id": 1, "category_id": 99, "bbox": [0, 0, 5, 5], "iscrowd": 0},
        ],
    }
    assert crowd_rle  # the compressed form is what pycocotools would write
    (tmp_path / "annotations.json").write_text(json.dumps(data))
    return tmp_path / "annotations.json"


def _uncompressed_counts(mask: np.ndarray) -> list[int]:
    flat = mask.flatten(order="F")
    counts, current, run = [], 0, 0
    for v in flat:
        if v != current:
            counts.append(run)
            current, run = v, 0
        run += 1
    counts.append(run)
    return counts


def test_coco_reader(coco_dataset: Path) -> None:
    records, issues = read_coco_json(coco_dataset, names={0: "fruit", 1: "calyx"})
    assert [type(r) for r in records] == [LabelRecord, LabelRecord]
    a, b = records
    assert a.shape == (100, 200) and len(b) == 0  # b: background
    np.testing.assert_array_equal(a.cls, [0, 1, 0, 0])  # mapped by name
    np.testing.assert_allclose(a.bboxes[0], [40 / 200, 20 / 100, 40 / 200, 20 / 100], atol=1e-6)
    np.testing.assert_array_equal(a.iscrowd, [False, False, False, True])
    poly = a.segments[1][0]  # polygon, normalised
    np.testing.assert_allclose(poly[2], [70 / 200, 80 / 100], atol=1e-6)
    rle_poly = a.segments[2][0] * [200, 100]  # RLE -> contour of the 40x20 rectangle
    np.testing.assert_allclose(rle_poly.min(0), [100, 10], atol=1)
    np.testing.assert_allclose(rle_poly.max(0), [139, 29], atol=1)
    crowd_poly = a.segments[3][0] * [200, 100]
    np.testing.assert_allclose(crowd_poly.max(0), [49, 89], atol=1)
    assert a.segments[0] == []  # bbox-only annotation
    assert [k for k, _ in issues] == ["label_class_range"]
    assert "annotation id 5" in issues[0][1]


def test_coco_split_in_yaml_drops_crowd_for_training(coco_dataset: Path) -> None:
    cfg = load_data_config(
        write_yaml(
            coco_dataset.parent / "d.yaml",
            {
                "path": ".",
                "train": "annotations.json",
                "val": "annotations.json",
                "names": {0: "fruit", 1: "calyx"},
            },
        )
    )
    train = build_dataset(cfg, "train", imgsz=64, training=True)
    val = build_dataset(cfg, "val", imgsz=64, training=False)
    assert len(train.labels[0]) == 3 and len(val.labels[0]) == 4
    assert val.report.counts["label_class_range"] == 1


def test_yolo_reader_same_record_type(tmp_path: Path) -> None:
    lab = tmp_path / "x.txt"
    lab.write_text("0 0.1 0.1 0.3 0.1 0.3 0.5 0.1 0.5\n1 0.2 0.2 0.4 0.2 0.3 0.6\n")
    rec, issues = read_yolo_label(lab, "x.jpg", (100, 100), nc=2)
    assert isinstance(rec, LabelRecord) and issues == []
    np.testing.assert_allclose(rec.bboxes, [[0.2, 0.3, 0.2, 0.4], [0.3, 0.4, 0.2, 0.4]], atol=1e-6)
    assert len(rec.segments) == 2 and rec.segments[0][0].shape == (4, 2)
    back = LabelRecord.from_dict(json.loads(json.dumps(rec.to_dict())))
    np.testing.assert_allclose(back.segments[1][0], rec.segments[1][0])


def test_yaml_variants(tmp_path: Path) -> None:
    for d in ("a", "b"):
        write_image(tmp_path / "ds" / "images" / d / f"{d}.jpg")
    (tmp_path / "ds" / "list.txt").write_text("./images/a/a.jpg\n\n./images/b/b.jpg\n")
    cfg_dir = tmp_path / "configs"
    cfg_dir.mkdir()
    cfg = load_data_config(
        write_yaml(
            cfg_dir / "d.yaml",
            {
                "path": "../ds",
                "train": ["images/a", "images/b"],
                "val": "list.txt",
                "names": {0: "x", 1: "y"},
            },
        )
    )
    assert cfg.path == (tmp_path / "ds").resolve() and cfg.nc == 2
    assert cfg.names == {0: "x", 1: "y"} and len(cfg.train) == 2 and cfg.test == []
    assert len(list_images(cfg.train)) == 2 and len(list_images(cfg.val)) == 2
    assert image_to_label_path(Path("/r/images/tr/images/x.jpg")) == Path(
        "/r/images/tr/labels/x.txt"
    )


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"path": ".", "val": "i", "names": ["a"]}, "missing key 'train'"),
        ({"path": ".", "train": "i", "val": "i"}, "missing key 'names'"),
        ({"path": "nowhere", "train": "i", "val": "i", "names": ["a"]}, "dataset root 'path'"),
        ({"path": ".", "train": "i", "val": "missing", "names": ["a"]}, "'val' path not found"),
        ({"path": ".", "train": "i", "val": "i", "names": {1: "a"}}, "ids must be 0..nc-1"),
    ],
)
def test_yaml_errors_name_file_and_key(tmp_path: Path, data: dict, message: str) -> None:
    (tmp_path / "i").mkdir()
    path = write_yaml(tmp_path / "bad.yaml", data)
    with pytest.raises(DataConfigError, match=message) as err:
        load_data_config(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)
    assert isinstance(err.value, ValueError)
