"""Predictor: letterbox undone exactly (padded and rescaled copies), BGR/RGB, paths, batches."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch

import fruitnet
from fruitnet.inference.predictor import PredictError, Predictor, load
from fruitnet.inference.sources import predict_source
from fruitnet.models.checkpoint import save_checkpoint

IMGSZ = 64


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    torch.manual_seed(0)
    model = fruitnet.build_model("yolov8n.yaml", nc=2, names=["apple", "leaf"])
    path = tmp_path_factory.mktemp("pred") / "w.pt"
    state = {k: v.clone() for k, v in model.state_dict().items()}
    payload = {"model_yaml": model.config(), "state_dict": state, "names": model.names}
    save_checkpoint(path, {**payload, "imgsz": IMGSZ, "ema": None})
    return path


@pytest.fixture(scope="module")
def predictor(weights) -> Predictor:
    # An untrained model at conf 0.001 still returns many boxes: enough to compare geometry.
    return load(weights, conf=0.001, iou=0.7)


def _image(h: int, w: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = cv2.resize(rng.integers(0, 255, (h // 4, w // 4, 3), dtype=np.uint8), (w, h))
    cv2.circle(img, (w // 2, h // 2), min(h, w) // 4, (40, 40, 200), -1)
    return img


def test_padded_copy_gives_shifted_boxes(predictor):
    img = _image(48, 64)  # letterboxed to 64x64 by 8 px of grey above and below
    padded = cv2.copyMakeBorder(img, 8, 8, 0, 0, cv2.BORDER_CONSTANT, value=(114, 114, 114))
    a, b = predictor.predict(img), predictor.predict(padded)
    assert len(a) > 0 and len(a) == len(b)
    assert a.image_shape == (48, 64) and b.image_shape == (64, 64)
    shifted = b.boxes - np.array([0, 8, 0, 8], np.float32)
    shifted = np.clip(shifted, 0, [64, 48, 64, 48])
    np.testing.assert_allclose(shifted, a.boxes, atol=1e-4)
    np.testing.assert_array_equal(a.scores, b.scores)


def test_rescaled_copy_gives_scaled_boxes(predictor):
    big = _image(96, 128, seed=1)
    small = cv2.resize(big, (64, 48), interpolation=cv2.INTER_AREA)  # what the letterbox does
    a, b = predictor.predict(small), predictor.predict(big)
    assert len(a) > 0 and len(a) == len(b)
    np.testing.assert_allclose(b.boxes, a.boxes * 2, atol=1e-3)
    assert b.boxes[:, [0, 2]].max() <= 128 and b.boxes[:, [1, 3]].max() <= 96


def test_bgr_rgb_path_and_batch_agree(predictor, tmp_path):
    img = _image(50, 70, seed=2)
    path = tmp_path / "x.png"
    cv2.imwrite(str(path), img)
    ref = predictor.predict(img)
    rgb = predictor.predict(np.ascontiguousarray(img[:, :, ::-1]), bgr=False)
    from_path = predictor.predict(path)
    np.testing.assert_array_equal(ref.boxes, rgb.boxes)
    np.testing.assert_array_equal(ref.boxes, from_path.boxes)
    batch = predictor.predict_batch([img, _image(64, 40, seed=3)])
    np.testing.assert_allclose(batch[0].boxes, ref.boxes, atol=1e-3)
    assert batch[1].image_shape == (64, 40)
    assert predictor.names == {0: "apple", 1: "leaf"} and ref.names == predictor.names
    assert set(np.unique(ref.classes)) <= {0, 1}


def test_bad_inputs_raise_predict_error(predictor, tmp_path):
    bad = tmp_path / "bad.jpg"
    bad.write_bytes(b"not an image")
    with pytest.raises(PredictError, match="cannot decode"):
        predictor.predict(bad)
    with pytest.raises(PredictError, match="not found"):
        predictor.predict(tmp_path / "missing.jpg")
    with pytest.raises(PredictError, match="shape"):
        predictor.predict(np.zeros((4, 4, 5), np.uint8))


def test_predict_source_folder_and_video(predictor, tmp_path):
    src = tmp_path / "imgs"
    src.mkdir()
    for i in range(2):
        cv2.imwrite(str(src / f"{i}.jpg"), _image(48, 64, seed=i))
    out = predict_source(predictor, src, tmp_path / "out")
    assert len(out["images"]) == 2 and (tmp_path / "out" / "0.jpg").is_file()
    saved = json.loads((tmp_path / "out" / "predictions.json").read_text())
    assert saved["images"][0]["detections"][0].keys() >= {"box", "score", "class_name"}
    video = tmp_path / "v.mp4"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 5, (64, 48))
    for i in range(3):
        writer.write(_image(48, 64, seed=i))
    writer.release()
    res = predict_source(predictor, video, tmp_path / "vout")
    assert len(res["frames"]) == 3 and (tmp_path / "vout" / "v.mp4").is_file()
