"""Geometric augmentation keeps boxes consistent with the pixels they describe.

Boxes are rasterised into masks; image, masks and boxes go through the same transform, and the
transformed boxes must equal the boxes of the transformed masks within 2 px.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from fruitnet.data import DEFAULT_AUGMENT, build_dataset, letterbox, load_data_config
from fruitnet.data.augment import build_transform, merge_augment, reseed
from fruitnet.data.dataset import masks_to_boxes
from fruitnet.data.mosaic import Sample, mosaic4

TOL = 2.0
OFF = {"hsv_h": 0, "hsv_s": 0, "hsv_v": 0, "translate": 0, "scale": 0, "fliplr": 0, "mosaic": 0}


def _sample(rng: np.random.Generator, h: int, w: int, n: int = 4) -> Sample:
    img = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    x1 = rng.integers(0, w - 20, n)
    y1 = rng.integers(0, h - 20, n)
    x2 = np.minimum(x1 + rng.integers(8, 60, n), w)
    y2 = np.minimum(y1 + rng.integers(8, 60, n), h)
    boxes = np.stack([x1, y1, x2, y2], 1).astype(np.float32)
    masks = []
    for b in boxes.astype(int):
        m = np.zeros((h, w), np.uint8)
        m[b[1] : b[3], b[0] : b[2]] = 1
        masks.append(m)
    return Sample(img, boxes, rng.integers(0, 3, n), masks)


def _check(boxes: np.ndarray, masks: list[np.ndarray]) -> None:
    """Boxes equal the masks' boxes; a rotated box cut by the border may only be larger.

    When the image border cuts a rotated rectangle, the clipped box of its corners keeps the
    extent of the part that was cut away (box-only augmentation cannot know better; with masks
    the dataset uses the tight mask box instead).
    """
    assert len(boxes) == len(masks)
    if not len(boxes):
        return
    h, w = masks[0].shape
    ref = masks_to_boxes(masks)
    assert (boxes[:, :2] <= ref[:, :2] + TOL).all() and (boxes[:, 2:] >= ref[:, 2:] - TOL).all()
    inside = ((ref[:, :2] > TOL) & (ref[:, 2:] < np.array([w, h]) - TOL)).all(1)
    np.testing.assert_allclose(boxes[inside], ref[inside], atol=TOL)


def _transform_and_check(transform, smp: Sample, rng: np.random.Generator) -> int:
    reseed(transform, rng)
    out = transform(image=smp.img, bboxes=smp.boxes, idx=np.arange(len(smp.boxes)), masks=smp.masks)
    kept = np.asarray(out["idx"], int)
    _check(np.asarray(out["bboxes"]).reshape(-1, 4), [out["masks"][i] for i in kept])
    return len(kept)


@pytest.mark.parametrize(
    "params",
    [
        {"fliplr": 1.0},
        {"flipud": 1.0},
        {"scale": 0.5},
        {"translate": 0.25},
        {"degrees": 15.0},
        {"shear": 5.0},
        {"degrees": 15.0, "scale": 0.5, "translate": 0.1, "fliplr": 0.5},
    ],
    ids=lambda p: "+".join(p),
)
def test_single_image_transforms(params: dict) -> None:
    hyp = merge_augment({**OFF, **params})
    transform = build_transform(hyp, 160, mosaic=False, photometric=False)
    rng = np.random.default_rng(0)
    kept = sum(_transform_and_check(transform, _sample(rng, 160, 160), rng) for _ in range(8))
    assert kept >= 16  # most boxes survive; the check ran on real boxes


def test_flip_moves_box_exactly() -> None:
    transform = build_transform(
        merge_augment({**OFF, "fliplr": 1.0}), 100, mosaic=False, photometric=False
    )
    smp = _sample(np.random.default_rng(1), 100, 100, 1)
    out = transform(image=smp.img, bboxes=smp.boxes, idx=[0])
    x1, y1, x2, y2 = smp.boxes[0]
    np.testing.assert_allclose(out["bboxes"][0], [100 - x2, y1, 100 - x1, y2], atol=1e-4)
    np.testing.assert_array_equal(out["image"], smp.img[:, ::-1])


def test_letterbox_boxes_and_ratio_pad() -> None:
    smp = _sample(np.random.default_rng(2), 120, 200)
    img, boxes, masks, ((rh, rw), (pw, ph)) = letterbox(smp.img, (160, 160), smp.boxes, smp.masks)
    assert img.shape == (160, 160, 3) and (rw, pw) == (0.8, 0.0) and ph == 32.0
    assert (img[:32] == 114).all() and (img[-32:] == 114).all()
    _check(boxes, masks)
    back = (boxes - [pw, ph, pw, ph]) / [rw, rh, rw, rh]  # ratio_pad maps back to pixels
    np.testing.assert_allclose(back, smp.boxes, atol=1e-3)


def test_mosaic_then_affine() -> None:
    rng = np.random.default_rng(3)
    s = 128
    hyp = merge_augment({**OFF, "mosaic": 1.0, "scale": 0.5, "translate": 0.1, "degrees": 10})
    transform = build_transform(hyp, s, mosaic=True, photometric=False)
    total = 0
    for _ in range(6):
        samples = [
            _sample(rng, int(rng.integers(64, s + 1)), int(rng.integers(64, s + 1)))
            for _ in range(4)
        ]
        mos = mosaic4(
            samples, s, (int(rng.uniform(s / 2, 1.5 * s)), int(rng.uniform(s / 2, 1.5 * s)))
        )
        assert mos.img.shape == (2 * s, 2 * s, 3) and len(mos.boxes) == 16
        boxes = np.clip(mos.boxes, 0, 2 * s)
        ok = (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
        _check(boxes[ok], [m for m, k in zip(mos.masks, ok) if k])
        mos = Sample(mos.img, boxes[ok], mos.cls[ok], [m for m, k in zip(mos.masks, ok) if k])
        total += _transform_and_check(transform, mos, rng)
        out = transform(image=mos.img, bboxes=mos.boxes, idx=np.arange(len(mos.boxes)))
        assert out["image"].shape == (s, s, 3)
    assert total >= 12


def test_dataset_boxes_match_coloured_rectangles(box_dataset: Path) -> None:
    """End to end: mosaic + affine + flips through YoloDataset, boxes vs. the drawn colours."""
    colours = [
        np.array(r[5:8])
        for rows in yaml.safe_load((box_dataset.parent / "boxes.yaml").read_text()).values()
        for r in rows
    ]
    aug = {
        "hsv_h": 0,
        "hsv_s": 0,
        "hsv_v": 0,
        "degrees": 10,
        "scale": 0.3,
        "translate": 0.1,
        "fliplr": 0.5,
        "flipud": 0.5,
        "mosaic": 0.7,
    }
    ds = build_dataset(
        load_data_config(box_dataset), "train", imgsz=128, augment=aug, training=True
    )
    checked = 0
    for epoch in range(3):
        ds.set_epoch(epoch)
        for i in range(len(ds)):
            item = ds[i]
            img = item["img"].numpy().transpose(1, 2, 0).astype(int)
            h, w = img.shape[:2]
            regions = []
            for c in colours:  # one region per connected blob (mosaic may repeat an image)
                m = (np.abs(img - c).sum(-1) < 60).astype(np.uint8)
                n, _, stats, _ = cv2.connectedComponentsWithStats(m)
                for x, y, bw_, bh_, area in stats[1:]:
                    if area >= 4:
                        regions.append([x, y, x + bw_, y + bh_])
            regions = np.array(regions).reshape(-1, 4)
            cx, cy, bw, bh = item["bboxes"].numpy().T
            boxes = np.stack(
                [(cx - bw / 2) * w, (cy - bh / 2) * h, (cx + bw / 2) * w, (cy + bh / 2) * h], 1
            )
            for b in boxes:
                # equal within 3 px; where the border cuts the rectangle the box may be larger
                cut = (regions[:, :2] <= 3).any(1) | (regions[:, 2:] >= [w - 3, h - 3]).any(1)
                err = np.abs(regions - b).max(1)
                contains = (b[:2] <= regions[:, :2] + 3).all(1) & (b[2:] >= regions[:, 2:] - 3).all(
                    1
                )
                assert ((err <= 3.0) | (cut & contains)).any(), (b, regions)
                checked += 1
    assert checked >= 20


def test_defaults_and_unknown_key() -> None:
    assert DEFAULT_AUGMENT["hsv_s"] == 0.7 and DEFAULT_AUGMENT["close_mosaic"] == 10
    with pytest.raises(ValueError, match="unknown augmentation key 'mosiac'"):
        merge_augment({"mosiac": 1.0})


@pytest.mark.parametrize(
    "key", ["gaussian_noise", "salt_pepper", "blur", "clahe", "brightness_contrast", "hsv"]
)
def test_photometric_set(key: str) -> None:
    hyp = merge_augment(
        {**OFF, **({"hsv_h": 0.015, "hsv_s": 0.7, "hsv_v": 0.4} if key == "hsv" else {key: 1.0})}
    )
    transform = build_transform(hyp, 64, mosaic=False)
    assert len(transform.transforms) == 1  # probability 0 leaves the others out
    img = np.random.default_rng(0).integers(30, 220, (64, 64, 3), dtype=np.uint8)
    img[16:48, 16:48] = (200, 40, 40)
    outs = []
    for _ in range(2):
        reseed(transform, np.random.default_rng(5))
        outs.append(transform(image=img)["image"])
    assert outs[0].dtype == np.uint8 and outs[0].shape == img.shape
    assert not np.array_equal(outs[0], img)
    np.testing.assert_array_equal(outs[0], outs[1])  # reseeded -> identical
    assert len(build_transform(merge_augment(OFF), 64, mosaic=False).transforms) == 0
