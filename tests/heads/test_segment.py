"""The Segment head and Proto: registry, shapes, width scaling, parameter counts, the model around
it, Ultralytics parity and the import of Ultralytics -seg checkpoints."""

from __future__ import annotations

import copy

import pytest
import torch
import torch.nn as nn
import yaml

import fruitnet
from fruitnet import registry
from fruitnet.config import config_root
from fruitnet.errors import ModelConfigError
from fruitnet.heads import Detect, Head, Proto, Segment
from fruitnet.heads.dfl import ExportDFL
from fruitnet.models.checkpoint import load_checkpoint, model_from_checkpoint
from fruitnet.models.weights_import import import_weights

pytestmark = pytest.mark.usefixtures("one_torch_thread")

SMALL = (16, 32, 64)
STRIDES = (8, 16, 32)


def feats(h: int, w: int, batch: int = 2, seed: int = 0) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(batch, c, h // s, w // s, generator=g) for c, s in zip(SMALL, STRIDES)]


def small_head(amodal: bool = False, **kwargs) -> Segment:
    torch.manual_seed(0)
    head = Segment(3, 8, 16, amodal, in_channels=SMALL, **kwargs)
    head.set_strides(STRIDES)
    head.bias_init()
    return head


def n_params(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_registry_entries_and_layout():
    spec = registry.get("Segment")
    assert spec.cls is Segment and spec.role == "head"
    assert spec.context_kwargs == ("cls_branch",) and spec.scaled_args == ("npr",)
    proto = registry.get("Proto")
    assert (
        proto.cls is Proto and proto.role == "block" and proto.scaled_args == ("hidden_channels",)
    )
    assert Head.for_output_format("xywh_cls+masks") is Segment
    assert Segment.loss_names == ("box", "seg", "cls", "dfl") and Segment.mask_count == 1
    with pytest.raises(ValueError, match="no argument"):
        registry.register("Nope", scaled_args=("width",))(type("Nope", (nn.Module,), {}))


def test_proto_shapes_and_submodules():
    proto = Proto(16, 8, 24)
    assert proto(torch.zeros(2, 16, 5, 7)).shape == (2, 8, 10, 14)
    assert [n for n, _ in proto.named_children()] == ["cv1", "upsample", "cv2", "cv3"]
    up = proto.upsample
    assert isinstance(up, nn.ConvTranspose2d) and up.kernel_size == up.stride == (2, 2)
    assert up.bias is not None
    # 3x3 conv + BN, transposed 2x2 conv + bias, 3x3 conv + BN, 1x1 conv + BN
    assert n_params(proto) == 9 * 16 * 24 + 48 + 4 * 24 * 24 + 24 + 9 * 24 * 24 + 48 + 24 * 8 + 16


@pytest.mark.parametrize("amodal", [False, True])
def test_train_and_eval_outputs(amodal: bool):
    head = small_head(amodal).train()
    for m in head.modules():  # train-mode outputs with the BN statistics eval mode uses
        if isinstance(m, nn.BatchNorm2d):
            m.eval()
    x = feats(96, 64)
    a = 12 * 8 + 6 * 4 + 3 * 2
    raw, coeffs, protos = head(x)
    k = 8 * (2 if amodal else 1)
    assert head.mask_count == (2 if amodal else 1) and head.nm == 8
    assert [tuple(r.shape) for r in raw] == [(2, 67, 12, 8), (2, 67, 6, 4), (2, 67, 3, 2)]
    assert coeffs.shape == (2, k, a) and protos.shape == (2, 8, 24, 16)
    head.eval()
    with torch.no_grad():
        pred = head(x)
    decoded, coeffs_eval, protos_eval = pred
    assert decoded.shape == (2, 4 + 3, a)
    torch.testing.assert_close(head.decode((raw, coeffs, protos))[0], decoded)
    # Detect with the same box/class weights decodes the same boxes and scores.
    det = Detect(3, in_channels=SMALL)
    det.load_state_dict({k: v for k, v in head.state_dict().items() if k.split(".")[0] in
                         ("cv2", "cv3", "dfl")})  # fmt: skip
    det.set_strides(STRIDES)
    with torch.no_grad():
        torch.testing.assert_close(det.eval()(x), decoded)
    boxes, scores = Segment.split_decoded(pred)
    want_boxes, want_scores = Detect.split_decoded(decoded)
    assert torch.equal(boxes, want_boxes) and torch.equal(scores, want_scores)
    c, p = Segment.split_masks(pred)
    assert c.shape == (2, a, k) and torch.equal(c, coeffs_eval.transpose(1, 2))
    assert p is protos_eval
    assert Detect.split_masks(decoded) is None
    if amodal:
        assert head.loss_names == ("box", "seg", "cls", "dfl", "amodal")
        # The amodal coefficients come from cv5: zeroing it changes only the second half.
        with torch.no_grad():
            for m in head.cv5.modules():
                if isinstance(m, nn.Conv2d) and m.bias is not None:
                    m.weight.zero_()
                    m.bias.zero_()
            again = head(x)[1]
        assert torch.equal(again[:, :8], coeffs_eval[:, :8]) and (again[:, 8:] == 0).all()
    with pytest.raises(TypeError, match="train-mode tuple"):
        head.decode(raw)


def test_arguments_are_checked():
    with pytest.raises(ValueError, match="amodal must be true or false"):
        Segment(3, 8, 16, "yes", in_channels=SMALL)
    with pytest.raises(ValueError, match="npr must be a positive int"):
        Segment(3, 8, 0, in_channels=SMALL)


def test_prepare_export_keeps_outputs():
    head = small_head(True).eval()
    x = feats(64, 96)
    with torch.no_grad():
        before = head(x)
        head.prepare_export()
        after = head(x)
    assert isinstance(head.dfl, ExportDFL)
    for b, a in zip(before, after):
        torch.testing.assert_close(a, b, atol=1e-4, rtol=1e-5)


PARAMS = [  # measured with Ultralytics 8.4.190 (unfused)
    ("yolov8n-seg.yaml", 80, 3_409_968),
    ("yolov8n-seg.yaml", 1, 3_263_811),
    ("yolo11n-seg.yaml", 80, 2_876_848),
    ("yolo11n-seg.yaml", 1, 2_842_803),
    ("yolov8s-seg.yaml", 80, 11_821_056),
    ("yolov8s-seg.yaml", 1, 11_790_483),
]


@pytest.mark.parametrize(("config", "nc", "params"), PARAMS)
def test_parameter_counts_match_ultralytics(config: str, nc: int, params: int):
    model = fruitnet.build_model(config, nc=nc)
    assert n_params(model) == params
    assert isinstance(model.head, Segment) and model.head.nm == 32


def test_npr_is_width_scaled_like_an_output_channel(tmp_path):
    assert fruitnet.build_model("yolov8n-seg.yaml", nc=1).head.npr == 64  # 256 x 0.25
    assert fruitnet.build_model("yolov8s-seg.yaml", nc=1).head.npr == 128
    assert fruitnet.build_model("yolo11n-seg.yaml", nc=1).head.cls_branch == "dwconv"
    cfg = {
        "nc": 2,
        "scales": {"n": [0.33, 0.25, 1024], "t": [0.33, 0.25, 96],
                   "w": [0.33, 20.0, 1024]},
        "backbone": [[-1, 1, "Conv", [64, 3, 8]], [-1, 1, "Conv", [64, 3, 2]],
                     [-1, 1, "Conv", [64, 3, 2]]],
        "head": [[[0, 1, 2], 1, "Segment", ["nc", 16, 200]]],
    }  # fmt: skip
    assert fruitnet.build_model(cfg, scale="n").head.npr == 56  # ceil(200 x 0.25 / 8) x 8
    assert fruitnet.build_model(cfg, scale="t").head.npr == 24  # min(200, 96) x 0.25
    assert fruitnet.build_model(cfg, scale="n").head.nm == 16  # nm is not scaled
    cfg["head"] = [[[0, 1, 2], 1, "Segment", ["nc"]]]
    assert fruitnet.build_model(cfg, scale="n").head.npr == 256  # a default is used as is
    cfg["head"] = [[[0, 1, 2], 1, "Segment", ["nc", 16, 1024]]]
    with pytest.raises(ModelConfigError, match=r"layer 3 \(Segment\): 20480 npr .* more than"):
        fruitnet.build_model(cfg, scale="w")  # 1024 x 20
    cfg["head"] = [[[0, 1, 2], 1, "Segment", ["nc", 16, "many"]]]
    with pytest.raises(ModelConfigError, match="npr must be a positive int, got 'many'"):
        fruitnet.build_model(cfg, scale="n")
    # Proto as a YAML block: hidden channels scaled too.
    cfg["head"] = [[-1, 1, "Proto", [32, 256]], [[0, 1, 2], 1, "Segment", ["nc"]]]
    model = fruitnet.build_model(cfg, scale="n")
    assert model.model[3].cv1.conv.out_channels == 64 and model.model[3].cv3.conv.out_channels == 8


def test_in_a_detection_model_probe_train_fuse_info():
    data = yaml.safe_load((config_root() / "models" / "yolov8-faster-se-seg.yaml").read_text())
    data["head"][-1][-1] = ["nc", 32, 256, True]  # the amodal variant
    model = fruitnet.build_model(data, nc=2, scale="n")
    assert model.stride.tolist() == [8.0, 16.0, 32.0] and model.head.mask_count == 2
    assert isinstance(model.model[10], nn.Module) and model.model[10].type == "SE"
    x = torch.rand(2, 3, 96, 64)
    model.train()
    raw, coeffs, protos = model(x)
    assert (
        len(raw) == 3 and coeffs.shape == (2, 64, 96 + 24 + 6) and protos.shape == (2, 32, 24, 16)
    )
    model.eval()
    with torch.no_grad():
        before = model(x)
        fused = copy.deepcopy(model).fuse()
        after = fused(x)
    assert not any(isinstance(m, nn.BatchNorm2d) for m in fused.modules())
    for b, a in zip(before, after):
        torch.testing.assert_close(a, b, atol=1e-3, rtol=1e-4)
    text = model.info()
    assert "Segment" in text and f"{n_params(model):,} parameters" in text


def _perturb_bn(model: nn.Module, seed: int = 0) -> None:
    gen = torch.Generator().manual_seed(seed)
    for m in model.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.running_mean.copy_(torch.rand(m.running_mean.shape, generator=gen) * 0.2 - 0.1)
            m.running_var.copy_(torch.rand(m.running_var.shape, generator=gen) * 1.5 + 0.5)


@pytest.mark.parametrize(("config", "nc"), [("yolov8n-seg.yaml", 80), ("yolo11n-seg.yaml", 1)])
def test_outputs_match_ultralytics_with_weights_copied_by_order(config: str, nc: int):
    tasks = pytest.importorskip("ultralytics.nn.tasks")
    torch.manual_seed(0)
    ref = tasks.SegmentationModel(config, nc=nc, verbose=False)
    _perturb_bn(ref)
    model = fruitnet.build_model(config, nc=nc)
    ours, theirs = model.state_dict(), ref.state_dict()
    assert list(ours) == list(theirs)  # same names, same order
    with torch.no_grad():
        for target, source in zip(ours.values(), theirs.values()):
            target.copy_(source)
    model.eval(), ref.eval()
    x = torch.rand(2, 3, 96, 128, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        (want, want_protos), _ = ref(x)
        decoded, coeffs, protos = model(x)
    assert want.shape == (2, 4 + nc + 32, 12 * 16 + 6 * 8 + 3 * 4)
    assert (decoded - want[:, : 4 + nc]).abs().max() <= 1e-4
    assert (coeffs - want[:, 4 + nc :]).abs().max() <= 1e-4
    assert (protos - want_protos).abs().max() <= 1e-4 and protos.shape == (2, 32, 24, 32)


def test_ultralytics_seg_checkpoint_imports_with_same_outputs(tmp_path):
    tasks = pytest.importorskip("ultralytics.nn.tasks")
    torch.manual_seed(0)
    ref = tasks.SegmentationModel("yolov8n-seg.yaml", nc=2, verbose=False)
    _perturb_bn(ref)
    ref.names = {0: "apple", 1: "leaf"}
    ema = copy.deepcopy(ref).half()
    src = tmp_path / "yolov8n-seg.pt"
    torch.save({"epoch": 5, "best_fitness": 0.3, "model": None, "ema": ema, "updates": 10,
                "optimizer": None, "train_args": {"imgsz": 640, "task": "segment"},
                "date": "2025-01-01", "version": "8.4.190"}, src)  # fmt: skip
    out = tmp_path / "imported.pt"
    model, report = import_weights(src, "yolov8n-seg.yaml", out=out)
    n = len(model.state_dict())
    assert len(report.matched) == n and not report.shape_mismatch and not report.unexpected
    assert model.names == {0: "apple", 1: "leaf"} and isinstance(model.head, Segment)
    reference = ema.float().eval()
    x = torch.rand(1, 3, 64, 96, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        (want, want_protos), _ = reference(x)
        got = model(x)
        again = model_from_checkpoint(load_checkpoint(out)).eval()(x)
    for pred in (got, again):
        assert (pred[0] - want[:, :6]).abs().max() <= 1e-4
        assert (pred[1] - want[:, 6:]).abs().max() <= 1e-4
        assert (pred[2] - want_protos).abs().max() <= 1e-4


def test_keyword_form_resolves_nc_and_builds_the_amodal_head():
    """``Segment, {nc: nc, amodal: true}``: the mapping's "nc" is the model's class count (not
    the head's default 80) and npr is width-scaled as in the positional form."""
    data = yaml.safe_load((config_root() / "models" / "yolov8-seg.yaml").read_text())
    data["head"][-1][-1] = {"nc": "nc", "nm": 32, "npr": 256, "amodal": True}
    model = fruitnet.build_model(data, nc=2, scale="n")
    positional = fruitnet.build_model("yolov8n-seg-amodal.yaml", nc=2)
    assert model.head.nc == 2 and model.head.mask_count == 2
    assert sum(p.numel() for p in model.parameters()) == sum(
        p.numel() for p in positional.parameters()
    )
