"""target_crop: the square window around a fruit every direction-model caller takes."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from fruitnet.active.crop import MIN_SIDE_PX, crop_window, target_crop, to_tensor


def frame(h: int = 240, w: int = 320) -> np.ndarray:
    """A frame whose every pixel is distinct enough to tell where a crop came from."""
    yy, xx = np.mgrid[:h, :w]
    return np.stack([xx % 256, yy % 256, (xx + 3 * yy) % 256], -1).astype(np.uint8)


def test_the_window_is_centred_on_the_box_and_scale_times_its_longer_side():
    img = frame()
    out = target_crop(img, [140, 100, 180, 120], scale=2.0, size=80)  # 40 x 20 box, centre 160, 110
    np.testing.assert_array_equal(out, img[70:150, 120:200])
    assert crop_window([140, 100, 180, 120], 2.0, img.shape[:2]) == (120, 70, 80)


def test_outside_the_frame_is_black_and_inside_is_the_frame():
    img = frame()
    out = target_crop(img, [290, 200, 330, 240], scale=2.0, size=80)  # centre (310, 220)
    # window x 270..350, y 180..260: columns 50.. and rows 60.. are outside the 320 x 240 frame
    np.testing.assert_array_equal(out[:60, :50], img[180:240, 270:320])
    assert out[60:].max() == 0 and out[:, 50:].max() == 0


def test_small_boxes_get_the_minimum_side_and_the_output_is_resized():
    img = frame()
    x0, y0, side = crop_window([158, 118, 162, 122], 2.0, img.shape[:2])
    assert side == MIN_SIDE_PX and (x0, y0) == (160 - 32, 120 - 32)
    out = target_crop(img, [158, 118, 162, 122], scale=2.0, size=32)
    assert out.shape == (32, 32, 3) and out.dtype == np.uint8
    want = cv2.resize(img[88:152, 128:192], (32, 32), interpolation=cv2.INTER_AREA)
    np.testing.assert_array_equal(out, want)


def test_no_box_is_the_whole_frame_padded_to_a_square():
    img = frame()
    out = target_crop(img, None, scale=3.0, size=320)
    assert out[:40].max() == 0 and out[280:].max() == 0  # 240 rows centred in 320
    np.testing.assert_array_equal(out[40:280], img)


@pytest.mark.parametrize(
    ("box", "scale", "match"),
    [
        ([0, 0, float("nan"), 10], 2.0, "4 finite numbers"),
        ([10, 0, 5, 10], 2.0, "x2 < x1"),
        ([0, 0, 10], 2.0, "4 finite numbers"),
        ([0, 0, 10, 10], 0.0, "scale must be"),
        ([0, 0, 10, 10], float("inf"), "scale must be"),
    ],
)
def test_bad_boxes_and_scales_are_refused(box, scale, match):
    with pytest.raises(ValueError, match=match):
        target_crop(frame(), box, scale, 64)


def test_frames_must_be_uint8_rgb():
    with pytest.raises(ValueError, match="uint8"):
        target_crop(frame().astype(np.float32), None, 2.0, 64)
    with pytest.raises(ValueError, match=r"\[H, W, 3\]"):
        target_crop(frame()[..., 0], None, 2.0, 64)
    with pytest.raises(ValueError, match="size must be"):
        target_crop(frame(), None, 2.0, 0)


def test_to_tensor_is_rgb_channels_first_in_zero_one():
    crop = np.zeros((8, 8, 3), np.uint8)
    crop[..., 0] = 255
    x = to_tensor([crop, crop // 2])
    assert x.shape == (2, 3, 8, 8) and x.dtype.is_floating_point
    assert float(x[0, 0].min()) == 1.0 and float(x[0, 1:].max()) == 0.0
    assert float(x[1, 0, 0, 0]) == pytest.approx(127 / 255)
