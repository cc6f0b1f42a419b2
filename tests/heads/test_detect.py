"""Detection heads: registry entries, shapes, decode, parameter counts, Ultralytics parity, ONNX."""

from __future__ import annotations

import io
import math

import pytest
import torch
import torch.nn as nn

import fruitnet.heads  # noqa: F401  (registers the heads)
from fruitnet import registry
from fruitnet.heads import DFL, AnchorDetect, Detect

V8N = (64, 128, 256)
SMALL = (16, 32, 64)
STRIDES = (8, 16, 32)


def feats(channels, h: int, w: int, batch: int = 2):
    return [torch.randn(batch, c, h // s, w // s) for c, s in zip(channels, STRIDES)]


def n_params(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_registry_entries():
    spec = registry.get("Detect")
    assert spec.role == "head" and spec.context_kwargs == ("cls_branch",)
    assert registry.get("YOLOv5Detect").cls is AnchorDetect
    assert registry.get("AnchorDetect").role == "head"


@pytest.mark.parametrize("branch", ["conv", "dwconv"])
def test_detect_shapes(branch: str):
    head = Detect(3, cls_branch=branch, in_channels=SMALL)
    head.set_strides(STRIDES)
    x = feats(SMALL, 96, 64)
    raw = head(x)
    assert [tuple(r.shape) for r in raw] == [(2, 67, 12, 8), (2, 67, 6, 4), (2, 67, 3, 2)]
    head.eval()
    out = head(x)
    assert out.shape == (2, 7, 96 + 24 + 6)
    assert (out[:, 4:] > 0).all() and (out[:, 4:] < 1).all()
    raw640 = [torch.zeros(1, 67, 640 // s, 640 // s) for s in STRIDES]
    assert head.decode(raw640).shape == (1, 7, 8400)
    with pytest.raises(ValueError, match="cls_branch"):
        Detect(3, cls_branch="dw", in_channels=SMALL)


def test_detect_decode_hand_made():
    """One level, stride 8, 2×3 cells: a peaked DFL distribution decodes to a known box."""
    nc, reg_max = 2, 16
    head = Detect(nc, in_channels=[16]).eval()
    head.set_strides([8])
    raw = torch.full((1, 4 * reg_max + nc, 2, 3), -30.0)
    # Cell (row 1, col 2) → anchor index 5, point (2.5, 1.5) grid units.
    for side, bins in enumerate(((2,), (3,), (4,), (1, 2))):  # l=2, t=3, r=4, b=1.5
        for k in bins:
            raw[0, side * reg_max + k, 1, 2] = 0.0
    raw[0, 4 * reg_max :, 1, 2] = torch.tensor([0.0, math.log(3)])  # scores 0.5, 0.75
    out = head.decode([raw])
    assert out.shape == (1, 4 + nc, 6)
    x1, y1, x2, y2 = 2.5 - 2, 1.5 - 3, 2.5 + 4, 1.5 + 1.5
    expected = [8 * (x1 + x2) / 2, 8 * (y1 + y2) / 2, 8 * (x2 - x1), 8 * (y2 - y1), 0.5, 0.75]
    torch.testing.assert_close(out[0, :, 5], torch.tensor(expected), atol=1e-4, rtol=1e-5)


def test_dfl_expectation():
    dfl = DFL(16)
    assert not any(p.requires_grad for p in dfl.parameters())
    logits = torch.full((1, 64, 1), -1e4)
    for side, k in enumerate((0, 5, 15, 7)):
        logits[0, side * 16 + k] = 0.0
    assert dfl(logits).view(-1).tolist() == [0.0, 5.0, 15.0, 7.0]
    assert dfl(torch.zeros(1, 64, 1)).view(-1).tolist() == pytest.approx([7.5] * 4)


# yolov8n / yolov5u heads ("conv") and YOLO11/12 heads ("dwconv"), counted with Ultralytics 8.4.190.
PARAMS = {
    ("conv", 80): 897_664,
    ("conv", 1): 751_507,
    ("dwconv", 80): 464_912,
    ("dwconv", 1): 430_867,
}


@pytest.mark.parametrize(("branch", "nc"), list(PARAMS))
def test_detect_param_count(branch: str, nc: int):
    assert n_params(Detect(nc, cls_branch=branch, in_channels=V8N)) == PARAMS[branch, nc]


@pytest.fixture
def ultra_detect(monkeypatch):
    head_mod = pytest.importorskip("ultralytics.nn.modules.head")

    def build(nc: int, branch: str, ch):
        monkeypatch.setattr(head_mod.Detect, "legacy", branch == "conv")
        return head_mod.Detect(nc, ch=ch)

    return build


@pytest.mark.parametrize("branch", ["conv", "dwconv"])
@pytest.mark.parametrize("nc", [1, 80])
def test_detect_matches_ultralytics_structure(ultra_detect, branch: str, nc: int):
    ours, ref = Detect(nc, cls_branch=branch, in_channels=V8N), ultra_detect(nc, branch, V8N)
    assert n_params(ours) == n_params(ref)
    ours_sd, ref_sd = ours.state_dict(), ref.state_dict()
    assert list(ours_sd) == list(ref_sd)
    assert [v.shape for v in ours_sd.values()] == [v.shape for v in ref_sd.values()]


@pytest.mark.parametrize("branch", ["conv", "dwconv"])
def test_detect_outputs_match_ultralytics(ultra_detect, branch: str):
    torch.manual_seed(0)
    ref = ultra_detect(3, branch, SMALL)
    ref.stride = torch.tensor(STRIDES, dtype=torch.float32)
    ref.bias_init()
    ours = Detect(3, cls_branch=branch, in_channels=SMALL)
    ours.set_strides(STRIDES)
    ours.bias_init()
    # Same init formula → identical biases; then copy every weight by order.
    for (name, a), b in zip(ours.named_parameters(), ref.parameters()):
        if name.endswith("bias") and name.split(".")[2] == "2":
            torch.testing.assert_close(a, b)
    ours.load_state_dict(ref.state_dict())
    x = feats(SMALL, 96, 64)
    raw_ref = ref.train()(x)
    raw = ours.train()(x)
    torch.testing.assert_close(raw[0][:, :64].flatten(2), raw_ref["boxes"][..., : 12 * 8])
    torch.testing.assert_close(torch.cat([r[:, 64:].flatten(2) for r in raw], 2), raw_ref["scores"])
    out_ref, _ = ref.eval()(x)
    torch.testing.assert_close(ours.eval()(x), out_ref)


def test_detect_bias_init_and_stride_errors():
    head = Detect(80, in_channels=SMALL)
    assert head.stride.tolist() == [0.0, 0.0, 0.0]
    assert "stride" not in head.state_dict()  # strides come from the model's probe
    with pytest.raises(RuntimeError, match="set_strides"):
        head.bias_init()
    with pytest.raises(RuntimeError, match="set_strides"):
        head.eval()(feats(SMALL, 64, 64))
    head.set_strides(STRIDES)
    head.bias_init()
    for box, cls, s in zip(head.cv2, head.cv3, STRIDES):
        assert box[-1].bias.unique().tolist() == [2.0]
        assert cls[-1].bias[0].item() == pytest.approx(math.log(5 / 80 / (640 / s) ** 2))


def test_detect_anchor_cache():
    head = Detect(2, in_channels=SMALL).eval()
    head.set_strides(STRIDES)
    head(feats(SMALL, 64, 64))
    cached = head._anchors
    head(feats(SMALL, 64, 64, batch=3))
    assert head._anchors is cached  # same spatial shape: reused
    head(feats(SMALL, 64, 96))
    assert head._anchors is not cached and head._anchors.shape == (2, 8 * 12 + 4 * 6 + 2 * 3)


def test_anchor_detect_shapes_and_params():
    head = AnchorDetect(2, in_channels=SMALL)
    head.stride = STRIDES
    x = feats(SMALL, 96, 64)
    raw = head(x)
    assert [tuple(r.shape) for r in raw] == [(2, 3, 12, 8, 7), (2, 3, 6, 4, 7), (2, 3, 3, 2, 7)]
    assert head.eval()(x).shape == (2, 3 * (96 + 24 + 6), 7)
    # yolov5n head: 3·(nc + 5) outputs per level on 64/128/256 channels.
    assert n_params(AnchorDetect(1, in_channels=V8N)) == 8_118
    assert n_params(AnchorDetect(80, in_channels=V8N)) == 115_005
    assert list(head.state_dict())[:3] == ["anchors", "m.0.weight", "m.0.bias"]
    with pytest.raises(ValueError, match="anchor levels"):
        AnchorDetect(2, in_channels=SMALL[:2])


def test_anchor_detect_strides_divide_anchors_once():
    head = AnchorDetect(1, in_channels=SMALL)
    pixels = head.anchors.clone()
    head.set_strides(STRIDES)
    torch.testing.assert_close(head.anchors, pixels / torch.tensor(STRIDES).view(3, 1, 1))
    head.stride = torch.tensor(STRIDES, dtype=torch.float32)  # setting again: no double division
    torch.testing.assert_close(head.anchors, pixels / torch.tensor(STRIDES).view(3, 1, 1))
    assert head.anchors[0, 0].tolist() == [10 / 8, 13 / 8]


def test_anchor_detect_decode_and_bias_init():
    nc = 2
    head = AnchorDetect(nc, in_channels=SMALL).eval()
    head.stride = STRIDES
    raw = [torch.zeros(1, 3, 64 // s, 48 // s, nc + 5) for s in STRIDES]
    out = head.decode(raw)
    # Zero logits: σ = 0.5 → the cell centre and exactly the pixel anchor.
    row = out[0, 1 * 8 * 6 + 2 * 6 + 4]  # level 0, anchor 1, cell (row 2, col 4)
    assert row.tolist() == pytest.approx([8 * 4.5, 8 * 2.5, 16.0, 30.0, 0.5, 0.5, 0.5])
    last = out[0, -1]  # level 2, anchor 2, last cell (row 1, col 0)
    assert last.tolist() == pytest.approx([32 * 0.5, 32 * 1.5, 373.0, 326.0, 0.5, 0.5, 0.5])
    before = [conv.bias.detach().clone().view(3, nc + 5) for conv in head.m]
    head.bias_init()  # adds the priors to PyTorch's default bias init, as YOLOv5 does
    for conv, prior, s in zip(head.m, before, STRIDES):
        delta = conv.bias.detach().view(3, nc + 5) - prior
        torch.testing.assert_close(delta[:, :4], torch.zeros(3, 4))
        torch.testing.assert_close(delta[:, 4], torch.full((3,), math.log(8 / (640 / s) ** 2)))
        torch.testing.assert_close(
            delta[:, 5:], torch.full((3, nc), math.log(0.6 / (nc - 0.99999)))
        )


@pytest.mark.parametrize("head_cls", [Detect, AnchorDetect])
def test_every_parameter_gets_a_gradient(head_cls):
    head = head_cls(2, in_channels=SMALL)
    head.set_strides(STRIDES)
    sum(r.float().pow(2).mean() for r in head(feats(SMALL, 64, 64))).backward()
    for name, p in head.named_parameters():
        assert (p.grad is not None) == p.requires_grad, name
    assert [n for n, p in head.named_parameters() if not p.requires_grad] in (
        [],
        ["dfl.conv.weight"],
    )


class _Pyramid(nn.Module):
    """Stand-in backbone: strided average pools + 1×1 convs, so the head sees dynamic shapes."""

    def __init__(self, head: nn.Module) -> None:
        super().__init__()
        self.proj = nn.ModuleList(nn.Conv2d(3, c, 1) for c in SMALL)
        self.head = head

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head([p(nn.functional.avg_pool2d(x, s)) for p, s in zip(self.proj, STRIDES)])


@pytest.mark.export
@pytest.mark.parametrize("head_cls", [Detect, AnchorDetect])
def test_onnx_export_dynamic_shapes(head_cls):
    ort = pytest.importorskip("onnxruntime")
    head = head_cls(2, in_channels=SMALL)
    head.set_strides(STRIDES)
    head.bias_init()
    model = _Pyramid(head).eval()
    buf = io.BytesIO()
    torch.onnx.export(
        model,
        torch.rand(1, 3, 64, 96),
        buf,
        dynamo=False,
        opset_version=17,
        input_names=["images"],
        output_names=["output0"],
        dynamic_axes={"images": {0: "batch", 2: "height", 3: "width"}, "output0": {0: "batch"}},
    )
    session = ort.InferenceSession(buf.getvalue(), providers=["CPUExecutionProvider"])
    x = torch.rand(2, 3, 128, 160)  # a second size
    got = session.run(None, {"images": x.numpy()})[0]
    with torch.no_grad():
        want = model(x)
    torch.testing.assert_close(torch.from_numpy(got), want, atol=1e-3, rtol=1e-4)
