"""The synthetic orchard's segmentation labels: polygons that fill back to the masks, amodal rows
line for line, COCO json, the seg default dataset and its data names; box labels unchanged."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from fruitnet.data import generate_dataset
from fruitnet.data.config import data_names, resolve_data
from fruitnet.data.formats import read_coco_json, read_yolo_label
from fruitnet.data.synthetic import decode_rle, ensure_default_dataset
from fruitnet.data.synthetic import default as default_mod
from fruitnet.data.synthetic.polygons import (
    fill_iou,
    join_pieces,
    mask_pieces,
    normalised_strings,
)
from fruitnet.errors import DataConfigError

#: sha256 of the box labels written before segmentation support existed (see _tree_hash).
BOX_LABEL_HASHES = {
    ("apple", 0, 6, 3, 160): "45b65b973f91afc00458d5352a3bb7ab25d30b23abce4981735ff8cf23bb9b6d",
    ("tomato", 3, 4, 2, 128): "523467fe01c63b64af8c5a99b5e065a71383b8e8c060754b792c6d060299933f",
}


def _tree_hash(folder: Path) -> str:
    h = hashlib.sha256()
    for f in sorted(p for p in folder.rglob("*") if p.is_file()):
        h.update(str(f.relative_to(folder.parent)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def _rows(path: Path) -> list[list[float]]:
    return [list(map(float, r.split())) for r in path.read_text().splitlines()]


def _fill(rows_xy: list[np.ndarray], shape: tuple[int, int]) -> np.ndarray:
    """Ultralytics' way back: scale to pixels, truncate to int, cv2.fillPoly."""
    m = np.zeros(shape, np.uint8)
    cv2.fillPoly(m, [p.astype(np.int32) for p in rows_xy], 1)
    return m.astype(bool)


def _links(path: np.ndarray, pieces: list[np.ndarray], shape: tuple[int, int]) -> np.ndarray:
    """Pixels near the path's edges that jump from one piece to another."""
    owner = {tuple(v): i for i, p in enumerate(pieces) for v in p}
    m = np.zeros(shape, np.uint8)
    for a, b in zip(path[:-1], path[1:]):
        if owner[tuple(a)] != owner[tuple(b)]:
            cv2.line(m, tuple(map(int, a)), tuple(map(int, b)), 1, 1)
    return cv2.dilate(m, np.ones((3, 3), np.uint8)).astype(bool)


@pytest.fixture(scope="module")
def seg_pair(tmp_path_factory) -> tuple[Path, Path]:
    """The same frames as box and as segmentation datasets (apple, seed 0, 6 + 3 at 160 px)."""
    out = tmp_path_factory.mktemp("seg")
    box = generate_dataset(out / "box", 6, 3, 160, seed=0, workers=1).parent
    seg = generate_dataset(out / "seg", 6, 3, 160, seed=0, workers=2, segments=True).parent
    return box, seg


@pytest.mark.parametrize("spec", list(BOX_LABEL_HASHES))
def test_box_labels_unchanged(spec: tuple, tmp_path: Path, seg_pair) -> None:
    kind, seed, train, val, imgsz = spec
    if spec == ("apple", 0, 6, 3, 160):
        out = seg_pair[0]
    else:
        out = generate_dataset(tmp_path, train, val, imgsz, seed, kind, workers=1).parent
    assert _tree_hash(out / "labels") == BOX_LABEL_HASHES[spec]
    meta = yaml.safe_load((out / "data.yaml").read_text())["synthetic"]
    assert "segments" not in meta and not (out / "labels_amodal").exists()


def test_seg_dataset_same_frames(seg_pair) -> None:
    box, seg = seg_pair
    for sub in ("images", "depth", "gt"):
        for f in sorted((box / sub).rglob("*.*")):
            assert f.read_bytes() == (seg / f.relative_to(box)).read_bytes(), f
    meta = yaml.safe_load((seg / "data.yaml").read_text())
    assert meta["synthetic"]["segments"] is True and meta["synthetic"]["seg_revision"] >= 1
    assert meta["names"] == {0: "apple"} and meta["train"] == "images/train"


def test_polygon_rows_fill_back_to_masks(seg_pair) -> None:
    _, seg = seg_pair
    n_multi = n_rows = 0
    for gt_file in sorted((seg / "gt").rglob("*.json")):
        gt = json.loads(gt_file.read_text())
        split, stem = gt_file.parent.name, gt_file.stem
        size = np.array([gt["width"], gt["height"]])
        vis_rows = _rows(seg / "labels" / split / f"{stem}.txt")
        amo_rows = _rows(seg / "labels_amodal" / split / f"{stem}.txt")
        labeled = [o for o in gt["objects"] if o["labeled"]]
        assert len(vis_rows) == len(amo_rows) == len(labeled)
        for vr, ar, o in zip(vis_rows, amo_rows, labeled):
            n_rows += 1
            assert vr[0] == ar[0] == o["class_id"]
            assert len(vr) >= 7 and len(vr) % 2 == 1 and len(ar) >= 7 and len(ar) % 2 == 1
            vis, amo = decode_rle(o["visible_mask"]), decode_rle(o["amodal_mask"])
            pieces = mask_pieces(vis)
            joined = np.array(vr[1:]).reshape(-1, 2) * size
            # the six-decimal numbers truncate back to the exact pixel vertices
            np.testing.assert_array_equal(joined.astype(np.int32), join_pieces(pieces))
            filled = _fill([joined], vis.shape)
            assert fill_iou(pieces, vis) >= 0.95
            if len(pieces) == 1:
                assert fill_iou([joined.astype(np.int32)], vis) >= 0.95
            else:  # the links add a one-pixel line each, they take nothing away
                n_multi += 1
                own = _fill(pieces, vis.shape)
                assert not (own & ~filled).any()
                assert not (filled & ~own & ~_links(join_pieces(pieces), pieces, vis.shape)).any()
            amodal = _fill([np.array(ar[1:]).reshape(-1, 2) * size], amo.shape)
            assert (amodal & amo).sum() / (amodal | amo).sum() >= 0.95
            assert (filled & amodal).sum() >= 0.85 * filled.sum()  # the same instance
    assert n_rows >= 30


def test_coco_json(seg_pair) -> None:
    from pycocotools.coco import COCO

    _, seg = seg_pair
    path = seg / "annotations" / "instances_train.json"
    data = json.loads(path.read_text())
    assert data["categories"] == [{"id": 1, "name": "apple", "supercategory": "apple"}]
    assert [im["file_name"] for im in data["images"]] == [
        f"images/train/{i:06d}.jpg" for i in range(6)
    ]
    coco = COCO(str(path))
    records, issues = read_coco_json(path, names={0: "apple"})
    assert not issues and len(records) == 6
    for im, rec in zip(data["images"], records):
        assert Path(rec.im_file) == (seg / im["file_name"]).resolve()
        stem = Path(im["file_name"]).stem
        gt = json.loads((seg / "gt/train" / f"{stem}.json").read_text())
        labeled = [o for o in gt["objects"] if o["labeled"]]
        anns = coco.loadAnns(coco.getAnnIds(imgIds=im["id"]))
        assert len(anns) == len(labeled) == len(rec)
        yolo, _ = read_yolo_label(
            seg / "labels/train" / f"{stem}.txt",
            rec.im_file,
            (im["height"], im["width"]),
            1,
        )
        assert len(yolo.segments) == len(labeled)
        for ann, o in zip(anns, labeled):
            vis = decode_rle(o["visible_mask"])
            x1, y1, x2, y2 = o["visible_box"]
            assert ann["bbox"] == [x1, y1, x2 - x1, y2 - y1] and ann["area"] == vis.sum()
            assert ann["object_id"] == o["id"] and ann["cultivar"] == o["cultivar"]
            assert ann["iscrowd"] == 0 and ann["amodal_area"] == decode_rle(o["amodal_mask"]).sum()
            # COCO masks are exact RLE: pycocotools decodes them to the generator's masks
            np.testing.assert_array_equal(coco.annToMask(ann).astype(bool), vis)
            amodal = {**ann, "segmentation": ann["amodal_segmentation"]}
            np.testing.assert_array_equal(
                coco.annToMask(amodal).astype(bool), decode_rle(o["amodal_mask"])
            )


def test_join_pieces_keeps_every_piece() -> None:
    canvas = np.zeros((60, 80), np.uint8)
    cv2.circle(canvas, (15, 15), 9, 1, -1)
    cv2.rectangle(canvas, (40, 5), (70, 20), 1, -1)
    cv2.circle(canvas, (30, 45), 10, 1, -1)
    mask = canvas.astype(bool)
    pieces = mask_pieces(mask)
    assert len(pieces) == 3 and len(pieces[0]) >= 3
    joined = join_pieces(pieces)
    # every vertex of every piece is on the path, and the path is closed
    assert {tuple(v) for p in pieces for v in p} == {tuple(v) for v in joined}
    np.testing.assert_array_equal(joined[0], joined[-1])
    own, filled = _fill(pieces, mask.shape), _fill([joined], mask.shape)
    assert (
        not (own & ~filled).any()
        and (filled & ~own & ~_links(joined, pieces, mask.shape)).sum() == 0
    )
    assert _links(joined, pieces, mask.shape).any()
    assert fill_iou(pieces, mask) >= 0.95 and fill_iou([joined], mask) >= 0.9
    assert join_pieces(pieces[:1]) is pieces[0]
    assert mask_pieces(np.zeros((5, 5), bool)) == []


@pytest.mark.parametrize("size", [64, 128, 160, 320, 480, 640, 1280])
def test_normalised_strings_read_back(size: int) -> None:
    p = np.stack([np.arange(size), np.arange(size)[::-1]], 1)
    v = np.array(list(map(float, normalised_strings(p, size, size)))).reshape(-1, 2)
    assert ((v >= 0) & (v < 1)).all() and (np.abs(v - p / size) <= 2e-6).all()
    np.testing.assert_array_equal((v * size).astype(np.int64), p)
    v32 = v.astype(np.float32) * np.float32(size)
    np.testing.assert_array_equal(v32.astype(np.int64), p)


def test_ultralytics_rasterises_rows_like_cv2(seg_pair) -> None:
    utils = pytest.importorskip("ultralytics.data.utils")
    _, seg = seg_pair
    rows = _rows(seg / "labels/val/000000.txt")
    for row in rows:
        xy = np.array(row[1:], np.float32).reshape(-1, 2) * 160
        ours = _fill([xy], (160, 160))
        theirs = utils.polygon2mask((160, 160), [xy.reshape(-1)], color=1, downsample_ratio=1)
        np.testing.assert_array_equal(theirs.astype(bool), ours)


def test_cultivars_and_colour(tmp_path: Path) -> None:
    """All three apple colours occur; a red-hue rule cannot stand in for green/yellow masks."""
    out = generate_dataset(tmp_path, 24, 6, 128, seed=0, workers=1, segments=True).parent
    hues: dict[str, list[np.ndarray]] = {"red": [], "green": [], "yellow": []}
    for gt_file in sorted((out / "gt").rglob("*.json")):
        gt = json.loads(gt_file.read_text())
        hsv = cv2.cvtColor(cv2.imread(str(out / gt["image"])), cv2.COLOR_BGR2HSV)
        for o in gt["objects"]:
            assert o["cultivar"] in hues
            if o["labeled"]:
                hues[o["cultivar"]].append(hsv[..., 0][decode_rle(o["visible_mask"])])
    counts = {k: len(v) for k, v in hues.items()}
    total = sum(counts.values())
    assert total >= 100 and all(c >= 0.1 * total for c in counts.values()), counts
    assert counts["red"] > max(counts["green"], counts["yellow"])

    def from_red(h: np.ndarray) -> np.ndarray:  # circular distance to hue 0 (OpenCV 0..180)
        h = h.astype(np.int64)
        return np.minimum(h, 180 - h)

    red = from_red(np.concatenate(hues["red"]))
    width = np.percentile(red, 80)  # the red-hue rule that covers 80 % of red fruit pixels
    for name in ("green", "yellow"):
        covered = (from_red(np.concatenate(hues[name])) <= width).mean()
        assert covered < 0.2, (name, covered)


def test_tomato_cultivar_is_none(tmp_path: Path) -> None:
    out = generate_dataset(tmp_path, 2, 0, 96, seed=1, kind="tomato", workers=1, segments=True)
    gt = json.loads((out.parent / "gt/train/000000.json").read_text())
    assert gt["objects"] and all(o["cultivar"] is None for o in gt["objects"])
    coco = json.loads((out.parent / "annotations/instances_train.json").read_text())
    assert [c["name"] for c in coco["categories"]] == ["tomato_ripe", "tomato_unripe", "calyx"]
    assert not (out.parent / "annotations/instances_val.json").exists()


def test_box_run_over_seg_run_removes_polygons(tmp_path: Path) -> None:
    generate_dataset(tmp_path, 2, 1, 64, seed=0, workers=1, segments=True)
    generate_dataset(tmp_path, 2, 1, 64, seed=0, workers=1)
    assert not list((tmp_path / "labels_amodal").rglob("*.txt"))
    assert not list((tmp_path / "annotations").glob("*.json"))
    assert all(len(r) == 5 for r in _rows(tmp_path / "labels/train/000000.txt"))


def test_default_seg_dataset_and_names(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(default_mod, "DEFAULT_SPEC", {"train": 3, "val": 2, "imgsz": 64, "seed": 0})
    monkeypatch.setenv("FRUITNET_HOME", str(tmp_path / "home"))
    monkeypatch.chdir(tmp_path)
    root = tmp_path / "home" / "datasets"
    seg = ensure_default_dataset(task="segment")
    assert seg == root / "orchard-apple-seg-v1" / "data.yaml"
    assert len(list((seg.parent / "labels_amodal" / "val").glob("*.txt"))) == 2
    assert not [p for p in root.iterdir() if p.name.startswith(".")]
    mtime = seg.stat().st_mtime_ns
    assert resolve_data("synthetic-seg") == seg and seg.stat().st_mtime_ns == mtime  # cached
    (seg.parent / "annotations" / "instances_val.json").unlink()  # incomplete -> regenerated
    assert ensure_default_dataset(kind="apple", task="segment") == seg
    assert seg.stat().st_mtime_ns != mtime
    assert (seg.parent / "annotations" / "instances_val.json").is_file()
    box = resolve_data("synthetic")
    assert box == resolve_data(None) == root / "orchard-apple-v1" / "data.yaml"
    for f in (box.parent / "images").rglob("*.jpg"):
        assert f.read_bytes() == (seg.parent / f.relative_to(box.parent)).read_bytes()
    assert "segments" not in yaml.safe_load(box.read_text())["synthetic"]
    assert data_names("synthetic-seg") == ["apple"]
    assert data_names("synthetic-tomato-seg") == ["tomato_ripe", "tomato_unripe", "calyx"]
    with pytest.raises(ValueError, match="task"):
        ensure_default_dataset(tmp_path / "x", task="segmentation")
    # an existing path of a name's spelling is a path
    (tmp_path / "synthetic-seg").write_text("train: a\n")
    assert resolve_data("synthetic-seg") == (tmp_path / "synthetic-seg").resolve()


def test_synthetic_mapping_segments(tmp_path: Path) -> None:
    spec = {"train": 2, "val": 1, "imgsz": 64, "seed": 2}
    a = resolve_data({"synthetic": {**spec, "segments": True}}, tmp_path)
    assert a == tmp_path / "apple-s2-2x1-64-seg" / "data.yaml"
    assert (a.parent / "labels_amodal" / "train" / "000001.txt").is_file()
    assert resolve_data({"synthetic": {**spec, "task": "segment"}}, tmp_path) == a
    b = resolve_data({"synthetic": spec}, tmp_path)
    assert (
        b == tmp_path / "apple-s2-2x1-64" / "data.yaml" and not (b.parent / "annotations").exists()
    )
    with pytest.raises(DataConfigError, match="segment"):
        resolve_data({"synthetic": {**spec, "segment": True}}, tmp_path)
    with pytest.raises(DataConfigError, match="task"):
        resolve_data({"synthetic": {**spec, "task": "pose"}}, tmp_path)


def test_synth_cli_segments(tmp_path: Path, capsys: pytest.CaptureFixture, load_tool) -> None:
    mod = load_tool("make_synthetic")
    args = ["--out", str(tmp_path / "o"), "--train", "2", "--val", "1", "--imgsz", "64"]
    assert mod.main([*args, "--workers", "1", "--segments"]) == 0
    assert "wrote 3 images with segment labels" in capsys.readouterr().out
    out = tmp_path / "o"
    assert yaml.safe_load((out / "data.yaml").read_text())["synthetic"]["segments"] is True
    assert (out / "annotations" / "instances_val.json").is_file()
    rows = _rows(out / "labels_amodal" / "val" / "000000.txt")
    assert len(rows) == len(_rows(out / "labels" / "val" / "000000.txt"))
