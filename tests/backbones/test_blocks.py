"""Feature blocks against Ultralytics' ``nn/modules/block.py`` (8.4.190 as oracle if installed)."""

from __future__ import annotations

import pytest
import torch
import torch.nn as nn

from fruitnet import registry
from fruitnet.backbones import (
    C2PSA,
    C3,
    SPPF,
    A2C2f,
    AAttn,
    ABlock,
    Bottleneck,
    C2f,
    C2fFaster,
    C3k,
    C3k2,
    DropPath,
    FasterBlock,
    PConv,
    PSABlock,
)


def n_params(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def randomize_bn(module: nn.Module) -> None:
    """Non-trivial BatchNorm statistics, so eval outputs depend on every BN buffer."""
    for m in module.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 1.5)
            nn.init.uniform_(m.weight, 0.5, 1.5)
            nn.init.uniform_(m.bias, -0.5, 0.5)


# (fruitnet class, Ultralytics class name, positional args valid for both, input channels)
ORACLE_CASES = [
    (Bottleneck, "Bottleneck", (32, 32, True, 1, (1, 3)), 32),
    (C2f, "C2f", (32, 48, 2, True), 32),
    (C2f, "C2f", (24, 40, 1, False, 1, 0.33), 24),  # int(40 * 0.33) = 13: truncation
    (C3, "C3", (32, 48, 2), 32),
    (C3k, "C3k", (32, 48, 2), 32),
    (C3k2, "C3k2", (32, 64, 2, False, 0.25), 32),
    (C3k2, "C3k2", (32, 48, 1, True), 32),
    (SPPF, "SPPF", (64, 48, 5), 64),
    (C2PSA, "C2PSA", (256, 256, 1), 256),  # c = 128 → 2 heads
    (A2C2f, "A2C2f", (64, 128, 2, True, 4), 64),
    (A2C2f, "A2C2f", (128, 128, 1, True, 1, True, 1.2), 128),
    (A2C2f, "A2C2f", (64, 64, 1, False), 64),
    (PSABlock, "PSABlock", (128, 0.5, 2), 128),
    (AAttn, "AAttn", (64, 2, 4), 64),
    (ABlock, "ABlock", (64, 2, 1.2, 2), 64),
]


@pytest.mark.parametrize(
    ("ours", "theirs", "args", "c_in"),
    ORACLE_CASES,
    ids=[f"{c[1]}{c[2]}" for c in ORACLE_CASES],
)
def test_matches_ultralytics_weights_and_outputs(ours, theirs, args, c_in) -> None:
    block = pytest.importorskip("ultralytics.nn.modules.block")
    torch.manual_seed(0)
    reference = getattr(block, theirs)(*args)
    if theirs == "SPPF":
        reference.cv1.act = nn.SiLU()  # 8.4 leaves it linear for YOLO26; v5/v8/11 YAMLs use SiLU
    module = ours(*args)
    theirs_sd, ours_sd = reference.state_dict(), module.state_dict()
    # Same names, order and shapes: a checkpoint importer can map by order and shape.
    assert list(ours_sd) == list(theirs_sd)
    assert [t.shape for t in ours_sd.values()] == [t.shape for t in theirs_sd.values()]
    assert n_params(module) == n_params(reference)
    randomize_bn(reference)
    module.load_state_dict(reference.state_dict())
    x = torch.randn(2, c_in, 12, 20)
    with torch.no_grad():
        torch.testing.assert_close(module.eval()(x), reference.eval()(x), atol=1e-5, rtol=1e-5)


def test_c2f_family_splits_instead_of_chunking(monkeypatch) -> None:
    def no_chunk(*args, **kwargs):
        raise AssertionError("chunk() used in forward; use split() for a clean ONNX graph")

    monkeypatch.setattr(torch.Tensor, "chunk", no_chunk)
    x = torch.randn(1, 16, 8, 8)
    for module in (C2f(16, 32, 1), C3k2(16, 32, 1), C2fFaster(16, 32, 1)):
        assert module(x).shape == (1, 32, 8, 8)


def test_registry_metadata() -> None:
    for name in ("C3", "C2f", "C3k2", "C3k", "C2PSA", "A2C2f", "C2fFaster"):
        assert registry.get(name).repeat_aware, name
    for name in ("Bottleneck", "SPPF", "FasterBlock"):
        assert not registry.get(name).repeat_aware, name
        assert registry.get(name).role == "block"
    c3k2 = registry.get("C3k2")
    assert {s: dict(kw) for s, kw in c3k2.scale_kwargs.items()} == {s: {"c3k": True} for s in "mlx"}
    assert dict(c3k2.context) == {"cls_branch": "dwconv"}
    a2c2f = registry.get("A2C2f")
    assert dict(a2c2f.scale_kwargs["l"]) == dict(a2c2f.scale_kwargs["x"])
    assert dict(a2c2f.scale_kwargs["l"]) == {"residual": True, "mlp_ratio": 1.2}
    assert "n" not in a2c2f.scale_kwargs and dict(a2c2f.context) == {"cls_branch": "dwconv"}
    assert registry.get("C2f-Faster").cls is registry.get("C2f_Faster").cls is C2fFaster


def test_hidden_widths_and_inner_blocks() -> None:
    plain = C3k2(64, 128, 1, c3k=False)  # c = 64; half-width bottleneck (e=0.5)
    assert isinstance(plain.m[0], Bottleneck) and plain.m[0].cv1.conv.out_channels == 32
    deep = C3k2(64, 128, 1, c3k=True)
    assert isinstance(deep.m[0], C3k) and len(deep.m[0].m) == 2
    assert C2f(64, 128, 1).m[0].cv1.conv.out_channels == 64  # full width (e=1.0)
    assert C2f(64, 128, 3).cv2.conv.in_channels == (2 + 3) * 64
    assert C3(64, 128, 1).m[0].cv1.conv.kernel_size == (1, 1)
    assert C3k(64, 128, 1).m[0].cv1.conv.kernel_size == (3, 3)
    assert C2PSA(256, 256).m[0].attn.num_heads == 2
    assert C2PSA(64, 64).m[0].attn.num_heads == 1  # max(c // 64, 1)
    assert A2C2f(128, 256, 1).m[0][0].attn.num_heads == 4  # c_ = 128 → c_ // 32
    assert SPPF(128, 256).cv2.conv.in_channels == 4 * 64


def test_invalid_channel_arguments_raise() -> None:
    with pytest.raises(ValueError, match="multiple of 32"):
        A2C2f(64, 48, 1)
    with pytest.raises(ValueError, match="residual"):
        A2C2f(64, 128, 1, True, 1, True)
    with pytest.raises(ValueError, match="C2PSA"):
        C2PSA(64, 128)


def test_a2c2f_layer_scale_residual() -> None:
    torch.manual_seed(0)
    module = A2C2f(64, 64, 1, True, 1, True).eval()
    assert torch.equal(module.gamma, torch.full((64,), 0.01))
    x = torch.randn(1, 64, 8, 12)
    with torch.no_grad():
        branch = module.cv2(torch.cat([module.cv1(x), module.m[0](module.cv1(x))], 1))
        torch.testing.assert_close(module(x), x + 0.01 * branch)
    assert A2C2f(64, 64, 1).gamma is None  # no layer scale without residual


@pytest.mark.parametrize("area", [1, 2])
def test_area_attention_is_restricted_to_its_rows(area: int) -> None:
    """Rows 8-15 form the second area of a 16×8 map; they must not reach the first area."""
    torch.manual_seed(0)
    attn = AAttn(32, 1, area=area).eval()
    x = torch.randn(1, 32, 16, 8)
    x2 = x.clone()
    x2[:, :, 15] += 1.0
    with torch.no_grad():
        delta = (attn(x) - attn(x2))[:, :, :5].abs().max().item()  # rows the 7×7 pe cannot reach
    assert (delta == 0.0) if area == 2 else (delta > 1e-4)


@pytest.mark.parametrize("channels", [16, 32, 64, 128])
def test_faster_block_parameter_formula(channels: int) -> None:
    c = channels
    # PConv 3×3 on C/4, 1×1 C→2C, BN(2C) weight+bias, 1×1 2C→C without bias or BN.
    assert n_params(FasterBlock(c, c)) == 9 * (c // 4) ** 2 + 4 * c * c + 4 * c


def test_pconv_convolves_only_the_first_quarter() -> None:
    torch.manual_seed(0)
    pconv = PConv(32)
    x = torch.randn(1, 32, 6, 10)
    y = pconv(x)
    assert torch.equal(y[:, 8:], x[:, 8:])
    torch.testing.assert_close(y[:, :8], pconv.partial_conv3(x[:, :8]))


def test_drop_path() -> None:
    torch.manual_seed(0)
    drop = DropPath(0.5)
    x = torch.ones(4000, 3, 2, 2)
    assert drop.eval()(x) is x
    y = drop.train()(x)
    per_sample = y.flatten(1)
    assert set(per_sample.unique().tolist()) == {0.0, 2.0}  # whole samples, rescaled by 1/keep
    assert (per_sample.std(1) == 0).all()
    assert abs(y.mean().item() - 1.0) < 0.05


def test_c2f_faster_ignores_shortcut_and_is_deterministic_in_eval() -> None:
    torch.manual_seed(0)
    module = C2fFaster(32, 64, 2, True).eval()
    assert n_params(module) == n_params(C2fFaster(32, 64, 2, False))
    assert all(isinstance(m, FasterBlock) for m in module.m)
    x = torch.randn(1, 32, 8, 8)
    with torch.no_grad():
        assert torch.equal(module(x), module(x))


@pytest.mark.parametrize(
    ("nc", "expected"),
    [(80, 2_452_000), pytest.param(1, 2_305_843, marks=pytest.mark.slow)],
)
def test_yolov8n_with_c2f_faster_matches_reference_count(nc: int, expected: int) -> None:
    """Ultralytics 8.4.190 count: yolov8n with every C2f → C2f-Faster; the rest is Ultralytics'."""
    tasks = pytest.importorskip("ultralytics.nn.tasks")
    block = pytest.importorskip("ultralytics.nn.modules.block")
    model = tasks.DetectionModel("yolov8n.yaml", nc=nc, verbose=False)
    for i, layer in enumerate(model.model):
        if type(layer) is block.C2f:
            c1, c2 = layer.cv1.conv.in_channels, layer.cv2.conv.out_channels
            model.model[i] = C2fFaster(c1, c2, len(layer.m))
    assert n_params(model) == expected
