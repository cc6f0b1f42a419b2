"""OpenVinoDetector: the same Detections as OnnxDetector and the torch predictor (boxes, in-graph
NMS, masks), precision hints, errors, routing of ``fruitnet val`` / ``predict``, benchmark rows."""

from __future__ import annotations

import copy
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fruitnet.errors import ConfigError
from fruitnet.export.onnx_export import export_onnx
from fruitnet.inference import OnnxDetector, exported_format, load_exported
from fruitnet.inference.predictor import Predictor

ov = pytest.importorskip("openvino")
from fruitnet.export.openvino_export import cpu_capabilities, onnx_to_openvino  # noqa: E402
from fruitnet.inference.openvino_runtime import OpenVinoDetector  # noqa: E402

pytestmark = [pytest.mark.export, pytest.mark.usefixtures("one_torch_thread")]

ROOT = Path(__file__).resolve().parents[2]


def _load(name: str, path: Path):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


seg_models = _load("seg_models", Path(__file__).with_name("seg_models.py"))
ov_export_tests = _load("ov_export_tests", ROOT / "tests" / "export" / "test_openvino.py")
IMGSZ = ov_export_tests.IMGSZ
#: Strides 8, 16, 32 in five convolutions: exports, converts and quantises in about a second.
TINY = """nc: 1
backbone:
  - [-1, 1, Conv, [8, 3, 2]]
  - [-1, 1, Conv, [16, 3, 2]]
  - [-1, 1, Conv, [16, 3, 2]]
  - [-1, 1, Conv, [32, 3, 2]]
  - [-1, 1, Conv, [32, 3, 2]]
head:
  - [[2, 3, 4], 1, Detect, [nc]]
"""


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """A calibrated yolov8n (nc 1) as ONNX and as OpenVINO IR, plus the model itself."""
    model = ov_export_tests._calibrated_detector(ov_export_tests._image())
    tmp = tmp_path_factory.mktemp("ov")
    onnx_path = export_onnx(copy.deepcopy(model), tmp / "det.onnx", imgsz=IMGSZ)
    return onnx_path, onnx_to_openvino(onnx_path, tmp / "det_openvino_model"), model


def _same(a, b, box_tol: float = 5e-3, score_tol: float = 1e-4) -> None:
    assert len(a) == len(b) and a.image_shape == b.image_shape
    assert np.array_equal(a.classes, b.classes)
    np.testing.assert_allclose(a.boxes, b.boxes, rtol=1e-5, atol=box_tol)
    np.testing.assert_allclose(a.scores, b.scores, atol=score_tol)


def test_detections_equal_onnx_and_torch(exported):
    onnx_path, xml, model = exported
    image = ov_export_tests._image()  # RGB 320×240: letterboxed with padding
    ort = OnnxDetector(onnx_path, threads=1).predict(image, bgr=False)
    torch_det = Predictor(copy.deepcopy(model).fuse(), imgsz=IMGSZ).predict(image, bgr=False)
    for path in (xml, xml.parent):  # the .xml or its folder
        det = OpenVinoDetector(path, threads=1)
        got = det.predict(image[..., ::-1])  # BGR by default, like the predictor
        assert len(got) > 5
        _same(got, ort)
        _same(got, torch_det, box_tol=1e-2)  # random init: torch's float32 noise floor
        assert got.names == {0: "apple"} and det.input_hw == (IMGSZ, IMGSZ)
        assert repr(det).startswith(f"OpenVinoDetector(det.xml, imgsz=({IMGSZ}, {IMGSZ}), nc=1")
    # a static batch-1 graph runs a batch in chunks: the same as one image at a time
    det = OpenVinoDetector(xml, threads=1)
    small = np.ascontiguousarray(image[40:200, 10:230])
    batch = det.predict_batch([image, small, image[:, ::-1]], bgr=False)
    for got, single in zip(batch, (image, small, image[:, ::-1])):
        _same(got, det.predict(single, bgr=False), box_tol=1e-4, score_tol=1e-6)


def test_in_graph_nms_equals_the_predictor_nms(exported, tmp_path):
    _, _, model = exported
    image = ov_export_tests._image()
    raw = onnx_to_openvino(export_onnx(copy.deepcopy(model), tmp_path / "raw.onnx", imgsz=IMGSZ,
                                       dynamic=True), tmp_path / "raw.xml")  # fmt: skip
    nms_onnx = export_onnx(copy.deepcopy(model), tmp_path / "nms.onnx", imgsz=IMGSZ, nms=True)
    nms = OpenVinoDetector(onnx_to_openvino(nms_onnx, tmp_path / "nms.xml"), threads=1)
    assert nms.has_nms and "NMS in graph" in repr(nms)
    want = OpenVinoDetector(raw, threads=1).predict(image, bgr=False)
    _same(nms.predict(image, bgr=False), want)
    _same(nms.predict(image, bgr=False), OnnxDetector(nms_onnx).predict(image, bgr=False))


@pytest.mark.parametrize("nms", [False, True], ids=["decoded", "nms-in-graph"])
def test_mask_model_gives_the_onnx_and_torch_masks(nms, tmp_path):
    model = seg_models.fitted_seg_model(amodal=True, tmp_dir=tmp_path)
    conf, iou, max_det = 0.01, 0.5, 12
    onnx_path = export_onnx(copy.deepcopy(model), tmp_path / "seg.onnx", imgsz=seg_models.IMGSZ,
                            nms=nms, conf=conf, iou=iou, max_det=max_det)  # fmt: skip
    det = OpenVinoDetector(onnx_to_openvino(onnx_path, tmp_path / "seg.xml"), conf=conf, iou=iou,
                           max_det=max_det, threads=1)  # fmt: skip
    assert det.mask_count == 2 and det.metadata["task"] == "segment"
    image = seg_models.scene(72, 120)[0]  # not the export size: letterboxed
    got = det.predict(image)
    want = OnnxDetector(onnx_path, conf=conf, iou=iou, max_det=max_det).predict(image)
    ref = Predictor(copy.deepcopy(model).fuse(), seg_models.IMGSZ, conf=conf, iou=iou,
                    max_det=max_det).predict(image)  # fmt: skip
    assert len(got) > 3
    for other in (want, ref):
        _same(got, other, box_tol=1e-2, score_tol=1e-4)
        for masks, other_masks in ((got.masks, other.masks),
                                   (got.amodal_masks, other.amodal_masks)):  # fmt: skip
            assert masks.shape == other_masks.shape == (len(got), 72, 120)
            assert min(seg_models.mask_iou(a, b) for a, b in zip(masks, other_masks)) > 0.99


def test_precision_hint_and_what_openvino_resolved(exported, tmp_path):
    onnx_path, xml, _ = exported
    native = "BF16" in cpu_capabilities()
    det = OpenVinoDetector(xml, threads=1, precision="bf16")
    assert det.runtime_precision == "bf16"
    assert det.inference_precision == ("bf16" if native else "f32")
    assert det.model.compiled.get_property("INFERENCE_NUM_THREADS") == 1
    assert repr(det).endswith(", bf16)" if native else ", bf16 (runs f32))")
    stored = onnx_to_openvino(onnx_path, tmp_path / "b.xml", precision="bf16")
    assert OpenVinoDetector(stored).runtime_precision == "bf16"  # the export's own precision
    assert OpenVinoDetector(stored, precision="f32").inference_precision == "f32"
    with pytest.raises(ConfigError, match="cannot run as int8"):
        OpenVinoDetector(xml, precision="int8")


def test_errors_name_the_problem(exported, tmp_path):
    _, xml, _ = exported
    with pytest.raises(ConfigError, match="predict: conf must be"):
        OpenVinoDetector(tmp_path / "missing.xml", conf=2.0)  # before the file is looked at
    with pytest.raises(ConfigError, match="precision 'fp64'"):
        OpenVinoDetector(xml, precision="fp64")
    with pytest.raises(FileNotFoundError, match="OpenVINO model not found"):
        OpenVinoDetector(tmp_path / "missing.xml")
    (tmp_path / "empty_openvino_model").mkdir()
    with pytest.raises(FileNotFoundError, match=r"no OpenVINO model \(.xml\)"):
        OpenVinoDetector(tmp_path / "empty_openvino_model")
    lonely = tmp_path / "lonely.xml"
    lonely.write_bytes(xml.read_bytes())
    with pytest.raises(FileNotFoundError, match="lonely.bin missing"):
        OpenVinoDetector(lonely)
    with pytest.raises(ConfigError, match="exported for 160x160 inputs, not imgsz 320"):
        load_exported(xml, imgsz=320)
    import torch

    with pytest.raises(ConfigError, match="exported for 160x160 inputs, got 320x320"):
        OpenVinoDetector(xml).model(torch.zeros(1, 3, 320, 320))


def test_routing_by_path_and_import_cost():
    assert exported_format("a/best.onnx") == "onnx"
    assert exported_format("a/best.xml") == exported_format("a/best_openvino_model") == "openvino"
    assert exported_format("best.pt") is None and exported_format("yolov8n.yaml") is None
    code = "import sys, fruitnet, fruitnet.inference, fruitnet.export; print('openvino' in " \
           "sys.modules, 'nncf' in sys.modules)"  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


def test_val_and_predict_cli_run_the_ir(exported, tmp_path, capsys):
    from fruitnet.cli import main
    from fruitnet.data import generate_dataset

    onnx_path, xml, _ = exported
    data = generate_dataset(tmp_path / "ds", train=1, val=3, imgsz=IMGSZ, workers=0)
    metrics = {}
    for weights in (onnx_path, xml.parent):
        assert main(["val", "--weights", str(weights), "--data", str(data), "--json",
                     "--batch", "2"]) == 0  # fmt: skip
        metrics[weights.suffix] = json.loads(capsys.readouterr().out)
    ort, ir = metrics[".onnx"], metrics[""]
    assert ir["n_images"] == ort["n_images"] == 3
    for key in ("map50", "map50_95", "ul_precision", "ul_recall"):
        assert ir[key] == pytest.approx(ort[key], abs=1e-4)
    image = tmp_path / "ds" / "images" / "val"
    out = tmp_path / "pred"
    assert main(["predict", "--weights", str(xml.parent), "--source", str(image), "--out",
                 str(out), "--no-save", "--conf", "0.25"]) == 0  # fmt: skip
    records = json.loads((out / "predictions.json").read_text())
    assert len(records["images"]) == 3 and records["names"] == {"0": "apple"}


def test_benchmark_has_openvino_rows(tmp_path):
    from fruitnet.benchmark.speed import RUNTIMES, benchmark_models
    from fruitnet.benchmark.timing import sample_frame

    tiny = tmp_path / "tiny.yaml"
    tiny.write_text(TINY)
    runtimes = ("onnx", "openvino", "openvino-bf16", "openvino-int8", "onnx-int8")
    assert set(runtimes) <= set(RUNTIMES)
    rows = benchmark_models([str(tiny)], imgsz=64, runs=3, warmup=1, threads=1,
                            runtimes=runtimes, calib_images=2,
                            image=sample_frame((180, 320)))  # fmt: skip
    assert [r.runtime for r in rows] == list(runtimes)
    for r in rows:
        assert r.infer_ms > 0 and r.pre_ms > 0 and r.post_ms > 0 and r.threads == 1
        assert r.params == rows[0].params and r.total_ms >= r.infer_ms
    with pytest.raises(ValueError, match="unknown runtime 'tensorrt'; choose from torch, torch-cl"):
        benchmark_models([str(tiny)], runtimes=("tensorrt",))
    with pytest.raises(ConfigError, match="not a folder of calibration images"):
        benchmark_models([str(tiny)], runtimes=("openvino-int8",), calib=tmp_path / "none")
