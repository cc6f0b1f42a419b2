"""OpenVINO IR export: metadata round trip, f32 / bf16 / INT8, failures that leave nothing, CLI."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import torch.nn as nn

import fruitnet
from fruitnet.data.letterbox import letterbox
from fruitnet.data.synthetic import render_scene
from fruitnet.errors import CheckpointError, ConfigError, ExportError
from fruitnet.export.metadata import read_metadata
from fruitnet.export.onnx_export import export_onnx
from fruitnet.models.checkpoint import save_checkpoint

ov = pytest.importorskip("openvino")
pytest.importorskip("nncf")
from fruitnet.export import openvino_export  # noqa: E402
from fruitnet.export.openvino_export import (  # noqa: E402
    export_openvino,
    onnx_to_openvino,
    read_ir_metadata,
)

pytestmark = [pytest.mark.export, pytest.mark.usefixtures("one_torch_thread")]

IMGSZ = 160


def _calibrated_detector(image: np.ndarray) -> nn.Module:
    """yolov8n (nc 1) with BN statistics from ``image`` and a class bias shifted so ~60 anchors
    score above 0.25: real activations and distinct detections, unlike a plain random init."""
    torch.manual_seed(0)
    model = fruitnet.build_model("yolov8n.yaml", nc=1, names=["apple"])
    boxed = letterbox(image, (IMGSZ, IMGSZ))[0]
    x = torch.from_numpy(np.ascontiguousarray(boxed.transpose(2, 0, 1)))[None].float() / 255
    for m in model.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.momentum = None
            m.reset_running_stats()
    model.train()
    with torch.no_grad():
        model(torch.cat((x, x.flip(3))))
        model.eval()
        _, scores = model.head.split_decoded(model(x))
        shift = math.log(1 / 3) - torch.logit(scores.flatten().sort(descending=True).values[60])
        for branch in model.head.cv3:
            branch[-1].bias.add_(shift)
    return model


def _image() -> np.ndarray:
    return np.ascontiguousarray(render_scene(3, imgsz=320)[0][:, :240])  # RGB 320×240


def _calib(folder: Path, seeds=range(10, 14)) -> Path:
    folder.mkdir()
    for seed in seeds:  # other scenes than the test image
        cv2.imwrite(str(folder / f"{seed}.png"), render_scene(seed, imgsz=IMGSZ)[0][..., ::-1])
    return folder


@pytest.fixture(scope="module")
def onnx_model(tmp_path_factory) -> tuple[Path, nn.Module]:
    model = _calibrated_detector(_image())
    path = tmp_path_factory.mktemp("onnx") / "det.onnx"
    return export_onnx(copy.deepcopy(model), path, imgsz=IMGSZ), model


def _leftovers(folder: Path) -> list[Path]:
    return [p for p in folder.rglob("*") if p.name.startswith(".") or "partial" in p.name]


def test_ir_carries_every_onnx_metadata_entry(onnx_model, tmp_path):
    path, _ = onnx_model
    xml = onnx_to_openvino(path, tmp_path / "det_openvino_model")
    assert xml == tmp_path / "det_openvino_model" / "det.xml"
    assert sorted(p.name for p in xml.parent.iterdir()) == ["det.bin", "det.xml"]
    onnx_meta, ir_meta = read_metadata(path), read_ir_metadata(xml)
    assert {k: ir_meta[k] for k in onnx_meta} == onnx_meta
    assert set(ir_meta) - set(onnx_meta) == {"precision", "openvino_version"}
    assert ir_meta["precision"] == "f32" and ir_meta["names"] == {0: "apple"}
    assert ir_meta["openvino_version"] == ov.__version__
    model = ov.Core().read_model(str(xml))
    weights = [op for op in model.get_ops() if op.get_type_name() == "Constant"]
    assert weights and all(op.get_element_type() != ov.Type.f16 for op in weights)  # no fp16
    # an IR converted outside fruitnet (ovc / ov.convert_model) keeps the ONNX frontend's copy
    plain = tmp_path / "plain.xml"
    ov.save_model(ov.convert_model(str(path)), str(plain))
    assert read_ir_metadata(plain) == onnx_meta
    assert not _leftovers(tmp_path)


def test_bf16_is_a_compile_time_hint_on_the_same_weights(onnx_model, tmp_path, capsys):
    path, _ = onnx_model
    f32 = onnx_to_openvino(path, tmp_path / "f32.xml")
    openvino_export.warn_bf16.cache_clear()
    bf16 = onnx_to_openvino(path, tmp_path / "bf16.xml", precision="BF16")
    err = capsys.readouterr().err
    assert read_ir_metadata(bf16)["precision"] == "bf16"
    assert bf16.with_suffix(".bin").read_bytes() == f32.with_suffix(".bin").read_bytes()
    native = "BF16" in openvino_export.cpu_capabilities()
    assert ("no native bf16" in err) is not native
    if not native:
        assert len(err.strip().splitlines()) == 1 and "OPTIMIZATION_CAPABILITIES" in err


def _consumers(op) -> list[str]:
    return [
        t.get_node().get_friendly_name() for out in op.outputs() for t in out.get_target_inputs()
    ]


def test_int8_keeps_decode_and_stem_float_and_tracks_f32(onnx_model, tmp_path):
    import onnx

    from fruitnet.inference.openvino_runtime import OpenVinoDetector

    path, _ = onnx_model
    calib = _calib(tmp_path / "calib")
    xml = onnx_to_openvino(path, tmp_path / "q.xml", precision="int8", calib=calib, calib_images=4)
    meta = read_ir_metadata(xml)
    assert meta["int8"] is True and meta["precision"] == "int8" and meta["calib_images"] == 4
    model = ov.Core().read_model(str(xml))
    fq = [op for op in model.get_ops() if op.get_type_name() == "FakeQuantize"]
    assert len(fq) > 50
    f32_xml = onnx_to_openvino(path, tmp_path / "f.xml")
    f32_model = ov.Core().read_model(str(f32_xml))
    float_ops = set(
        openvino_export.float_scope(f32_model, onnx.load(str(path)), read_metadata(path))
    )
    assert any("/dfl/" in n for n in float_ops) and "/model.0/conv/Conv/WithoutBiases" in float_ops
    fed = {name for op in fq for name in _consumers(op)}
    assert "/model.2/cv1/conv/Conv/WithoutBiases" in fed  # a body conv is int8
    assert not fed & float_ops  # nothing of the decode or the stem reads a quantised tensor
    # the INT8 graph follows the f32 one: boxes and scores of the confident anchors correlate
    f32 = OpenVinoDetector(f32_xml, threads=1)
    int8 = OpenVinoDetector(xml, threads=1)
    x, _ = f32.preprocess([_image()])
    a, b = f32.model(x)[0].numpy(), int8.model(x)[0].numpy()
    assert a.shape == b.shape and np.isfinite(b).all()
    confident = a[4] > 0.05
    assert confident.sum() > 50
    assert np.corrcoef(a[:4, confident].ravel(), b[:4, confident].ravel())[0, 1] > 0.95
    assert np.corrcoef(a[4].ravel(), b[4].ravel())[0, 1] > 0.8


def test_failures_raise_clearly_and_leave_nothing(onnx_model, tmp_path, monkeypatch):
    path, _ = onnx_model
    out = tmp_path / "new" / "m_openvino_model"
    with pytest.raises(ExportError, match="needs --calib DIR"):
        onnx_to_openvino(path, out, precision="int8")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ExportError, match="calibration images"):
        onnx_to_openvino(path, out, precision="int8", calib=empty)
    with pytest.raises(ExportError, match="calibration images"):
        onnx_to_openvino(path, out, precision="int8", calib=tmp_path / "missing")
    with pytest.raises(ConfigError, match="precision 'fp64' is not supported"):
        onnx_to_openvino(path, out, precision="fp64")
    with pytest.raises(ExportError, match=r"\.xml file or a <name>_openvino_model folder"):
        onnx_to_openvino(path, tmp_path / "m.onnx")
    with pytest.raises(CheckpointError, match="not found"):
        export_openvino(tmp_path / "missing.pt", out=out)
    assert not (tmp_path / "new").exists()
    # a failure while saving keeps the previous export and leaves no partial folder
    good = onnx_to_openvino(path, out)
    before = good.read_bytes()

    def broken_save(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(ov, "save_model", broken_save)
    with pytest.raises(RuntimeError, match="disk full"):
        onnx_to_openvino(path, out)
    assert good.read_bytes() == before and good.with_suffix(".bin").is_file()
    fresh = tmp_path / "fresh" / "deep" / "x.xml"
    with pytest.raises(RuntimeError, match="disk full"):
        onnx_to_openvino(path, fresh)
    assert not (tmp_path / "fresh").exists()
    assert not _leftovers(tmp_path)


def test_cli_exports_next_to_the_weights(tmp_path, capsys):
    from fruitnet.cli import main

    model = fruitnet.build_model("yolov8n.yaml", nc=1, names=["apple"])
    weights = tmp_path / "best.pt"
    save_checkpoint(weights, {"model_yaml": model.config(), "names": model.names,
                              "state_dict": model.state_dict(), "imgsz": IMGSZ})  # fmt: skip
    assert main(["export", "--weights", str(weights), "--format", "openvino"]) == 0
    xml = tmp_path / "best_openvino_model" / "best.xml"
    assert capsys.readouterr().out.strip() == str(xml)
    meta = read_ir_metadata(xml)
    assert meta["imgsz"] == [IMGSZ, IMGSZ] and meta["names"] == {0: "apple"}
    assert meta["source"] == str(weights) and meta["precision"] == "f32"
    out = tmp_path / "deploy" / "b16.xml"
    assert main(["export", "--weights", str(weights), "--format", "openvino", "--precision",
                 "bf16", "--out", str(out)]) == 0  # fmt: skip
    assert capsys.readouterr().out.strip() == str(out)
    assert read_ir_metadata(out)["precision"] == "bf16"
    bad = [
        ["--format", "openvino", "--int8"],  # no --calib
        ["--format", "openvino", "--precision", "int8"],
        ["--format", "openvino", "--precision", "fp64"],
        ["--format", "openvino", "--int8", "--precision", "bf16"],
        ["--format", "openvino", "--half"],
        ["--precision", "bf16"],  # ONNX has --half / --int8
    ]
    for extra in bad:
        assert main(["export", "--weights", str(weights), *extra]) == 2, extra
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == len(bad) and all(line.startswith("error:") for line in err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["best.pt", "best_openvino_model",
                                                          "deploy"]  # fmt: skip


def test_cli_int8_prints_the_speed_up_and_map_change(tmp_path, capsys):
    from fruitnet.cli import main
    from fruitnet.data import generate_dataset

    data = generate_dataset(tmp_path / "ds", train=3, val=2, imgsz=64, workers=0)
    out = tmp_path / "q_openvino_model"
    argv = ["export", "--weights", "yolov8n.yaml", "--nc", "1", "--imgsz", "64", "--format",
            "openvino", "--int8", "--calib", str(tmp_path / "ds" / "images" / "train"),
            "--calib-images", "3", "--data", str(data), "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    captured = capsys.readouterr()
    assert captured.out.strip() == str(out / "q.xml")
    report = captured.err.strip().splitlines()[-1]
    assert report.startswith("INT8 speed-up ") and "mAP50 " in report and "points" in report
    assert read_ir_metadata(out / "q.xml")["calib_images"] == 3


@pytest.fixture(scope="module")
def trained_weights(tmp_path_factory) -> Path:
    """``FRUITNET_WEIGHTS``, else a YOLOv8n trained here for 25 epochs (160², 96 images; about
    3 min on 2 cores, mAP50 ~0.85): a model whose mAP an INT8 graph can lose."""
    import os

    if os.environ.get("FRUITNET_WEIGHTS"):
        return Path(os.environ["FRUITNET_WEIGHTS"])
    from fruitnet.data import generate_dataset
    from fruitnet.engine.trainer import train

    root = tmp_path_factory.mktemp("trained")
    data = generate_dataset(root / "ds", train=96, val=16, imgsz=IMGSZ, workers=0)
    hyp = ["epochs=25", f"imgsz={IMGSZ}", "batch=8", "workers=0", "plots=false"]
    result = train("yolov8n.yaml", [f"data={data}", *hyp, f"project={root}", "name=run"])
    return result.run_dir / "weights" / "best.pt"


@pytest.mark.slow
def test_trained_model_f32_equals_onnx_and_int8_keeps_map(trained_weights, tmp_path):
    """On trained weights: the f32 IR scores the ONNX export's mAP and gives the torch
    predictor's detections; INT8 (NNCF, 32 training images) loses at most 3 mAP50 points."""
    from fruitnet.data import load_data_config
    from fruitnet.evaluation.validator import validate
    from fruitnet.export.onnx_export import export
    from fruitnet.inference.openvino_runtime import OpenVinoDetector
    from fruitnet.models.checkpoint import load_checkpoint

    data = load_checkpoint(trained_weights)["train_cfg"]["data"]
    calib = load_data_config(data).train[0]
    onnx_path = export(trained_weights, out=tmp_path / "t.onnx")
    f32 = export_openvino(trained_weights, out=tmp_path / "t_openvino_model")
    int8 = export_openvino(trained_weights, out=tmp_path / "q_openvino_model", precision="int8",
                           calib=calib, calib_images=32)  # fmt: skip
    m = {name: validate(path, data=data) for name, path in
         (("onnx", onnx_path), ("f32", f32.parent), ("int8", int8))}  # fmt: skip
    print({k: (round(v["map50"], 4), round(v["map50_95"], 4)) for k, v in m.items()})
    assert m["f32"]["map50_95"] == pytest.approx(m["onnx"]["map50_95"], abs=1e-3)
    assert m["f32"]["map50"] > 0.5  # a model that detects: the comparison means something
    assert m["int8"]["map50"] >= m["f32"]["map50"] - 0.03
    image = np.ascontiguousarray(render_scene(11, imgsz=480)[0][:, :400])
    conf = 0.01
    want = fruitnet.load(trained_weights, conf=conf).predict(image, bgr=False)
    got = OpenVinoDetector(f32, conf=conf).predict(image, bgr=False)
    assert len(want) == len(got) > 0 and np.array_equal(want.classes, got.classes)
    assert np.abs(want.boxes - got.boxes).max() < 1e-3
    assert np.abs(want.scores - got.scores).max() < 1e-4
