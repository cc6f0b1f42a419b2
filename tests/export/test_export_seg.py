"""ONNX export of mask heads: outputs output0/coeffs/protos (dynamic), mask metadata, in-graph NMS
with coefficients, and OnnxDetector masks equal to the torch predictor's."""

from __future__ import annotations

import copy
import importlib.util
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

import fruitnet
from fruitnet.export.metadata import read_metadata
from fruitnet.export.onnx_export import export_onnx
from fruitnet.inference.predictor import Predictor

ort = pytest.importorskip("onnxruntime")
from fruitnet.inference.onnx_runtime import OnnxDetector  # noqa: E402

pytestmark = [pytest.mark.export, pytest.mark.usefixtures("one_torch_thread")]

_SEG_MODELS = Path(__file__).resolve().parents[1] / "inference" / "seg_models.py"
_spec = importlib.util.spec_from_file_location("seg_models", _SEG_MODELS)
seg_models = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(seg_models)

CONF, IOU, MAX_DET = 0.01, 0.5, 12


@pytest.fixture(scope="module")
def amodal_model(tmp_path_factory):
    return seg_models.fitted_seg_model(amodal=True, tmp_dir=tmp_path_factory.mktemp("cfg"))


def _outputs(path: Path) -> list[str]:
    return [o.name for o in onnx.load(str(path)).graph.output]


def test_seg_export_has_three_dynamic_outputs_equal_to_torch(tmp_path):
    torch.manual_seed(0)
    model = fruitnet.build_model("yolov8n-seg.yaml", nc=2).eval()
    reference = copy.deepcopy(model).fuse()
    path = export_onnx(model, tmp_path / "seg.onnx", imgsz=64, dynamic=True)
    assert _outputs(path) == ["output0", "coeffs", "protos"]
    meta = read_metadata(path)
    assert (meta["task"], meta["mask_count"], meta["nm"]) == ("segment", 1, 32)
    assert meta["output_format"] == meta["head_output_format"] == "xywh_cls+masks"
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    x = torch.rand(2, 3, 64, 96, generator=torch.Generator().manual_seed(1))  # not the traced size
    got = session.run(None, {"images": x.numpy()})
    with torch.no_grad():
        want = [t.numpy() for t in reference(x)]
    anchors = 8 * 12 + 4 * 6 + 2 * 3
    assert [g.shape for g in got] == [(2, 6, anchors), (2, 32, anchors), (2, 32, 16, 24)]
    for g, w in zip(got, want):
        np.testing.assert_allclose(g, w, atol=1e-4)


def test_box_model_metadata_says_no_masks(tmp_path):
    path = export_onnx(fruitnet.build_model("yolov8n.yaml", nc=2), tmp_path / "box.onnx", imgsz=64)
    meta = read_metadata(path)
    assert _outputs(path) == ["output0"]
    assert (meta["task"], meta["mask_count"], meta["nm"]) == ("detect", 0, 0)


@pytest.mark.parametrize("nms", [False, True], ids=["decoded", "nms-in-graph"])
def test_onnx_detector_masks_match_the_torch_predictor(amodal_model, nms, tmp_path):
    path = export_onnx(copy.deepcopy(amodal_model), tmp_path / "amodal.onnx",
                       imgsz=seg_models.IMGSZ,
                       dynamic=True, nms=nms, conf=CONF, iou=IOU, max_det=MAX_DET)  # fmt: skip
    meta = read_metadata(path)
    assert (meta["mask_count"], meta["nm"]) == (2, 32)
    if nms:
        assert _outputs(path) == ["output0", "protos"]
        session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        rows = session.run(None, {"images": np.zeros((1, 3, 64, 64), np.float32)})[0]
        assert rows.shape == (1, MAX_DET, 6 + 2 * 32)
    # a non-square original image, letterboxed to the square input
    torch_pred = Predictor(copy.deepcopy(amodal_model).fuse(), seg_models.IMGSZ, conf=CONF,
                           iou=IOU, max_det=MAX_DET)  # fmt: skip
    onnx_pred = OnnxDetector(path, conf=CONF, iou=IOU, max_det=MAX_DET, threads=1)
    img = seg_models.scene(72, 120)[0]
    want, got = torch_pred.predict(img), onnx_pred.predict(img)
    assert len(want) > 3 and len(got) == len(want)
    np.testing.assert_allclose(got.boxes, want.boxes, atol=1e-2)
    assert got.masks.shape == got.amodal_masks.shape == (len(want), 72, 120)
    ious = [seg_models.mask_iou(a, b) for a, b in zip(got.masks, want.masks)]
    amodal_ious = [seg_models.mask_iou(a, b) for a, b in zip(got.amodal_masks, want.amodal_masks)]
    assert min(ious) >= 0.99 and min(amodal_ious) >= 0.99, (ious, amodal_ious)
