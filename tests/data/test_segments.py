"""Segmentation labels: YOLO polygons, labels_amodal, COCO amodal/RLE, masks under augmentation."""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from pycocotools import mask as mask_utils
from scipy.ndimage import binary_fill_holes

from fruitnet.data import YoloDataset, collate, read_coco_json, read_yolo_label
from fruitnet.data.dataset import masks_to_boxes
from fruitnet.data.formats import LabelRecord, amodal_label_path
from fruitnet.data.masks import overlap_index_map, rasterize, record_masks
from fruitnet.data.scan import scan_source

SQUARE = "0.1 0.1 0.4 0.1 0.4 0.4 0.1 0.4"  # normalised 4-point polygon
COLOURS = [(230, 30, 30), (30, 30, 230), (230, 230, 30), (230, 30, 230), (30, 230, 230)]
LEAF = (40, 140, 40)
NO_PHOTOMETRIC = {"hsv_h": 0.0, "hsv_s": 0.0, "hsv_v": 0.0}


def _write(path: Path, rows: list[str]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(rows) + "\n")
    return path


def _kinds(issues: list[tuple[str, str]]) -> list[str]:
    return [k for k, _ in issues]


def test_polygon_rows_and_bad_polygon_kinds(tmp_path: Path) -> None:
    lab = _write(
        tmp_path / "labels" / "x.txt",
        [
            f"0 {SQUARE}",  # 1 ok
            "1 0.5 0.5",  # 2 one point
            "0 0.1 0.1 0.4 0.1 0.4 0.4 0.1",  # 3 odd number of coordinates (7)
            "0 0.2 0.2 0.2 0.2 0.3 0.3",  # 4 two distinct points
            "0 0.1 0.1 1.02 0.1 0.5 0.5",  # 5 beyond the 1 % tolerance
            "1 0.5 0.5 1.005 0.5 0.7 -0.004",  # 6 within the tolerance: clipped
            "0 0.1 0.1 0.2 0.2 0.3 0.3",  # 7 collinear: zero area
            "0 0.5 0.5 0.9 0.5 0.9 0.9",  # 8 ok triangle
            "0 0.5 0.5 0.9 0.5 0.9 0.9",  # 9 duplicate
        ],
    )
    rec, issues = read_yolo_label(lab, "x.jpg", (100, 200), nc=2)
    assert _kinds(issues) == [
        "label_polygon_points",
        "label_polygon_odd",
        "label_polygon_points",
        "label_polygon_range",
        "label_polygon_area",
        "label_duplicate",
    ]
    lines = [m.split(": ")[0] for _, m in issues]
    assert lines == [f"{lab}:{i}" for i in (2, 3, 4, 5, 7, 9)]
    assert "1.02 outside [0, 1] (tolerance 0.01)" in issues[3][1]
    np.testing.assert_array_equal(rec.cls, [0, 1, 0])
    assert [len(s) for s in rec.segments] == [1, 1, 1]
    np.testing.assert_allclose(rec.segments[1][0], [[0.5, 0.5], [1.0, 0.5], [0.7, 0.0]])
    np.testing.assert_allclose(rec.bboxes[1], [0.75, 0.25, 0.5, 0.5], atol=1e-6)
    assert rec.amodal_segments == []


def test_mixed_box_and_polygon_rows(tmp_path: Path) -> None:
    lab = _write(tmp_path / "labels" / "x.txt", [f"0 {SQUARE}", "1 0.7 0.7 0.2 0.2"])
    rec, issues = read_yolo_label(lab, "x.jpg", (50, 50), nc=2)
    assert _kinds(issues) == ["label_mixed_rows"] and str(lab) in issues[0][1]
    assert [len(s) for s in rec.segments] == [1, 0]
    masks = record_masks(rec)
    assert masks.shape == (2, 50, 50)
    assert masks[0].sum() == 16 * 16  # the YOLO polygon 5..20 (cv2.fillPoly: edge pixels in)
    assert masks[1].sum() == 10 * 10 and masks[1][30:40, 30:40].all()  # the filled box
    box_only, _ = read_yolo_label(
        _write(tmp_path / "labels" / "b.txt", ["0 0.5 0.5 0.2 0.2"]), "b.jpg", (50, 50), nc=1
    )
    assert box_only.segments == [] and record_masks(box_only) is None


def test_labels_amodal_read_line_for_line(tmp_path: Path) -> None:
    lab = tmp_path / "ds" / "labels" / "train" / "x.txt"
    amo = amodal_label_path(lab)
    assert amo == tmp_path / "ds" / "labels_amodal" / "train" / "x.txt"
    assert amodal_label_path(tmp_path / "x.txt") is None
    _write(lab, [f"0 {SQUARE}", "1 0.5 0.5 0.6 0.5 0.6 0.6", "1 0.5 0.5 0.7", f"0 {SQUARE}"])
    # row 3 of the visible file is bad and row 4 a duplicate: their amodal rows go with them;
    # amodal row 2 is bad: instance 1 keeps its visible polygon only.
    big = "0.05 0.05 0.5 0.05 0.5 0.5 0.05 0.5"
    _write(amo, [f"0 {big}", "1 0.5 0.5 0.5 0.5 0.5 0.5", "1 0.1 0.1 0.2 0.2", f"0 {big}"])
    rec, issues = read_yolo_label(lab, "x.jpg", (100, 100), nc=2)
    assert _kinds(issues) == ["label_columns", "label_duplicate", "label_polygon_points"]
    assert issues[2][1].startswith(f"{amo}:2: ") and "amodal polygon dropped" in issues[2][1]
    assert len(rec) == 2 and len(rec.amodal_segments) == 2
    np.testing.assert_allclose(rec.amodal_segments[0][0][2], [0.5, 0.5])
    assert rec.amodal_segments[1] == []
    amodal, visible = record_masks(rec, amodal=True), record_masks(rec)
    assert amodal[0].sum() == 46 * 46 and (amodal[1] == visible[1]).all()  # visible fallback
    # a box row in the amodal file
    _write(amo, [f"0 {big}", "1 0.5 0.5 0.2 0.2", "1 0.1 0.1 0.2 0.2", f"0 {big}"])
    rec, issues = read_yolo_label(lab, "x.jpg", (100, 100), nc=2)
    assert _kinds(issues)[-1] == "amodal_box_row" and f"{amo}:2" in issues[-1][1]


@pytest.mark.parametrize(
    ("amodal_rows", "kind"),
    [
        ([f"0 {SQUARE}"], "amodal_count_mismatch"),
        ([f"0 {SQUARE}", f"0 {SQUARE}"], "amodal_class_mismatch"),
    ],
)
def test_labels_amodal_mismatch(tmp_path: Path, amodal_rows: list[str], kind: str) -> None:
    lab = _write(tmp_path / "labels" / "x.txt", [f"0 {SQUARE}", "1 0.5 0.5 0.2 0.2"])
    _write(tmp_path / "labels_amodal" / "x.txt", amodal_rows)
    rec, issues = read_yolo_label(lab, "x.jpg", (100, 100), nc=2)
    assert _kinds(issues) == ["label_mixed_rows", kind]
    assert "amodal labels of this file dropped" in issues[1][1]
    assert rec.amodal_segments == [] and len(rec) == 2 and len(rec.segments) == 2


def _coco(tmp_path: Path, h: int = 60, w: int = 80) -> tuple[Path, dict]:
    holed = np.zeros((h, w), np.uint8)
    cv2.circle(holed, (50, 30), 14, 1, -1)
    cv2.circle(holed, (50, 30), 4, 0, -1)  # a hole: contours keep the outer boundary only
    blob = np.zeros((h, w), np.uint8)
    cv2.ellipse(blob, (20, 40), (12, 7), 30, 0, 360, 1, -1)
    blob[5:9, 3:30] = 1  # a second, separate part
    rle = mask_utils.encode(np.asfortranarray(blob))
    rle["counts"] = rle["counts"].decode()
    flat = holed.flatten(order="F")
    change = np.flatnonzero(np.diff(flat)) + 1
    counts = np.diff(np.concatenate([[0], change, [flat.size]])).tolist()
    uncompressed = {"size": [h, w], "counts": ([0] if flat[0] else []) + counts}
    two_polys = [[30, 5, 45, 5, 45, 15, 30, 15], [60, 50, 75, 50, 70, 58]]
    data = {
        "images": [{"id": 1, "file_name": "a.jpg", "height": h, "width": w}],
        "categories": [{"id": 1, "name": "apple"}],
        "annotations": [
            {"id": 1, "image_id": 1, "category_id": 1, "bbox": [30, 5, 45, 53],
             "segmentation": two_polys, "amodal_segmentation": rle},
            {"id": 2, "image_id": 1, "category_id": 1, "bbox": [36, 16, 29, 29],
             "segmentation": [[36, 16, 64, 16, 64, 44], [1, 2, 3, 4]],
             "amodal_segmentation": uncompressed},
            {"id": 3, "image_id": 1, "category_id": 1, "bbox": [5, 5, 10, 10],
             "segmentation": [[5, 5, 15, 5, 15, 15, 5, 15]]},
        ],
    }  # fmt: skip
    path = tmp_path / "instances.json"
    path.write_text(json.dumps(data))
    return path, {"blob": blob, "holed": holed, "polys": two_polys}


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / (a | b).sum())


def test_coco_amodal_segmentation_and_rle(tmp_path: Path) -> None:
    path, ref = _coco(tmp_path)
    (rec,), issues = read_coco_json(path)
    assert _kinds(issues) == ["label_polygon_points"] and "annotation id 2" in issues[0][1]
    assert [len(s) for s in rec.segments] == [2, 1, 1]  # several polygons per instance kept
    assert [len(s) for s in rec.amodal_segments] == [2, 1, 0]
    visible, amodal = record_masks(rec), record_masks(rec, amodal=True)
    # polygons rasterise exactly as pycocotools (what COCO segm evaluation uses)
    coco_ref = mask_utils.decode(mask_utils.merge(mask_utils.frPyObjects(ref["polys"], 60, 80)))
    np.testing.assert_array_equal(visible[0], coco_ref.astype(bool))
    # RLE -> outer contours -> mask again
    blob, holed = ref["blob"].astype(bool), ref["holed"].astype(bool)
    assert _iou(amodal[0], blob) >= 0.95 and (amodal[0] == blob).all()
    np.testing.assert_array_equal(amodal[1], binary_fill_holes(holed))  # holes are filled
    assert amodal[1].sum() > holed.sum()
    assert (amodal[2] == visible[2]).all()  # no amodal_segmentation: the visible mask
    back = LabelRecord.from_dict(json.loads(json.dumps(rec.to_dict())))
    assert (record_masks(back, amodal=True) == amodal).all()


def test_rasterize_union_and_pixel_convention() -> None:
    a = np.array([[0.0, 0.0], [0.5, 0.0], [0.5, 0.5], [0.0, 0.5]])
    b = a + 0.25
    m = rasterize([a, b], (8, 8))
    assert m.dtype == bool and m.shape == (8, 8)
    assert m.sum() == 16 + 16 - 4 and m[:4, :4].all() and m[2:6, 2:6].all()
    assert not rasterize([], (5, 7)).any() and rasterize([], (5, 7)).shape == (5, 7)


def test_label_cache_round_trip_and_amodal_invalidation(tmp_path: Path) -> None:
    from .conftest import write_image

    img_dir, lab_dir = tmp_path / "images" / "train", tmp_path / "labels" / "train"
    amo_dir = tmp_path / "labels_amodal" / "train"
    for i in range(2):
        write_image(img_dir / f"{i}.png", 40, 40, seed=i)
        _write(lab_dir / f"{i}.txt", [f"0 {SQUARE}", "0 0.5 0.5 0.9 0.5 0.9 0.9"])
    _write(amo_dir / "0.txt", [f"0 {SQUARE}", "0 0.5 0.5 0.95 0.5 0.95 0.95"])
    recs, _, hit = scan_source(img_dir, nc=1)
    cached, _, hit2 = scan_source(img_dir, nc=1)
    assert not hit and hit2
    for a, b in zip(recs, cached):
        assert len(a.amodal_segments) == len(b.amodal_segments)
        for pa, pb in zip(a.amodal_segments, b.amodal_segments):
            np.testing.assert_allclose(pa[0], pb[0], atol=1e-6)
    assert len(cached[0].amodal_segments) == 2 and cached[1].amodal_segments == []
    np.testing.assert_allclose(cached[0].amodal_segments[1][0][1], [0.95, 0.5], atol=1e-6)
    _write(amo_dir / "1.txt", [f"0 {SQUARE}", f"0 {SQUARE}"])  # a new amodal file
    recs, _, hit = scan_source(img_dir, nc=1)
    assert not hit and len(recs[1].amodal_segments) == 2
    _write(amo_dir / "1.txt", [f"0 {SQUARE}"])  # edited: now a row-count mismatch
    st = os.stat(amo_dir / "1.txt")
    os.utime(amo_dir / "1.txt", ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    recs, rep, hit = scan_source(img_dir, nc=1)
    assert not hit and recs[1].amodal_segments == [] and rep.counts["amodal_count_mismatch"] == 1
    (amo_dir / "0.txt").unlink()
    recs, _, hit = scan_source(img_dir, nc=1)
    assert not hit and recs[0].amodal_segments == []


def _regular(cx: float, cy: float, rx: float, ry: float, k: int, phase: float) -> np.ndarray:
    t = phase + np.linspace(0, 2 * np.pi, k, endpoint=False)
    return np.stack([cx + rx * np.cos(t), cy + ry * np.sin(t)], 1).astype(np.float32)


def _fruit_records(tmp_path: Path, n_images: int = 4, size: int = 128) -> list[LabelRecord]:
    """Images whose fruit (one colour per class) are half hidden by a leaf; the amodal label is
    the union of the visible polygon and the hidden part, so amodal ⊇ visible pixel for pixel."""
    rng = np.random.default_rng(0)
    records = []
    for i in range(n_images):
        h, w = (size, size) if i % 2 == 0 else (size * 3 // 4, size)
        img = np.full((h, w, 3), 90, np.uint8)
        cls, boxes, segs, amodal = [], [], [], []
        for j, (cx, cy) in enumerate([(0.28, 0.3), (0.7, 0.35), (0.45, 0.72)]):
            vis = _regular(cx, cy, 0.14, 0.12, int(rng.integers(5, 9)), rng.uniform(0, 3))
            hidden = np.array([[cx, cy - 0.1], [cx + 0.2, cy - 0.1], [cx + 0.2, cy + 0.1],
                               [cx, cy + 0.1]], np.float32)  # fmt: skip
            c = (i + j) % len(COLOURS)
            img[rasterize([hidden], (h, w), "yolo")] = LEAF  # these records are YOLO labels
            img[rasterize([vis], (h, w), "yolo")] = COLOURS[c]
            lo, hi = vis.min(0), vis.max(0)
            cls.append(c)
            boxes.append([*(lo + hi) / 2, *(hi - lo)])
            segs.append([vis])
            amodal.append([vis, hidden])
        path = tmp_path / f"f{i}.png"
        cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        records.append(
            LabelRecord(
                str(path), (h, w), np.array(cls, np.int64), np.array(boxes, np.float32), segs,
                np.zeros(len(cls), bool), None, amodal_segments=amodal,
            )
        )  # fmt: skip
    return records


def _pixel_boxes(item: dict) -> np.ndarray:
    h, w = item["img"].shape[1:]
    cx, cy, bw, bh = item["bboxes"].numpy().T
    return np.stack([(cx - bw / 2) * w, (cy - bh / 2) * h, (cx + bw / 2) * w, (cy + bh / 2) * h], 1)


@pytest.mark.parametrize("mosaic", [1.0, 0.0])
def test_masks_move_with_boxes_and_image(tmp_path: Path, mosaic: float) -> None:
    records = _fruit_records(tmp_path)
    augment = {**NO_PHOTOMETRIC, "mosaic": mosaic, "degrees": 15.0, "shear": 5.0,
               "translate": 0.2, "scale": 0.4, "fliplr": 0.5, "flipud": 0.5}  # fmt: skip
    ds = YoloDataset(records, dict(enumerate("abcde")), imgsz=128, augment=augment,
                     training=True, use_amodal=True, mask_ratio=1)  # fmt: skip
    assert ds.use_masks  # use_amodal implies visible masks
    for index in range(len(ds)):  # before augmentation: amodal ⊇ visible
        smp, _ = ds.load_sample(index)
        assert all(((v > 0) <= (a > 0)).all() for v, a in zip(smp.masks, smp.amodal))
    checked = 0
    for epoch in range(3):
        ds.set_epoch(epoch)
        for index in range(len(ds)):
            item = ds[index]
            masks, amodal = item["masks"].numpy(), item["amodal_masks"].numpy()
            n = len(item["cls"])
            assert masks.shape == amodal.shape == (n, 128, 128) and item["index"] == index
            if not n:
                continue
            np.testing.assert_allclose(masks_to_boxes(list(masks)), _pixel_boxes(item), atol=1)
            assert (masks <= amodal).all()  # amodal ⊇ visible survives the transform
            img = item["img"].numpy().transpose(1, 2, 0).astype(int)
            for m, c in zip(masks.astype(bool), item["cls"].long().tolist()):
                if m.sum() >= 30:  # the masked pixels show that fruit's colour
                    dist = np.abs(img[m] - np.array(COLOURS[c])).sum(1)
                    assert (dist < 90).mean() > 0.8
                    checked += 1
    assert checked >= 20


def test_instance_whose_visible_mask_vanishes_is_dropped_with_its_amodal(tmp_path: Path) -> None:
    records = _fruit_records(tmp_path, n_images=1)
    ds = YoloDataset(records, dict(enumerate("abcde")), imgsz=128, training=True,
                     augment={**NO_PHOTOMETRIC, "mosaic": 0.0, "scale": 0.0, "translate": 0.0,
                              "fliplr": 1.0}, use_amodal=True, mask_ratio=1)  # fmt: skip
    smp, _ = ds.load_sample(0)
    smp.masks[1][:] = 0  # visible part gone (its box and amodal mask remain)
    out = ds._apply(ds.tf_single, smp, np.random.default_rng(0))
    assert len(out.cls) == len(out.masks) == len(out.amodal) == 2
    np.testing.assert_array_equal(out.cls, smp.cls[[0, 2]])
    np.testing.assert_array_equal(out.amodal[1], smp.amodal[2][:, ::-1])  # flipped, aligned


def test_overlapping_masks_kept_per_instance_and_collated(tmp_path: Path) -> None:
    from .conftest import write_image

    write_image(tmp_path / "o.png", 64, 64)
    a = np.array([[0.1, 0.1], [0.6, 0.1], [0.6, 0.6], [0.1, 0.6]], np.float32)
    b = np.array([[0.4, 0.4], [0.9, 0.4], [0.9, 0.9], [0.4, 0.9]], np.float32)
    rec = LabelRecord(str(tmp_path / "o.png"), (64, 64), np.array([0, 0]),
                      np.array([[0.35, 0.35, 0.5, 0.5], [0.65, 0.65, 0.5, 0.5]], np.float32),
                      [[a], [b]], np.zeros(2, bool))  # fmt: skip
    ds = YoloDataset([rec, rec], {0: "a"}, imgsz=64, use_masks=True, mask_ratio=1)
    item = ds[1]
    m = item["masks"].numpy().astype(bool)
    assert (m[0] & m[1]).sum() == 14 * 14  # the shared square (fillPoly) survives in both masks
    np.testing.assert_array_equal(m, record_masks(rec))
    assert item["amodal_masks"] is None
    batch = collate([ds[0], ds[1]])
    assert batch["masks"].shape == (4, 64, 64) and batch["indices"] == [0, 1]
    assert batch["amodal_masks"] is None and len(batch["targets"]) == 4


def _reference_index_map(masks: np.ndarray) -> np.ndarray:
    """Per pixel: the smallest instance covering it (ties: the later one), 1-based."""
    n = len(masks)
    areas = masks.reshape(n, -1).sum(1)
    key = np.where(masks, areas[:, None, None] * (n + 1) - np.arange(n)[:, None, None], np.inf)
    best = key.argmin(0) + 1
    return np.where(masks.any(0), best, 0)


def test_overlap_index_map_matches_reference() -> None:
    rng = np.random.default_rng(1)
    masks = np.zeros((6, 40, 50), bool)
    for k in range(6):
        x, y = rng.integers(0, 35, 2)
        s = int(rng.integers(4, 20))
        masks[k, y : y + s, x : x + s] = True
    masks[5] = masks[4]  # equal areas: the later instance on top
    out = overlap_index_map(masks)
    assert out.dtype == np.uint8
    np.testing.assert_array_equal(out, _reference_index_map(masks))
    assert overlap_index_map(np.zeros((300, 4, 4), bool)).dtype == np.int32


def test_overlap_index_map_matches_ultralytics() -> None:
    utils = pytest.importorskip("ultralytics.data.utils")
    rng = np.random.default_rng(2)
    segs = [_regular(*rng.uniform(20, 60, 2), *rng.uniform(6, 25, 2), 12, 0.0) for _ in range(5)]
    theirs, order = utils.polygons2masks_overlap((80, 80), segs, downsample_ratio=4)
    single = np.stack([utils.polygon2mask((80, 80), [s.reshape(-1)], downsample_ratio=4)
                       for s in segs])  # fmt: skip
    assert len(set(single.reshape(5, -1).sum(1).tolist())) == 5  # no area ties
    remap = np.concatenate([[0], np.asarray(order) + 1])  # their sorted ranks -> our ids
    np.testing.assert_array_equal(overlap_index_map(single), remap[theirs])


def test_overlap_mask_dataset_and_collate(tmp_path: Path) -> None:
    records = _fruit_records(tmp_path, n_images=2)
    common = {"imgsz": 128, "training": True, "augment": NO_PHOTOMETRIC, "mask_ratio": 4}
    per_instance = YoloDataset(records, dict(enumerate("abcde")), use_masks=True, **common)
    overlap = YoloDataset(records, dict(enumerate("abcde")), use_masks=True, overlap_mask=True,
                          use_amodal=True, **common)  # fmt: skip
    items = [overlap[i] for i in range(2)]
    for i, item in enumerate(items):
        ref = per_instance[i]  # same seed, epoch and index: the same augmentation
        assert item["masks"].shape == (32, 32) and torch.equal(item["bboxes"], ref["bboxes"])
        want = _reference_index_map(ref["masks"].numpy().astype(bool))
        np.testing.assert_array_equal(item["masks"].numpy(), want)
        assert item["amodal_masks"].shape == (len(item["cls"]), 32, 32)  # still per instance
    batch = collate(items)
    n = sum(len(it["cls"]) for it in items)
    assert batch["masks"].shape == (2, 32, 32) and batch["amodal_masks"].shape == (n, 32, 32)
    assert batch["masks"].max() <= max(len(it["cls"]) for it in items)


def test_statistics_count_polygons(tmp_path: Path) -> None:
    from fruitnet.data.stats import format_statistics

    text = format_statistics(_fruit_records(tmp_path, n_images=2), dict(enumerate("abcde")))
    assert "instances with a polygon: 6, with an amodal polygon: 6" in text


def test_yolo_and_coco_conventions_differ_by_the_edge_pixels() -> None:
    """YOLO rows are pixel indices filled by cv2.fillPoly (edges in, as Ultralytics); COCO
    polygons are continuous coordinates filled by pycocotools (pixel centres inside)."""
    square = np.array([[2, 2], [6, 2], [6, 6], [2, 6]], np.float64) / 10
    yolo, coco = rasterize([square], (10, 10), "yolo"), rasterize([square], (10, 10), "coco")
    assert yolo.sum() == 5 * 5 and yolo[2:7, 2:7].all()  # pixels 2..6
    assert coco.sum() == 4 * 4 and coco[2:6, 2:6].all()  # pixels whose centre is in [2, 6)
    with pytest.raises(ValueError, match="convention"):
        rasterize([square], (10, 10), "voc")
