"""Detections with masks (validation, select, RLE records) and mask drawing (no model needed)."""

from __future__ import annotations

import numpy as np
import pytest
from pycocotools import mask as mask_utils

from fruitnet.plots.masks import draw_dashed_contour, draw_masks
from fruitnet.structures.detections import Detections, encode_rle

H, W = 30, 40


def _dets(n: int = 3, amodal: bool = True) -> Detections:
    masks = np.zeros((n, H, W), bool)
    for i in range(n):
        masks[i, 2 + i : 10 + 2 * i, 3 + 4 * i : 12 + 5 * i] = True
    amodal_masks = np.zeros_like(masks)
    amodal_masks[:, 1:20, 1:30] = True
    boxes = np.tile([[0, 0, 20, 20]], (n, 1)) + np.arange(n)[:, None]
    return Detections(boxes, np.linspace(0.9, 0.5, n), np.arange(n) % 2, {0: "apple", 1: "leaf"},
                      masks, (H, W), amodal_masks if amodal else None)  # fmt: skip


def test_masks_are_validated():
    det = _dets()
    with pytest.raises(ValueError, match=r"masks of shape \(2, 30, 40\) for 3 boxes"):
        Detections(det.boxes, det.scores, det.classes, masks=det.masks[:2], image_shape=(H, W))
    with pytest.raises(ValueError, match="the image is 30x41"):
        Detections(det.boxes, det.scores, det.classes, masks=det.masks, image_shape=(H, W + 1))
    with pytest.raises(ValueError, match="without \\(visible\\) masks"):
        Detections(det.boxes, det.scores, det.classes, image_shape=(H, W),
                   amodal_masks=det.amodal_masks)  # fmt: skip
    with pytest.raises(ValueError, match="same shape"):
        Detections(det.boxes, det.scores, det.classes, masks=det.masks, image_shape=(0, 0),
                   amodal_masks=det.amodal_masks[:, :, :-1])  # fmt: skip
    as_uint8 = Detections(det.boxes, det.scores, det.classes, masks=det.masks.astype(np.uint8))
    assert as_uint8.masks.dtype == bool and (as_uint8.masks == det.masks).all()


def test_select_keeps_masks_aligned():
    det = _dets()
    for keep in (np.array([2, 0]), np.array([True, False, True])):
        sub = det.select(keep)
        rows = np.flatnonzero(keep) if keep.dtype == bool else keep
        np.testing.assert_array_equal(sub.masks, det.masks[rows])
        np.testing.assert_array_equal(sub.amodal_masks, det.amodal_masks[rows])
        np.testing.assert_array_equal(sub.scores, det.scores[rows])
        assert sub.image_shape == (H, W)
    empty = det.select(np.zeros(3, bool))
    assert len(empty) == 0 and empty.masks.shape == (0, H, W)


def test_rle_records_decode_to_the_masks():
    det = _dets()
    assert "mask" not in det.to_records()[0]
    records = det.to_records(rle=True)
    assert [r["class_name"] for r in records] == ["apple", "leaf", "apple"]
    for i, rec in enumerate(records):
        assert rec["mask"]["size"] == [H, W] and isinstance(rec["mask"]["counts"], str)
        rle = {"size": rec["mask"]["size"], "counts": rec["mask"]["counts"].encode()}
        np.testing.assert_array_equal(mask_utils.decode(rle).astype(bool), det.masks[i])
        amodal = {"size": [H, W], "counts": rec["amodal_mask"]["counts"].encode()}
        np.testing.assert_array_equal(mask_utils.decode(amodal).astype(bool), det.amodal_masks[i])
    assert "amodal_mask" not in _dets(amodal=False).to_records(rle=True)[0]
    assert encode_rle(np.zeros((0, H, W), bool)) == []


def test_draw_masks_fills_outlines_and_dashes():
    img = np.full((H, W, 3), 200, np.uint8)
    masks = np.zeros((1, H, W), bool)
    masks[0, 8:22, 10:30] = True
    amodal = np.zeros_like(masks)
    amodal[0, 3:27, 5:35] = True
    out = draw_masks(img, masks, [(0, 0, 255)], alpha=0.5, amodal_masks=amodal)
    assert (img == 200).all()  # the input is not drawn on
    np.testing.assert_array_equal(out[15, 20], [100, 100, 228])  # blended fill inside
    np.testing.assert_array_equal(out[0, 0], [200, 200, 200])  # untouched outside everything
    # solid outline: every boundary pixel of the visible mask is drawn (differs from the fill)
    edge = np.zeros((H, W), bool)
    edge[8, 10:30] = edge[21, 10:30] = edge[8:22, 10] = edge[8:22, 29] = True
    drawn = (out != np.where(masks[0, ..., None], [100, 100, 228], 200)).any(-1)
    assert drawn[edge].mean() > 0.9
    # dashed amodal outline: part of its boundary drawn, with gaps
    amodal_edge = np.zeros((H, W), bool)
    amodal_edge[3, 6:34] = True
    frac = drawn[amodal_edge].mean()
    assert 0.3 < frac < 0.9, frac


def test_dashed_contour_has_gaps_and_draw_masks_refuses_bad_sizes():
    img = np.zeros((20, 60, 3), np.uint8)
    line = np.stack([np.arange(5, 55), np.full(50, 10)], 1)
    draw_dashed_contour(img, line, (255, 255, 255), dash=5, gap=5)
    row = img[10, 5:55, 0] > 0
    assert 0.4 < row.mean() < 0.75 and not row.all()
    with pytest.raises(ValueError, match="do not match the 20x60 image"):
        draw_masks(img, np.zeros((1, 20, 59), bool), [(0, 0, 0)])
    with pytest.raises(ValueError, match="1 colours for 2 masks"):
        draw_masks(img, np.zeros((2, 20, 60), bool), [(0, 0, 0)])


def test_draw_masks_with_no_masks_returns_the_image() -> None:
    from fruitnet.plots.masks import draw_masks

    img = np.full((8, 10, 3), 7, np.uint8)
    out = draw_masks(img, np.zeros((0, 8, 10), bool), [])
    assert out is not img and (out == img).all()
