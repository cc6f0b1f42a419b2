"""The direction dataset (contract B folders) and train_direction, on a synthetic fixture whose
label is learnable: a dark occluder disc on one side of a bright target, the best view away from it.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from fruitnet.active.dataset import DirectionDataset, load_samples, split_samples
from fruitnet.active.direction import DirectionPredictor, load_direction_checkpoint
from fruitnet.active.train import direction_metrics, train_direction
from fruitnet.errors import DataConfigError

pytestmark = pytest.mark.usefixtures("one_torch_thread")

#: Occluder side (x right, y down) of the views, in turn; (0, 0): no occluder, stay.
SIDES = [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (-1, -1), (1, -1), (-1, 1), (0, 0)]
TINY = {
    "imgsz": 64,
    "crop_scale": 3.0,
    "backbone": [[-1, 1, "Conv", [16, 3, 2]], [-1, 1, "Conv", [32, 3, 2]],
                 [-1, 1, "Conv", [64, 3, 2]]],
    "head": [[-1, 1, "GlobalAvgPool", []], [-1, 1, "DirectionHead", {"hidden": [64, 32]}]],
}  # fmt: skip


def steps_to(offset_mm, steps: int = 3, step_mm: float = 30.0) -> np.ndarray:
    """The contract-B label: steps of at most ±30 mm per axis summing to the offset."""
    remaining, out = np.asarray(offset_mm, np.float64), []
    for _ in range(steps):
        out.append(np.clip(remaining, -step_mm, step_mm))
        remaining = remaining - out[-1]
    return np.concatenate(out)


def write_dataset(root: Path, n: int = 90, size: int = 96, seed: int = 0) -> Path:
    """A contract-B dataset folder: a red target disc on a leaf-green, noisy background, a dark
    occluder disc overlapping it from one side, the label 60 mm to the other side."""
    (root / "images").mkdir(parents=True)
    (root / "labels").mkdir()
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:size, :size]
    for k in range(n):
        sx, sy = SIDES[k % len(SIDES)]
        img = np.clip(rng.normal((60, 120, 50), 18, (size, size, 3)), 0, 255).astype(np.uint8)
        r = rng.uniform(10, 15)
        cx, cy = size / 2 + rng.uniform(-12, 12, 2)
        target = (xx - cx) ** 2 + (yy - cy) ** 2 <= r * r
        img[target] = (230, 60, 40)
        visible = target.copy()
        if (sx, sy) != (0, 0):
            d = 1.1 * r / math.hypot(sx, sy)
            occluder = (xx - cx - sx * d) ** 2 + (yy - cy - sy * d) ** 2 <= (1.1 * r) ** 2
            img[occluder] = (20, 35, 20)
            visible &= ~occluder
        ys, xs = np.nonzero(visible)
        offset = [-60.0 * sx, -60.0 * sy, 0.0]
        name = f"{k:06d}"
        cv2.imwrite(str(root / "images" / f"{name}.png"), img[..., ::-1])
        label = {"image": f"images/{name}.png", "direction_mm": steps_to(offset).tolist(),
                 "best_offset_mm": offset,
                 "target_box": [int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1],
                 "target_amodal_box": [cx - r, cy - r, cx + r, cy + r], "occlusion": 0.0,
                 "scene_seed": k // 3, "target": 0}  # fmt: skip
        (root / "labels" / f"{name}.json").write_text(json.dumps(label))
    meta = {"version": 1, "n": n, "seed": seed, "image_size": size, "score": "visibility",
            "grid": {"shape": [5, 5, 3], "spacing_mm": 30.0}, "sim": {}}  # fmt: skip
    (root / "dataset.json").write_text(json.dumps(meta))
    return root


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("direction") / "data", n=135)


def edit_label(root: Path, name: str, **changes) -> Path:
    path = root / "labels" / f"{name}.json"
    label = json.loads(path.read_text())
    label.update(changes)
    path.write_text(json.dumps(label))
    return path


def test_samples_are_read_with_their_boxes_labels_and_scenes(dataset):
    data = load_samples(dataset)
    assert len(data) == 135 and data.grid.spacing_mm == 30.0
    s = data.samples[0]  # occluder on the right: go 60 mm left
    np.testing.assert_array_equal(s.label, [-30, 0, 0, -30, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(s.best_offset_mm, [-60, 0, 0])
    assert s.group == 0 and s.box is not None and s.box[2] > s.box[0]
    train, val = split_samples(data.samples, 0.2, seed=0)
    assert len(val) == 27 and sorted(train + val) == list(range(135))
    val_scenes = {data.samples[i].group for i in val}
    assert not val_scenes & {data.samples[i].group for i in train}  # whole scenes per side
    assert split_samples(data.samples, 0.2, seed=0) == (train, val)
    assert split_samples(data.samples, 0.2, seed=1) != (train, val)
    one_scene = [replace(s, group=7) for s in data.samples[:10]]
    assert [len(side) for side in split_samples(one_scene, 0.2)] == [8, 2]


def test_several_folders_are_one_dataset_on_one_grid(dataset, tmp_path):
    other = write_dataset(tmp_path / "other", n=9, seed=3)
    for k in range(9):  # scenes of another collection: other seeds
        edit_label(other, f"{k:06d}", scene_seed=1000 + k // 3)
    both = load_samples([dataset, other])
    assert len(both) == 135 + 9 and both.root == dataset
    assert both.meta["sources"] == [str(dataset), str(other)]
    assert [s.label_file for s in both.samples[135:]] == [
        s.label_file for s in load_samples(other).samples
    ]
    train, val = split_samples(both.samples, 0.2, seed=0)
    groups = {
        side: {both.samples[i].group for i in idx} for side, idx in (("t", train), ("v", val))
    }
    assert not groups["t"] & groups["v"] and len(train) + len(val) == 144
    meta = json.loads((other / "dataset.json").read_text())
    (other / "dataset.json").write_text(json.dumps({**meta, "grid": {"shape": [3, 3, 3]}}))
    with pytest.raises(DataConfigError, match="differs from .* only folders collected on one grid"):
        load_samples([dataset, other])
    with pytest.raises(DataConfigError, match="no dataset folder"):
        load_samples([])


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"direction_mm": [0.0] * 8}, r"000004\.json: 'direction_mm' has 8 numbers, expected 9"),
        ({"direction_mm": [float("nan")] + [0.0] * 8}, r"000004\.json: 'direction_mm' holds NaN"),
        ({"image": "images/missing.png"}, r"000004\.json: image images/missing\.png not found"),
        ({"target_box": [10, 10, 5, 20]}, r"000004\.json: 'target_box' .* x2 < x1"),
        ({"best_offset_mm": "left"}, r"000004\.json: 'best_offset_mm' must be a list"),
    ],
)
def test_bad_labels_are_refused_naming_the_file(tmp_path, change, match):
    root = write_dataset(tmp_path / "data", n=6)
    edit_label(root, "000004", **change)
    with pytest.raises(DataConfigError, match=match):
        load_samples(root)


def test_empty_or_incomplete_folders_are_refused(tmp_path):
    with pytest.raises(DataConfigError, match="dataset folder not found"):
        load_samples(tmp_path / "nothing")
    (tmp_path / "labels").mkdir()
    with pytest.raises(DataConfigError, match=r"dataset\.json: not found"):
        load_samples(tmp_path)
    (tmp_path / "dataset.json").write_text(json.dumps({"version": 1}))
    with pytest.raises(DataConfigError, match="no label files"):
        load_samples(tmp_path)
    (tmp_path / "labels" / "1.json").write_text("{oops")
    with pytest.raises(DataConfigError, match=r"1\.json: invalid JSON"):
        load_samples(tmp_path)


def test_a_nan_visible_box_falls_back_to_the_amodal_box(tmp_path):
    root = write_dataset(tmp_path / "data", n=3)
    edit_label(root, "000001", target_box=[None, None, None, None])
    amodal = json.loads((root / "labels" / "000001.json").read_text())["target_amodal_box"]
    np.testing.assert_allclose(load_samples(root).samples[1].box, amodal)


def test_flipping_mirrors_the_crop_and_negates_x(dataset):
    samples = load_samples(dataset).samples[:9]
    plain = DirectionDataset(samples, 64, 3.0)
    flipped = DirectionDataset(samples, 64, 3.0, augment=True, jitter=0.0, flip=1.0)
    image, label, _ = plain[4]  # occluder down-right: go left and up
    f_image, f_label, _ = flipped[4]
    torch.testing.assert_close(f_image, image.flip(-1))
    np.testing.assert_allclose(label.numpy() * 30, [-30, -30, 0, -30, -30, 0, 0, 0, 0])
    np.testing.assert_allclose(f_label.numpy() * 30, [30, -30, 0, 30, -30, 0, 0, 0, 0])
    jittered = DirectionDataset(samples, 64, 3.0, augment=True, jitter=0.3, flip=0.0)
    j_image, j_label, _ = jittered[4]
    assert not torch.allclose(j_image, image) and torch.equal(j_label, label)
    assert float(j_image.min()) >= 0.0 and float(j_image.max()) <= 1.0


def test_metrics_cosine_and_best_view_hits():
    label = np.array([steps_to([-60, 0, 0]), steps_to([30, 30, 0]), steps_to([0, 0, 0])])
    best = np.array([[-60, 0, 0], [30, 30, 0], [0, 0, 0]], np.float64)
    m = direction_metrics(label, label, best)
    assert m["mse"] == 0 and m["cos1"] == pytest.approx(1.0) and m["hit"] == 1.0
    pred = label.copy()
    pred[0, :3] = [0, -20, 0]  # first step at 90°: cos 0; the sum lands at (-30, -20) → (-30, -30)
    pred[1] = steps_to([20, 50, 0])  # sums to (20, 50) → rounds to (30, 60): a miss
    m = direction_metrics(pred, label, best)
    cos_second = (20 * 30 + 30 * 30) / (math.hypot(20, 30) * math.hypot(30, 30))
    assert m["cos1"] == pytest.approx((0 + cos_second) / 2)  # the staying label has no direction
    assert m["hit"] == pytest.approx(1 / 3)
    assert m["rmse_mm"] == pytest.approx(math.sqrt(m["mse"]) * 30)


def test_a_few_epochs_beat_the_mean_label_and_write_the_run(dataset, tmp_path):
    run = train_direction(dataset, TINY, epochs=7, lr=3e-3, project=tmp_path / "runs",
                          name="tiny", workers=0, progress=False, seed=0)  # fmt: skip
    assert run == tmp_path / "runs" / "tiny"
    for name in ("weights/best.pt", "weights/last.pt", "results.csv", "config.yaml",
                 "loss.png", "results.png"):  # fmt: skip
        assert (run / name).is_file(), name
    with (run / "results.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 7 and list(rows[0])[:3] == ["epoch", "train/mse", "val/mse"]
    best = load_direction_checkpoint(run / "weights" / "best.pt")
    baseline = best["metrics"]["baseline_mse"]
    assert best["metrics"]["mse"] == pytest.approx(min(float(r["val/mse"]) for r in rows), 1e-5)
    assert best["metrics"]["mse"] < 0.5 * baseline  # learns where the occluder is
    assert best["metrics"]["cos1"] > 0.8
    assert (
        best["optimizer"] is None
        and load_direction_checkpoint(run / "weights" / "last.pt")["optimizer"]
    )  # noqa: E501
    # the predictor gives millimetres: the first move of a right-occluded view points left
    predictor = DirectionPredictor.from_checkpoint(run / "weights" / "best.pt")
    s = load_samples(dataset).samples[9]  # occluder right, like sample 0
    rgb = cv2.cvtColor(cv2.imread(str(s.image)), cv2.COLOR_BGR2RGB)
    assert predictor.predict(rgb, s.box)[0, 0] < -10


def test_training_is_reproducible_from_the_seed(dataset, tmp_path):
    kwargs = dict(epochs=1, lr=3e-3, project=tmp_path, workers=0, progress=False, seed=3)
    kwargs["plots"] = False
    runs = [train_direction(dataset, TINY, name=f"r{i}", **kwargs) for i in range(2)]
    tables = []
    for run in runs:
        with (run / "results.csv").open() as fh:
            tables.append([{k: v for k, v in r.items() if k != "time"} for r in csv.DictReader(fh)])
    assert tables[0] == tables[1]


def test_bad_settings_fail_before_a_run_folder_exists(dataset, tmp_path):
    with pytest.raises(ValueError, match="epochs must be a positive integer"):
        train_direction(dataset, TINY, epochs=0, project=tmp_path / "runs")
    with pytest.raises(DataConfigError):
        train_direction(tmp_path / "nothing", TINY, project=tmp_path / "runs")
    assert not (tmp_path / "runs").exists()
