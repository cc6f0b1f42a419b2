"""Mask assembly against the naive full-resolution path, box cropping and RLE round trips."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from pycocotools import mask as mask_utils

from fruitnet.data.letterbox import letterbox
from fruitnet.ops import crop_mask, masks_to_rle, process_masks, rle_to_masks


def naive_masks(protos, coeffs, boxes, input_hw, ori_shape, ratio_pad):
    """sigmoid(coeffs @ protos) -> bilinear to the input -> letterbox crop -> bilinear to the
    original -> crop to the original-pixel boxes -> > 0.5, all on full-size float masks."""
    (gain_h, gain_w), (pad_w, pad_h) = ratio_pad
    nm, hp, wp = protos.shape
    prob = torch.sigmoid(coeffs @ protos.reshape(nm, -1)).reshape(-1, hp, wp)
    prob = F.interpolate(prob[None], input_hw, mode="bilinear", align_corners=False)[0]
    top, left = round(pad_h - 0.1), round(pad_w - 0.1)
    nh, nw = round(ori_shape[0] * gain_h), round(ori_shape[1] * gain_w)
    prob = prob[:, top : top + nh, left : left + nw]
    prob = F.interpolate(prob[None], ori_shape, mode="bilinear", align_corners=False)[0]
    b = boxes.double().clone()
    b[:, [0, 2]] = ((b[:, [0, 2]] - pad_w) / gain_w).clamp(0, ori_shape[1])
    b[:, [1, 3]] = ((b[:, [1, 3]] - pad_h) / gain_h).clamp(0, ori_shape[0])
    return (crop_mask(prob, b) > 0.5).numpy()


def random_case(seed, ori_shape, imgsz=320, n=12, smooth=True):
    """Random prototypes (smooth or i.i.d. noise), coefficients, and boxes inside the image."""
    g = torch.Generator().manual_seed(seed)
    if smooth:
        coarse = torch.randn(1, 32, imgsz // 16, imgsz // 16, generator=g)
        protos = F.interpolate(coarse, (imgsz // 4, imgsz // 4), mode="bilinear")[0] * 2
    else:
        protos = torch.randn(32, imgsz // 4, imgsz // 4, generator=g)
    coeffs = torch.randn(n, 32, generator=g)
    image = np.zeros((*ori_shape, 3), dtype=np.uint8)
    ratio_pad = letterbox(image, imgsz)[3]
    (gain_h, gain_w), (pad_w, pad_h) = ratio_pad
    lo = torch.tensor([pad_w, pad_h])
    span = torch.tensor([ori_shape[1] * gain_w, ori_shape[0] * gain_h])
    wh = 4 + torch.rand(n, 2, generator=g) * span / 2
    xy = lo + torch.rand(n, 2, generator=g) * (span - wh)
    return protos, coeffs, torch.cat([xy, xy + wh], 1), (imgsz, imgsz), ratio_pad


def per_instance_iou(a, b):
    inter, union = (a & b).sum((1, 2)), (a | b).sum((1, 2))
    return np.where(union > 0, inter / np.maximum(union, 1), 1.0)


@pytest.mark.parametrize("ori_shape", [(320, 320), (240, 320), (333, 500), (500, 333), (90, 77)])
@pytest.mark.parametrize("smooth", [True, False])
def test_process_masks_equals_naive_path(ori_shape, smooth):
    torch.set_num_threads(1)
    for seed in range(2):
        protos, coeffs, boxes, input_hw, rp = random_case(seed, ori_shape, smooth=smooth)
        ref = naive_masks(protos, coeffs, boxes, input_hw, ori_shape, rp)
        ours = process_masks(protos, coeffs, boxes, input_hw, ori_shape, rp)
        assert ours.shape == (len(boxes), *ori_shape) and ours.dtype == bool
        assert ref.sum() > 0.05 * ref[0].size  # not a trivially empty comparison
        assert per_instance_iou(ours, ref).min() >= 0.99
        # ratio_pad=None is the same centred letterbox
        np.testing.assert_array_equal(
            process_masks(protos, coeffs, boxes, input_hw, ori_shape), ours
        )


def test_numpy_inputs_and_non_square_input():
    protos, coeffs, boxes, _, _ = random_case(3, (200, 300), imgsz=256)
    protos = F.interpolate(protos[None], (48, 64), mode="bilinear")[0]  # input 192 x 256
    rp = letterbox(np.zeros((200, 300, 3), np.uint8), (192, 256))[3]
    boxes = boxes * torch.tensor([1.0, 0.75, 1.0, 0.75])
    ref = naive_masks(protos, coeffs, boxes, (192, 256), (200, 300), rp)
    ours = process_masks(protos.numpy(), coeffs.numpy(), boxes.numpy(), (192, 256), (200, 300), rp)
    assert per_instance_iou(ours, ref).min() >= 0.99


def test_masks_are_cropped_to_boxes_and_degenerate_boxes_are_empty():
    protos = torch.full((1, 16, 16), 5.0)  # probability ~1 everywhere
    boxes = torch.tensor([[8.0, 4.0, 40.0, 20.0], [10.0, 10.0, 10.0, 30.0], [70, 70, 90, 90]])
    out = process_masks(protos, torch.ones(3, 1), boxes, (64, 64), (64, 64))
    expected = np.zeros((64, 64), dtype=bool)
    expected[4:20, 8:40] = True
    np.testing.assert_array_equal(out[0], expected)
    assert not out[1].any() and not out[2].any()  # zero width; outside the image
    # letterbox: 64 x 32 original in a 64 x 64 input, padded 16 px left and right, gain 1
    out = process_masks(protos, torch.ones(1, 1), torch.tensor([[0.0, 0, 64, 64]]), (64, 64),
                        (64, 32))  # fmt: skip
    assert out.shape == (1, 64, 32) and out.all()
    empty = process_masks(protos, torch.zeros(0, 1), torch.zeros(0, 4), (64, 64), (48, 40))
    assert empty.shape == (0, 48, 40) and empty.dtype == bool


def test_crop_mask_hand_values():
    masks = torch.ones(2, 4, 5)
    boxes = torch.tensor([[1.0, 0.0, 3.0, 2.0], [0.5, 1.5, 5.0, 4.0]])
    out = crop_mask(masks, boxes)
    assert out.dtype == torch.float32
    assert out[0].nonzero().tolist() == [[0, 1], [0, 2], [1, 1], [1, 2]]
    assert out[1].sum() == 2 * 4  # rows 2, 3 and columns 1..4
    bool_out = crop_mask(masks.bool(), boxes)
    assert bool_out.dtype == torch.bool and torch.equal(bool_out, out.bool())


def test_rle_round_trip_json_and_formats():
    rng = np.random.default_rng(0)
    masks = rng.random((3, 17, 23)) > 0.6
    masks[2] = False
    rles = masks_to_rle(masks)
    assert json.loads(json.dumps(rles)) == rles
    assert all(r["size"] == [17, 23] and isinstance(r["counts"], str) for r in rles)
    np.testing.assert_array_equal(rle_to_masks(rles, 17, 23), masks)
    assert mask_utils.area([{**r, "counts": r["counts"].encode()} for r in rles]).tolist() == (
        masks.sum((1, 2)).tolist()
    )
    np.testing.assert_array_equal(masks_to_rle(torch.from_numpy(masks)), rles)
    # bytes counts and uncompressed (list) counts decode the same
    raw = {"size": [17, 23], "counts": []}
    flat = masks[0].ravel(order="F").astype(np.int64)
    change = np.flatnonzero(np.diff(np.concatenate(([0], flat, [1 - flat[-1]]))))
    raw["counts"] = np.diff(np.concatenate(([0], change))).tolist()
    as_bytes = {"size": [17, 23], "counts": rles[0]["counts"].encode()}
    np.testing.assert_array_equal(rle_to_masks([raw, as_bytes], 17, 23), masks[[0, 0]])
    assert rle_to_masks([], 5, 6).shape == (0, 5, 6) and masks_to_rle(np.zeros((0, 5, 6))) == []
    with pytest.raises(ValueError, match=r"rles\[0\] has size \[17, 23\], expected \[17, 24\]"):
        rle_to_masks(rles, 17, 24)
