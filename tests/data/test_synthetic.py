"""The synthetic orchard: ground truth consistent with its own masks, labels and depth."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from fruitnet.data import ensure_default_dataset, generate_dataset, render_scene
from fruitnet.data.synthetic import decode_rle
from fruitnet.data.synthetic import default as default_mod
from fruitnet.data.synthetic.groundtruth import mask_box

KEYS = {
    "id",
    "class_id",
    "class_name",
    "kind",
    "labeled",
    "amodal_box",
    "visible_box",
    "visible_mask",
    "amodal_mask",
    "occlusion",
    "center_px",
    "radius_px",
    "diameter_px",
    "diameter_mm",
    "depth_mm",
    "center_cam_mm",
    "ripeness",
    "cultivar",
    "mean_rgb",
    "calyx_px",
    "calyx_visible",
    "calyx_cam_mm",
    "pose_vector_px",
    "pose_angle_deg",
    "pose_vector_cam_mm",
}


@pytest.mark.parametrize("kind", ["apple", "tomato"])
def test_ground_truth_self_consistent(kind: str) -> None:
    n_centre = 0
    for seed in range(4):
        image, depth, gt = render_scene(seed, 160, kind)
        assert image.shape == (160, 160, 3) and depth.dtype == np.uint16
        assert set(gt) == {"image", "depth", "width", "height", "camera", "objects"}
        fruits = [o for o in gt["objects"] if o["kind"] == "fruit"]
        assert 3 <= len(fruits) <= 12
        for o in gt["objects"]:
            assert set(o) == KEYS
            assert o["cultivar"] in (("red", "green", "yellow") if kind == "apple" else (None,))
            vis, amo = decode_rle(o["visible_mask"]), decode_rle(o["amodal_mask"])
            assert vis.shape == (160, 160) and not (vis & ~amo).any()
            assert o["occlusion"] == pytest.approx(1 - vis.sum() / amo.sum(), abs=1e-6)
            assert o["visible_box"] == mask_box(vis) and o["amodal_box"] == mask_box(amo)
            if o["labeled"]:
                assert vis.sum() >= 16 and vis.sum() >= 0.05 * amo.sum()
                assert np.allclose(o["mean_rgb"], image[vis].mean(0), atol=0.01)
            if o["kind"] != "fruit":
                continue
            r = o["diameter_mm"] / 2
            assert o["radius_px"] == pytest.approx(gt["camera"]["fx"] * r / o["depth_mm"], rel=1e-3)
            u, v = (int(round(c)) for c in o["center_px"])
            if 0 <= u < 160 and 0 <= v < 160 and vis[v, u]:
                # sphere surface at the centre pixel (the calyx patch sits 1 mm above it)
                assert abs(float(depth[v, u]) - (o["depth_mm"] - r)) <= 1.6
                n_centre += 1
            if kind == "tomato":
                dx, dy = o["pose_vector_px"]
                assert np.allclose(np.add(o["calyx_px"], [dx, dy]), o["center_px"], atol=2e-3)
                assert o["pose_angle_deg"] == pytest.approx(
                    np.degrees(np.arctan2(dy, dx)), abs=0.02
                )
                # the calyx is drawn on the visible hemisphere, off-centre on the disc
                off = np.hypot(dx, dy) / o["radius_px"]
                assert 0.2 < off < 0.8 and o["pose_vector_cam_mm"][2] > 0
            else:
                assert o["calyx_px"] is None and o["pose_vector_px"] is None
    assert n_centre >= 8


def test_background_depth_and_occluders() -> None:
    image, depth, gt = render_scene(11, 160, "apple")
    fruit_px = np.zeros((160, 160), bool)
    for o in gt["objects"]:
        fruit_px |= decode_rle(o["visible_mask"])
    assert depth.max() == 4000  # background far value
    assert depth[fruit_px].max() <= 1400  # fruit surface depths
    # an occluded fruit: what covers it is nearer than the fruit's surface there
    o = max(gt["objects"], key=lambda o: o["occlusion"] if o["occlusion"] < 1 else 0)
    hidden = decode_rle(o["amodal_mask"]) & ~decode_rle(o["visible_mask"])
    assert hidden.any() and (depth[hidden] < o["depth_mm"] + o["diameter_mm"] / 2).all()


def test_written_dataset_and_determinism(tmp_path: Path) -> None:
    a = generate_dataset(
        tmp_path / "a", train=4, val=2, imgsz=128, seed=5, kind="tomato", workers=1
    ).parent
    b = generate_dataset(
        tmp_path / "b", train=4, val=2, imgsz=128, seed=5, kind="tomato", workers=2
    ).parent
    data = yaml.safe_load((a / "data.yaml").read_text())
    assert data["names"] == {0: "tomato_ripe", 1: "tomato_unripe", 2: "calyx"}
    cam = json.loads((a / "camera.json").read_text())
    assert cam["dist"] == [0.0] * 5 and cam["width"] == 128
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert len([f for f in files if f.parts[0] == "images"]) == 6
    for f in files:  # byte-identical across worker counts
        assert (a / f).read_bytes() == (b / f).read_bytes(), f
    c = generate_dataset(
        tmp_path / "c", train=4, val=2, imgsz=128, seed=6, kind="tomato", workers=1
    ).parent
    assert (a / "labels/train/000000.txt").read_bytes() != (
        c / "labels/train/000000.txt"
    ).read_bytes()
    for gt_file in (a / "gt" / "train").glob("*.json"):
        gt = json.loads(gt_file.read_text())
        assert (a / gt["image"]).is_file() and (a / gt["depth"]).is_file()
        depth = cv2.imread(str(a / gt["depth"]), cv2.IMREAD_UNCHANGED)
        assert depth.dtype == np.uint16 and depth.shape == (128, 128)
        rows = [
            list(map(float, r.split()))
            for r in (a / "labels/train" / f"{gt_file.stem}.txt").read_text().splitlines()
        ]
        labeled = [o for o in gt["objects"] if o["labeled"]]
        assert len(rows) == len(labeled)
        for row, o in zip(rows, labeled):
            x1, y1, x2, y2 = mask_box(decode_rle(o["visible_mask"]))
            assert row[0] == o["class_id"]
            np.testing.assert_allclose(
                row[1:],
                [(x1 + x2) / 256, (y1 + y2) / 256, (x2 - x1) / 128, (y2 - y1) / 128],
                atol=1e-6,
            )


def test_ensure_default_dataset(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(default_mod, "DEFAULT_SPEC", {"train": 3, "val": 2, "imgsz": 64, "seed": 0})
    monkeypatch.setenv("FRUITNET_HOME", str(tmp_path / "home"))
    path = ensure_default_dataset()
    assert path == tmp_path / "home" / "datasets" / "orchard-apple-v1" / "data.yaml"
    mtime = path.stat().st_mtime_ns
    assert ensure_default_dataset() == path and path.stat().st_mtime_ns == mtime  # cached
    (path.parent / "labels" / "val" / "000001.txt").unlink()  # incomplete -> regenerated
    assert ensure_default_dataset() == path and path.stat().st_mtime_ns != mtime
    assert (path.parent / "labels" / "val" / "000001.txt").is_file()
    assert not [p for p in path.parent.parent.iterdir() if p.name.startswith(".")]
    # an interrupted generation leaves only a temp folder, never a complete-looking dataset
    calls = []

    def boom(out, **kw):
        calls.append(out)
        (Path(out) / "images").mkdir(parents=True)
        raise KeyboardInterrupt

    monkeypatch.setattr(default_mod, "generate_dataset", boom)
    with pytest.raises(KeyboardInterrupt):
        ensure_default_dataset(tmp_path / "other", kind="tomato")
    assert not (tmp_path / "other" / "orchard-tomato-v1").exists()
    assert calls and calls[0].name.startswith(".orchard-tomato-v1.tmp")


def test_make_synthetic_cli(tmp_path: Path, capsys: pytest.CaptureFixture, load_tool) -> None:
    mod = load_tool("make_synthetic")
    args = [
        "--out",
        str(tmp_path / "o"),
        "--train",
        "2",
        "--val",
        "1",
        "--imgsz",
        "64",
        "--seed",
        "1",
        "--kind",
        "tomato",
        "--workers",
        "1",
    ]
    assert mod.main(args) == 0
    assert "wrote 3 images" in capsys.readouterr().out
    data = yaml.safe_load((tmp_path / "o" / "data.yaml").read_text())
    assert data["names"][2] == "calyx" and data["synthetic"]["seed"] == 1
    assert len(list((tmp_path / "o" / "gt" / "val").glob("*.json"))) == 1


def test_calyx_ground_truth_agrees_in_2d_and_3d() -> None:
    """The calyx's camera point projects onto its drawn pixel, and the pose vectors agree."""
    _, _, gt = render_scene(3, 640, "tomato")
    cam = gt["camera"]
    fruits = [o for o in gt["objects"] if o["kind"] == "fruit" and o["calyx_px"]]
    assert fruits
    for o in fruits:
        x, y, z = o["calyx_cam_mm"]
        u, v = cam["fx"] * x / z + cam["cx"], cam["fy"] * y / z + cam["cy"]
        assert np.hypot(u - o["calyx_px"][0], v - o["calyx_px"][1]) < 0.01
        fx, fy, fz = o["center_cam_mm"]
        assert np.allclose(o["pose_vector_cam_mm"], [fx - x, fy - y, fz - z], atol=1e-2)
