"""The direction model: YAML assembly through the registry, its parts, checkpoints, prediction,
ONNX export (onnxruntime against torch) and the ``fruitnet export`` route."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
import torchvision

import fruitnet
from fruitnet import registry
from fruitnet.active.crop import target_crop, to_tensor
from fruitnet.active.direction import (
    DirectionPredictor,
    build_direction_model,
    checkpoint_task,
    direction_model_from_checkpoint,
    load_direction_checkpoint,
    save_direction_checkpoint,
)
from fruitnet.active.direction_export import export_direction
from fruitnet.active.direction_modules import (
    DetectorBackbone,
    DirectionHead,
    GlobalAvgPool,
    TorchvisionBackbone,
)
from fruitnet.config import config_root
from fruitnet.errors import CheckpointError, ModelConfigError
from fruitnet.models.checkpoint import save_checkpoint

pytestmark = pytest.mark.usefixtures("one_torch_thread")

HEAD = [[-1, 1, "GlobalAvgPool", []], [-1, 1, "DirectionHead", {"hidden": [32, 16]}]]
#: A direction model small enough to train and export in a test: detector Conv blocks, GAP, FC.
TINY = {
    "imgsz": 64,
    "crop_scale": 2.0,
    "backbone": [[-1, 1, "Conv", [8, 3, 2]], [-1, 1, "Conv", [16, 3, 2]]],
    "head": HEAD,
}


def tiny(**top) -> dict:
    return {**TINY, **top}


def tv(arch: str = "resnet18", **args) -> dict:
    return tiny(backbone=[[-1, 1, "TorchvisionBackbone", {"arch": arch, **args}]])


def test_the_parts_are_registered_and_the_shipped_configs_build():
    for name in ("TorchvisionBackbone", "DetectorBackbone", "GlobalAvgPool", "DirectionHead"):
        assert registry.get(name).role == "passthrough"
    assert registry.get("GAP").cls is GlobalAvgPool
    shipped = sorted(p.name for p in (config_root() / "active").glob("*.yaml"))
    assert shipped == ["direction-detector.yaml", "direction-mobilenet.yaml",
                       "direction-resnet18.yaml", "direction-resnet50.yaml"]  # fmt: skip
    model = build_direction_model("direction-resnet18.yaml")  # found by name in configs/active
    assert (model.imgsz, model.crop_scale, model.steps) == (128, 3.0, 3)
    assert (
        sum(p.numel() for p in model.parameters())
        == 11_176_512 + 512 * 256 + 256 + 256 * 128 + 128 + 128 * 9 + 9
    )  # noqa: E501
    assert model(torch.rand(2, 3, 128, 128)).shape == (2, 9)


def test_conv_blocks_channels_are_inferred_and_every_parameter_learns():
    model = build_direction_model(TINY)
    assert [type(m).__name__ for m in model.model] == [
        "Conv",
        "Conv",
        "GlobalAvgPool",
        "DirectionHead",
    ]  # noqa: E501
    assert model.model[3].fc[0].in_features == 16
    model.train()
    (model(torch.rand(3, 3, 64, 64)) * torch.randn(3, 9)).sum().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in model.parameters())


@pytest.mark.parametrize(
    ("cfg", "match"),
    [
        (
            tiny(head=[HEAD[0], [-1, 1, "DirectionHaed", {}]]),
            r"layer 3: unknown module 'DirectionHaed'; did you mean DirectionHead",
        ),
        (
            tiny(head=[HEAD[0], [-1, 1, "DirectionHead", {"hiden": [4]}]]),
            r"layer 3 \(DirectionHead\): unknown argument 'hiden' \(did you mean hidden\?\)",
        ),
        (tiny(head=[[-1, 1, "DirectionHead", {}]]), r"layer 2 \(DirectionHead\).*GlobalAvgPool"),
        (
            tiny(head=[HEAD[0], [-1, 1, "DirectionHead", {"out_features": 6}]]),
            r"must output \[B, 9\] .* got \[1, 6\]",
        ),
        (tiny(head=[[-1, 1, "Detect", [1]]]), r"layer 2 \(Detect\): detection heads"),
        (
            tiny(head=[HEAD[0], [-1, 1, "DirectionHead", {"in_channels": 3}]]),
            "in_channels is inferred",
        ),
        (tiny(imgsz=16), "imgsz must be an integer >= 32"),
        (tiny(crop_scale="big"), "crop_scale must be a finite number"),
        (tv("resnet5"), r"layer 0 \(TorchvisionBackbone\): unknown arch 'resnet5'"),
    ],
)
def test_config_errors_name_the_layer_and_close_matches(cfg, match):
    with pytest.raises(ModelConfigError, match=match):
        build_direction_model(cfg)


def test_an_unknown_config_name_suggests_the_shipped_ones():
    with pytest.raises(fruitnet.ConfigError, match="did you mean direction-resnet18.yaml"):
        build_direction_model("direction-resnet19.yaml")


def test_overrides_and_a_pretrained_file_for_a_model_without_backbone():
    model = build_direction_model(TINY, overrides=["imgsz=96", ("crop_scale", 2.5)])
    assert (model.imgsz, model.crop_scale) == (96, 2.5)
    with pytest.raises(ModelConfigError, match="no layer takes pretrained weights"):
        build_direction_model(TINY, pretrained="weights.pth")


def test_pretrained_torchvision_weights_load_from_a_local_file(tmp_path):
    ref = torchvision.models.mobilenet_v3_small(weights=None)
    path = tmp_path / "mobilenet_v3_small.pth"
    torch.save(ref.state_dict(), path)  # what torchvision's downloads are: a plain state dict
    model = build_direction_model(tv("mobilenet_v3_small"), pretrained=path)
    backbone = model.model[0]
    for key, value in ref.features.state_dict().items():
        torch.testing.assert_close(backbone.body.features.state_dict()[key], value)
    assert model.pretrained_from() == {0: str(path)}
    # the resolved config rebuilds without the file: the weights are in the state dict
    assert model.config()["backbone"][0][3] == {"arch": "mobilenet_v3_small", "pretrained": None,
                                                "frozen": False}  # fmt: skip
    with pytest.raises(ModelConfigError, match="not resnet18 weights: .* missing"):
        build_direction_model(tv("resnet18"), pretrained=path)
    with pytest.raises(ModelConfigError, match="pretrained weights file not found"):
        build_direction_model(tv("resnet18"), pretrained=tmp_path / "none.pth")


def test_a_frozen_backbone_keeps_its_weights_and_batchnorm_statistics():
    with pytest.warns(UserWarning, match="frozen without pretrained weights"):
        model = build_direction_model(tv("resnet18", frozen=True))
    backbone = model.model[0]
    before = {k: v.clone() for k, v in backbone.state_dict().items()}
    optimizer = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=1e-2)
    model.train()
    assert not any(m.training for m in backbone.body.modules())  # BatchNorm stays in eval
    for _ in range(2):
        optimizer.zero_grad()
        model(torch.rand(4, 3, 64, 64)).pow(2).mean().backward()
        optimizer.step()
    for key, value in backbone.state_dict().items():
        torch.testing.assert_close(value, before[key], msg=key)  # running stats included
    assert all(p.grad is None for p in backbone.parameters())
    assert model.model[2].fc[0].weight.grad is not None


def detector_checkpoint(tmp_path):
    det = fruitnet.build_model("yolov8n.yaml", nc=2, names=["apple", "calyx"])
    path = tmp_path / "detector.pt"
    save_checkpoint(path, {"model_yaml": det.config(), "names": dict(det.names), "imgsz": 64,
                           "state_dict": det.state_dict()})  # fmt: skip
    return det, path


def test_detector_backbone_takes_p3_p5_of_a_trained_detector(tmp_path):
    det, path = detector_checkpoint(tmp_path)
    cfg = tiny(backbone=[[-1, 1, "DetectorBackbone", {"features": "p345"}]])
    model = build_direction_model(cfg, pretrained=path)
    backbone = model.model[0]
    assert isinstance(backbone, DetectorBackbone) and backbone.frozen
    assert backbone.levels == [4, 6, 9] and backbone.out_channels == [64, 128, 256]
    assert model.model[2].fc[0].in_features == 64 + 128 + 256
    key = "model.9.cv2.conv.weight"  # SPPF, the last backbone layer
    torch.testing.assert_close(backbone.layers[9].cv2.conv.weight, det.state_dict()[key])
    maps = backbone(torch.rand(1, 3, 64, 64))
    assert [tuple(m.shape[1:]) for m in maps] == [(64, 8, 8), (128, 4, 4), (256, 2, 2)]
    # a direction checkpoint rebuilds the backbone from the stored detector config, no file
    ckpt = save_direction_checkpoint(tmp_path / "dir.pt", model)
    path.unlink()
    again = direction_model_from_checkpoint(ckpt)
    x = torch.rand(2, 3, 64, 64)
    with torch.no_grad():
        torch.testing.assert_close(again(x), model.eval()(x))
    last = build_direction_model(
        tiny(
            backbone=[[-1, 1, "DetectorBackbone", {"features": "last", "model_yaml": det.config()}]]
        )  # noqa: E501
    )
    assert last.model[0].out_channels == 256
    with pytest.raises(ModelConfigError, match="DetectorBackbone needs pretrained"):
        build_direction_model(tiny(backbone=[[-1, 1, "DetectorBackbone", {}]]))


def test_checkpoints_round_trip_and_are_told_apart_from_detectors(tmp_path):
    model = build_direction_model(TINY).eval()
    path = save_direction_checkpoint(tmp_path / "w" / "best.pt", model, epoch=3)
    data = load_direction_checkpoint(path)  # weights_only=True, fruitnet's checks
    assert data["task"] == "direction" and data["epoch"] == 3 and data["imgsz"] == 64
    assert checkpoint_task(path) == "direction"
    again = direction_model_from_checkpoint(path)
    x = torch.rand(2, 3, 64, 64)
    with torch.no_grad():
        torch.testing.assert_close(again(x), model(x))
    _, det = detector_checkpoint(tmp_path)
    assert checkpoint_task(det) is None and checkpoint_task(tmp_path / "none.pt") is None
    with pytest.raises(CheckpointError, match="not a direction-model checkpoint"):
        load_direction_checkpoint(det)
    with pytest.raises(CheckpointError, match="direction-model checkpoint; DetectorBackbone"):
        DetectorBackbone(pretrained=path)


def test_the_predictor_crops_each_fruit_and_returns_millimetres():
    torch.manual_seed(0)
    model = build_direction_model(TINY)
    predictor = DirectionPredictor(model)
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
    boxes = [[20, 30, 60, 70], [100, 10, 150, 40], None]
    steps = predictor.predict_batch([rgb] * 3, boxes)
    assert steps.shape == (3, 3, 3) and steps.dtype == np.float64
    crops = np.stack([target_crop(rgb, b, 2.0, 64) for b in boxes])
    with torch.no_grad():
        want = model(to_tensor(crops)).numpy().reshape(3, 3, 3) * 30.0  # grid units → mm
    np.testing.assert_allclose(steps, want, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(predictor.predict(rgb, boxes[1]), steps[1], rtol=1e-5, atol=1e-5)
    assert not np.allclose(steps[0], steps[1])  # the crop, not the frame, decides
    with pytest.raises(ValueError, match="2 images but 1 boxes"):
        predictor.predict_batch([rgb, rgb], [None])


def test_flip_tta_averages_the_crop_and_its_mirror_image_with_x_mirrored_back():
    torch.manual_seed(0)
    model = build_direction_model(TINY).eval()
    plain, tta = DirectionPredictor(model), DirectionPredictor(model, tta=True)
    rgb = np.random.default_rng(2).integers(0, 255, (120, 160, 3), dtype=np.uint8)
    boxes = [[20, 30, 60, 70], [100, 10, 150, 40]]
    crops = to_tensor(plain.crops([rgb] * 2, boxes))
    with torch.no_grad():
        mirrored = model(crops.flip(-1)).numpy().reshape(2, 3, 3) * 30.0
    mirrored[..., 0] *= -1  # a step right in the mirror image is a step left
    want = (plain.predict_batch([rgb] * 2, boxes) + mirrored) / 2
    got = tta.predict_batch([rgb] * 2, boxes)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    assert not np.allclose(got, plain.predict_batch([rgb] * 2, boxes), atol=1e-3)
    # a mirrored frame gives the mirrored answer exactly (x negated, y and z the same)
    flipped = np.ascontiguousarray(rgb[:, ::-1])
    flipped_boxes = [[160 - b[2], b[1], 160 - b[0], b[3]] for b in boxes]
    back = tta.predict_batch([flipped] * 2, flipped_boxes) * np.array([-1.0, 1.0, 1.0])
    np.testing.assert_allclose(back, got, rtol=1e-4, atol=1e-4)
    assert tta.predict_batch([], None).shape == (0, 3, 3)


def onnx_matches_torch(model, path, size):
    ort = pytest.importorskip("onnxruntime")
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == ["images"]
    meta = session.get_modelmeta().custom_metadata_map
    assert meta["task"] == "direction" and meta["imgsz"] == f"[{size}, {size}]"
    for batch in (1, 2):
        x = torch.rand(batch, 3, size, size)
        with torch.no_grad():
            want = model(x).numpy() * model.label_scale_mm
        (got,) = session.run(None, {"images": x.numpy()})
        assert got.shape == (batch, 9)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-4)
    return meta


@pytest.mark.export
def test_onnx_export_of_a_checkpoint_matches_torch_in_mm(tmp_path):
    torch.manual_seed(0)
    model = build_direction_model(TINY).eval()
    ckpt = save_direction_checkpoint(tmp_path / "best.pt", model)
    path = export_direction(ckpt)
    assert path == tmp_path / "best.onnx"
    meta = onnx_matches_torch(model, path, 64)
    assert meta["output_format"] == "steps_xyz_mm" and meta["label_scale_mm"] == "30.0"
    # the predictor runs the export in ONNX Runtime, crop settings from its metadata
    onnx, eager = DirectionPredictor.from_checkpoint(path), DirectionPredictor(model)
    assert onnx.runtime == "onnx" and (onnx.imgsz, onnx.crop_scale) == (64, 2.0)
    rgb = np.random.default_rng(1).integers(0, 255, (90, 120, 3), dtype=np.uint8)
    boxes = [[10, 20, 40, 60], None]
    want = eager.predict_batch([rgb] * 2, boxes)
    np.testing.assert_allclose(onnx.predict_batch([rgb] * 2, boxes), want, rtol=0, atol=1e-4)
    (tmp_path / "junk.onnx").write_bytes(b"not onnx")
    with pytest.raises(CheckpointError, match="cannot be loaded by ONNX Runtime"):
        DirectionPredictor.from_checkpoint(tmp_path / "junk.onnx")


#: The direction parts, swept like tests/test_module_sweep.py sweeps the detector blocks (whose
#: examples assume feature maps in and out): constructor kwargs, input channels (a vector input
#: when ``vector``) and the output shape for an input ``(B, C, H, W)``.
PART_EXAMPLES = {
    "TorchvisionBackbone": ({"arch": "resnet18"}, 3, False,
                            lambda b, h, w: (b, 512, -(-h // 32), -(-w // 32))),
    "DetectorBackbone": ({"model_yaml": "yolov8n.yaml", "features": "last", "frozen": False}, 3,
                         False, lambda b, h, w: (b, 256, -(-h // 32), -(-w // 32))),
    "GlobalAvgPool": ({"in_channels": 24}, 24, False, lambda b, h, w: (b, 24)),
    "DirectionHead": ({"in_channels": 24, "hidden": [16, 8]}, 24, True, lambda b, h, w: (b, 9)),
}  # fmt: skip
PART_SIZES = ((1, 64, 96), (2, 96, 64))


def part_input(channels: int, vector: bool, size: tuple[int, int, int]) -> torch.Tensor:
    b, h, w = size
    return torch.rand(b, channels) if vector else torch.rand(b, channels, h, w)


def test_every_direction_part_has_a_sweep_example():
    parts = [s.name for s in registry.specs() if s.cls.__module__.endswith("direction_modules")]
    assert sorted(parts) == sorted(PART_EXAMPLES)


@pytest.mark.export
@pytest.mark.parametrize("name", sorted(PART_EXAMPLES))
def test_direction_parts_shapes_gradients_and_onnx(name, tmp_path):
    ort = pytest.importorskip("onnxruntime")
    kwargs, channels, vector, shape = PART_EXAMPLES[name]
    torch.manual_seed(0)
    module = registry.get(name).cls(**kwargs)
    for size in PART_SIZES:  # two non-square inputs, batch and orientation swapped
        with torch.no_grad():
            out = module.eval()(part_input(channels, vector, size))
        assert tuple(out.shape) == shape(*size) and torch.isfinite(out).all()
    x = part_input(channels, vector, PART_SIZES[1]).requires_grad_()
    out = module.train()(x)
    (out * torch.randn_like(out)).sum().backward()
    no_grad = [n for n, p in module.named_parameters() if p.grad is None or not p.grad.any()]
    assert not no_grad and x.grad is not None and x.grad.abs().sum() > 0
    module.eval()
    axes = {0: "batch"} if vector else {0: "batch", 2: "h", 3: "w"}
    path = tmp_path / f"{name}.onnx"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(module, (part_input(channels, vector, PART_SIZES[0]),), str(path),
                          input_names=["x"], output_names=["y"], opset_version=17, dynamo=False,
                          dynamic_axes={"x": axes, "y": {0: "batch"}})  # fmt: skip
    x = part_input(channels, vector, PART_SIZES[1])  # a second input size
    (got,) = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"]).run(
        None, {"x": x.numpy()}
    )
    with torch.no_grad():
        np.testing.assert_allclose(got, module(x).numpy(), rtol=1e-4, atol=1e-4)


@pytest.mark.export
def test_fruitnet_export_routes_a_direction_checkpoint(tmp_path, capsys):
    from fruitnet.cli import main

    model = build_direction_model(TINY).eval()
    ckpt = save_direction_checkpoint(tmp_path / "best.pt", model)
    assert main(["export", "--weights", str(ckpt), "--out", str(tmp_path / "d.onnx")]) == 0
    assert capsys.readouterr().out.strip().endswith("d.onnx")
    onnx_matches_torch(model, tmp_path / "d.onnx", 64)
    assert main(["export", "--weights", str(ckpt), "--nms"]) == 2
    assert "direction-model checkpoint" in capsys.readouterr().err
    from fruitnet.export.onnx_export import export

    with pytest.raises(fruitnet.errors.ExportError, match="direction-model checkpoint"):
        export(ckpt)


def test_parts_check_their_arguments():
    with pytest.raises(ModelConfigError, match="positive ints"):
        GlobalAvgPool(in_channels=[0])
    with pytest.raises(ModelConfigError, match="put GlobalAvgPool before it"):
        DirectionHead(in_channels=[16, 32])
    with pytest.raises(ModelConfigError, match="dropout"):
        DirectionHead(dropout=1.5, in_channels=16)
    with pytest.raises(ModelConfigError, match="features must be"):
        DetectorBackbone(features="p2")
    with pytest.raises(ModelConfigError, match="takes RGB"):
        TorchvisionBackbone(in_channels=4)
    pooled = GlobalAvgPool(in_channels=[2, 3])([torch.ones(1, 2, 4, 4), torch.zeros(1, 3, 2, 2)])
    assert pooled.tolist() == [[1.0, 1.0, 0.0, 0.0, 0.0]]
