"""ONNX export: parity with torch on two input sizes, metadata, in-graph NMS, OnnxDetector, CLI."""

from __future__ import annotations

import copy
import math
import os
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn as nn

import fruitnet
from fruitnet.export.metadata import read_metadata
from fruitnet.export.onnx_export import export_onnx
from fruitnet.heads.base import Head
from fruitnet.models.builder import load_model_yaml
from fruitnet.ops.nms import non_max_suppression

ort = pytest.importorskip("onnxruntime")

ROOT = Path(__file__).resolve().parents[2]


pytestmark = [pytest.mark.export, pytest.mark.usefixtures("one_torch_thread")]


CONFIGS = sorted(p.name for p in (ROOT / "configs" / "models").glob("*.yaml"))
DEFAULT_CONFIGS = ("yolov8.yaml", "yolov5.yaml")  # one per head type; the rest are @slow
TOL = 1e-4


def _session(path: Path):
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


def _smallest_scale(config: str) -> str | None:
    """``n`` where the config has it, else its first scale (YOLOX: ``nano``)."""
    scales = list(load_model_yaml(config)[0].get("scales") or {})
    return "n" if "n" in scales or not scales else scales[0]


def _parity(config: str, tmp_path: Path) -> list[float]:
    torch.manual_seed(0)
    model = fruitnet.build_model(config, scale=_smallest_scale(config), nc=3).eval()
    if model.head.nms_free:
        # Its rows are ranked by score, and a random init scores every anchor within ~1e-7:
        # rows for all (anchor, class) pairs (max_det >= A·nc) make the set order-free.
        model.head.max_det = 8192
    reference = copy.deepcopy(model).fuse()
    path = export_onnx(model, tmp_path / "m.onnx", imgsz=320, dynamic=True)
    session = _session(path)
    errors = []
    for shape in ((1, 3, 320, 320), (2, 3, 256, 384)):
        x = torch.rand(*shape, generator=torch.Generator().manual_seed(sum(shape)))
        with torch.no_grad():
            out = reference(x)
        # a mask head returns (decoded, coeffs, protos): the export's three outputs, in order
        want = [t.numpy() for t in (out if isinstance(out, tuple) else (out,))]
        got = session.run(None, {"images": x.numpy()})
        assert len(got) == len(want)
        for g, w in zip(got, want):
            assert g.shape == w.shape
            if model.head.nms_free:  # the same rows, in any order: compare each column sorted
                g, w = np.sort(g, axis=1), np.sort(w, axis=1)
            errors.append(float(np.abs(g - w).max()))
    return errors


@pytest.mark.parametrize("config", DEFAULT_CONFIGS)
def test_onnx_matches_torch_on_two_sizes(config, tmp_path):
    errors = _parity(config, tmp_path)
    assert max(errors) < TOL, errors


@pytest.mark.slow
@pytest.mark.parametrize("config", [c for c in CONFIGS if c not in DEFAULT_CONFIGS])
def test_every_model_config_exports_with_parity(config, tmp_path):
    errors = _parity(config, tmp_path)
    scale = _smallest_scale(config)
    print(f"{config} ({scale}): max |onnx - torch| {errors[0]:.2e} / {errors[1]:.2e}")
    assert max(errors) < TOL, errors


def test_failed_check_keeps_the_previous_model_and_leaves_no_partial_file(tmp_path, monkeypatch):
    import onnx

    from fruitnet.export.onnx_export import ExportError

    tiny = {"nc": 1, "backbone": [[-1, 1, "Conv", [8, 3, 2]], [-1, 1, "Conv", [8, 3, 2]],
                                  [-1, 1, "Conv", [8, 3, 2]]],
            "head": [[[0, 1, 2], 1, "Detect", ["nc"]]]}  # fmt: skip
    path = export_onnx(fruitnet.build_model(tiny), tmp_path / "m.onnx", imgsz=64)
    good = path.read_bytes()

    def broken(_model, *args, **kwargs):
        raise onnx.checker.ValidationError("planted failure")

    monkeypatch.setattr(onnx.checker, "check_model", broken)
    with pytest.raises(ExportError, match="m.onnx: exported model fails onnx.checker: planted"):
        export_onnx(fruitnet.build_model(tiny), path, imgsz=96)
    assert path.read_bytes() == good and sorted(p.name for p in tmp_path.iterdir()) == ["m.onnx"]


def test_metadata_checker_and_static_shapes(tmp_path):
    model = fruitnet.build_model("yolov8n.yaml", nc=2, names=["apple", "calyx"])
    path = export_onnx(model, tmp_path / "s.onnx", imgsz=(256, 320), batch=2)
    meta = read_metadata(path)
    assert meta["names"] == {0: "apple", 1: "calyx"}
    assert meta["imgsz"] == [256, 320] and meta["stride"] == 32 and meta["strides"] == [8, 16, 32]
    assert meta["task"] == "detect" and meta["output_format"] == "xywh_cls"
    assert meta["nms"] is False and meta["dynamic"] is False
    session = _session(path)
    (inp,), (out,) = session.get_inputs(), session.get_outputs()
    assert (inp.name, inp.shape, out.name) == ("images", [2, 3, 256, 320], "output0")
    assert out.shape == [2, 6, 32 * 40 + 16 * 20 + 8 * 10]


class _FixedPredictions(nn.Module):
    """A stand-in detector whose decoded output is a designed tensor (overlapping, distinct
    scores), varied per image by the image's first pixel, so NMS is tested exactly."""

    def __init__(self, output_format: str, nc: int = 3, anchors: int = 600) -> None:
        super().__init__()
        gen = torch.Generator().manual_seed(0)
        centres = torch.rand(anchors // 20, 2, generator=gen) * 280 + 20
        xy = centres.repeat_interleave(20, 0) + torch.randn(anchors, 2, generator=gen) * 6
        wh = torch.rand(anchors, 2, generator=gen) * 40 + 15
        scores = torch.rand(anchors, nc, generator=gen) ** 2
        base = torch.cat((xy, wh, scores), 1)
        delta = torch.cat(
            (
                torch.randn(anchors, 4, generator=gen) * 5,
                torch.randn(anchors, nc, generator=gen) * 0.1,
            ),
            1,
        )
        if output_format == "xywh_obj_cls":
            obj = torch.rand(anchors, 1, generator=gen) * 0.5 + 0.5
            base = torch.cat((base[:, :4], obj, base[:, 4:]), 1)
            delta = torch.cat((delta[:, :4], torch.zeros(anchors, 1), delta[:, 4:]), 1)
        transpose = output_format == "xywh_cls"
        self.register_buffer("base", (base.T if transpose else base).unsqueeze(0).contiguous())
        self.register_buffer("delta", (delta.T if transpose else delta).unsqueeze(0).contiguous())
        self.register_buffer("stride", torch.tensor([8.0, 16.0, 32.0]))
        self.names = {i: f"c{i}" for i in range(nc)}
        self.head = Head.for_output_format(output_format)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        pixel = images[:, 0, 0, 0].view(-1, 1, 1)
        return (self.base + pixel * self.delta).clamp(min=0.0)


@pytest.mark.parametrize("output_format", ["xywh_cls", "xywh_obj_cls"])
def test_in_graph_nms_equals_torch_nms(output_format, tmp_path):
    model = _FixedPredictions(output_format)
    path = export_onnx(model, tmp_path / "nms.onnx", imgsz=64, dynamic=True, nms=True, max_det=100)
    meta = read_metadata(path)
    assert meta["nms"] is True and meta["output_format"] == "xyxy_score_class"
    session = _session(path)
    for batch in (1, 3):
        x = torch.zeros(batch, 3, 64, 96)
        x[:, 0, 0, 0] = torch.arange(batch, dtype=torch.float32) / 2
        with torch.no_grad():
            boxes, scores = model.head.split_decoded(model(x))
            want = non_max_suppression(boxes, scores, conf=0.25, iou=0.7, max_det=100)
        got = session.run(None, {"images": x.numpy()})[0]
        assert got.shape == (batch, 100, 6)
        for b in range(batch):
            rows = got[b][got[b][:, 4] > 0]
            ref = want[b].numpy()
            assert len(rows) == len(ref) > 20
            assert np.array_equal(rows[:, 5], ref[:, 5])
            assert np.abs(rows[:, :4] - ref[:, :4]).max() < 1e-3
            assert np.abs(rows[:, 4] - ref[:, 4]).max() < TOL
            assert not got[b][len(rows) :].any()  # padding rows are zeros


def _calibrated_detector(config: str, image: np.ndarray) -> nn.Module:
    """A random-init model whose BN statistics come from real images and whose class bias is
    shifted so that ~150 anchors score above 0.25: it produces distinct, overlapping detections."""
    torch.manual_seed(0)
    model = fruitnet.build_model(config, nc=3)
    x = torch.from_numpy(image).permute(2, 0, 1)[None].float() / 255
    for m in model.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.momentum = None
            m.reset_running_stats()
    model.train()
    with torch.no_grad():
        model(torch.cat((x, x.flip(2))))
        model.eval()
        _, scores = model.head.split_decoded(model(x))
        shift = math.log(1 / 3) - torch.logit(scores.flatten().sort(descending=True).values[150])
        for branch in model.head.cv3:
            branch[-1].bias.add_(shift)
    return model


def test_onnx_detector_with_and_without_nms_agree_with_torch_predictor(tmp_path):
    from fruitnet.data.synthetic import render_scene
    from fruitnet.inference import OnnxDetector
    from fruitnet.inference.predictor import Predictor

    image, _, _ = render_scene(3, imgsz=320)
    image = np.ascontiguousarray(np.concatenate((image, image[:, :80]), 1))  # 320×400, padded
    model = _calibrated_detector("yolov8n.yaml", np.ascontiguousarray(image[:, :320]))
    raw = export_onnx(copy.deepcopy(model), tmp_path / "raw.onnx", imgsz=320, dynamic=True)
    torch_det = Predictor(copy.deepcopy(model).fuse(), imgsz=320).predict(image, bgr=False)
    nms = export_onnx(model, tmp_path / "nms.onnx", imgsz=320, nms=True, dynamic=True)
    a = OnnxDetector(raw).predict(image, bgr=False)
    b = OnnxDetector(nms).predict(image[..., ::-1])  # BGR by default, like the predictor
    assert len(a) == len(b) > 5
    assert a.image_shape == b.image_shape == (320, 400)
    assert np.array_equal(a.classes, b.classes)
    assert np.abs(a.boxes - b.boxes).max() < 1e-3 and np.abs(a.scores - b.scores).max() < TOL
    assert (a.boxes[:, [0, 2]] <= 400).all() and (a.boxes[:, [1, 3]] <= 320).all()
    assert a.names == {0: "0", 1: "1", 2: "2"}
    # Same pipeline as the torch predictor. This random model's float32 noise floor (torch vs
    # float64) is ~3e-3 px, so boxes are compared at 1e-2 here; trained weights: @slow test below.
    assert len(torch_det) == len(a) and np.array_equal(torch_det.classes, a.classes)
    assert np.abs(torch_det.boxes - a.boxes).max() < 1e-2
    assert np.abs(torch_det.scores - a.scores).max() < TOL


@pytest.fixture(scope="module")
def trained_weights(tmp_path_factory) -> Path:
    """``FRUITNET_WEIGHTS``, else a YOLOv8n trained here for 10 epochs (160², 48 images): real
    BatchNorm statistics and score distributions, unlike a random init."""
    if os.environ.get("FRUITNET_WEIGHTS"):
        return Path(os.environ["FRUITNET_WEIGHTS"])
    from fruitnet.data import generate_dataset
    from fruitnet.engine.trainer import train

    root = tmp_path_factory.mktemp("trained")
    data = generate_dataset(root / "ds", train=48, val=8, imgsz=160, workers=0)
    hyp = ["epochs=10", "imgsz=160", "batch=8", "workers=0", "plots=false"]
    result = train("yolov8n.yaml", [f"data={data}", *hyp, f"project={root}", "name=run"])
    return result.run_dir / "weights" / "best.pt"


@pytest.mark.slow
def test_nms_export_matches_torch_predictor_on_trained_model(tmp_path, trained_weights):
    """End-to-end parity of the in-graph NMS export on trained weights."""
    from fruitnet.data.synthetic import render_scene
    from fruitnet.inference import OnnxDetector

    image, _, _ = render_scene(11, imgsz=480)
    image = np.ascontiguousarray(image[:, :400])
    conf = 0.01  # a short schedule scores low; enough boxes to compare either way
    predictor = fruitnet.load(trained_weights, conf=conf)
    onnx_path = fruitnet.export.export(
        trained_weights, out=tmp_path / "t.onnx", nms=True, conf=conf
    )
    want = predictor.predict(image, bgr=False)
    got = OnnxDetector(onnx_path, conf=conf).predict(image, bgr=False)
    print(f"{trained_weights}: {len(want)} torch / {len(got)} onnx detections")
    assert len(want) == len(got) > 0
    assert np.array_equal(want.classes, got.classes)
    assert np.abs(want.boxes - got.boxes).max() < 1e-3
    assert np.abs(want.scores - got.scores).max() < TOL


def test_cli_writes_next_to_weights_and_rejects_bad_input(tmp_path, capsys, load_tool):
    from fruitnet.models.checkpoint import save_checkpoint

    model = fruitnet.build_model("yolov8n.yaml", nc=1, names=["apple"])
    weights = tmp_path / "best.pt"
    save_checkpoint(weights, {"model_yaml": model.config(), "names": model.names,
                              "state_dict": model.state_dict(), "imgsz": 160})  # fmt: skip
    tool = load_tool("export")
    assert tool.main(["--weights", str(weights)]) == 0
    assert capsys.readouterr().out.strip() == str(tmp_path / "best.onnx")
    meta = read_metadata(tmp_path / "best.onnx")
    assert meta["imgsz"] == [160, 160] and meta["names"] == {0: "apple"}  # training size
    assert tool.main(["--weights", str(weights), "--half"]) == 0
    half = tmp_path / "best_fp16.onnx"
    assert capsys.readouterr().out.strip() == str(half) and read_metadata(half)["half"] is True
    x = np.random.default_rng(0).random((1, 3, 160, 160), dtype=np.float32)
    a = _session(half).run(None, {"images": x})[0]
    b = _session(tmp_path / "best.onnx").run(None, {"images": x})[0]
    assert a.dtype == np.float32 and np.abs(a - b)[:, 4:].max() < 1e-2  # fp16 class scores
    assert tool.main(["--weights", str(tmp_path / "missing.pt")]) == 2
    assert tool.main(["--weights", "yolov8n.yaml", "--imgsz", "100"]) == 2
    assert tool.main(["--weights", "yolov8n.yaml", "--int8"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith("error:") for line in err)


def test_int8_quantisation_keeps_decode_in_float(tmp_path):
    import cv2
    import onnx

    from fruitnet.data.synthetic import render_scene
    from fruitnet.export.quantize import decode_nodes, head_branches

    calib = tmp_path / "calib"
    calib.mkdir()
    for i in range(4):
        cv2.imwrite(str(calib / f"{i}.png"), render_scene(i, imgsz=160)[0][..., ::-1])
    path = fruitnet.export.onnx_export.export(
        "yolov8n.yaml", out=tmp_path / "q.onnx", imgsz=160, int8=True, calib=calib, nc=1
    )
    meta = read_metadata(path)
    assert meta["int8"] is True and meta["calib_images"] == 4
    graph = onnx.load(str(path)).graph
    ops = [n.op_type for n in graph.node]
    assert ops.count("QuantizeLinear") > 50 and ops.count("DequantizeLinear") > 50
    fp32 = onnx.load(str(tmp_path / "q.fp32.onnx"))
    float_names = set(decode_nodes(fp32, head_branches(meta)))
    assert any("dfl" in n for n in float_names) and any("Sigmoid" in n for n in float_names)
    produced_by = {o: n.op_type for n in graph.node for o in n.output}
    convs = {n.name: n for n in graph.node if n.op_type == "Conv"}
    assert produced_by.get(convs["/model.0/conv/Conv"].input[1]) is None  # stem weights float
    assert produced_by[convs["/model.2/cv1/conv/Conv"].input[1]] == "DequantizeLinear"
    x = (render_scene(9, imgsz=160)[0].transpose(2, 0, 1)[None] / 255).astype(np.float32)
    a = _session(path).run(None, {"images": x})[0]
    b = _session(tmp_path / "q.fp32.onnx").run(None, {"images": x})[0]
    assert a.shape == b.shape and np.isfinite(a).all()
    # the report tools/export.py --int8 --data prints: timed side by side, validated on val
    from fruitnet.benchmark.int8 import int8_report
    from fruitnet.data import generate_dataset

    data = generate_dataset(tmp_path / "ds", train=2, val=3, imgsz=160, workers=0)
    r = int8_report(tmp_path / "q.fp32.onnx", path, data=data, runs=3, threads=1)
    assert r["fp32_ms"] > 0 and r["int8_ms"] > 0 and r["threads"] == 1
    assert r["speedup"] == pytest.approx(r["fp32_ms"] / r["int8_ms"])
    assert 0 <= r["int8_map50"] <= 1 and 0 <= r["fp32_map50_95"] <= r["fp32_map50"] <= 1
    assert r["map50_change_points"] == pytest.approx(100 * (r["int8_map50"] - r["fp32_map50"]))
