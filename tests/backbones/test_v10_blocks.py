"""YOLOv10 blocks (SCDown, RepVGGDW, CIB, C2fCIB, PSA) against Ultralytics 8.4.190, plus the
RepVGGDW re-parameterisation and C2fCIB's per-scale (rank-guided) switch."""

from __future__ import annotations

import pytest
import torch
import torch.nn as nn

import fruitnet
from fruitnet.backbones.csp import Bottleneck, C2f
from fruitnet.backbones.v10 import CIB, PSA, C2fCIB, RepVGGDW, SCDown
from fruitnet.errors import ModelConfigError

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _randomise_bn(module: nn.Module, seed: int = 0) -> None:
    """Non-trivial BatchNorm statistics and affine terms, so a missed buffer or a wrong fold
    shows in the outputs."""
    gen = torch.Generator().manual_seed(seed)
    for m in module.modules():
        if isinstance(m, nn.BatchNorm2d):
            for t, low, high in ((m.running_mean, -0.2, 0.2), (m.running_var, 0.5, 2.0),
                                 (m.weight, 0.5, 1.5), (m.bias, -0.2, 0.2)):  # fmt: skip
                t.data.copy_(torch.rand(t.shape, generator=gen) * (high - low) + low)


def _same_as_ultralytics(ours: nn.Module, ref: nn.Module, x: torch.Tensor) -> float:
    """Copy Ultralytics' weights into ``ours`` by name (keys and shapes must agree exactly) and
    return the largest output difference in eval mode."""
    _randomise_bn(ref)
    ref_state = ref.state_dict()
    assert [(k, tuple(v.shape)) for k, v in ours.state_dict().items()] == [
        (k, tuple(v.shape)) for k, v in ref_state.items()
    ]
    ours.load_state_dict(ref_state)
    ours.eval(), ref.eval()
    with torch.no_grad():
        return float((ours(x) - ref(x)).abs().max())


@pytest.fixture(scope="module")
def block():
    return pytest.importorskip("ultralytics.nn.modules.block")


def test_scdown_matches_ultralytics_and_counts(block):
    ours = SCDown(32, 48, 3, 2)
    # point-wise 32·48 + depth-wise 9·48 weights, two BatchNorms of 48
    assert sum(p.numel() for p in ours.parameters()) == 32 * 48 + 9 * 48 + 4 * 48
    x = torch.randn(2, 32, 15, 20)
    assert ours(x).shape == (2, 48, 8, 10)
    assert _same_as_ultralytics(ours, block.SCDown(32, 48, 3, 2), x) < 1e-5


def test_repvggdw_matches_ultralytics_and_reparameterises(block):
    ours, ref = RepVGGDW(24), block.RepVGGDW(24)
    x = torch.randn(2, 24, 13, 11)
    assert _same_as_ultralytics(ours, ref, x) < 1e-5
    with torch.no_grad():
        before = ours(x)
        ours.reparameterize()
        ours.reparameterize()  # idempotent
        after = ours(x)
        ref.fuse()  # Ultralytics' own fold gives the same single conv
    assert ours.conv1 is None and isinstance(ours.conv, nn.Conv2d)
    assert ours.conv.kernel_size == (7, 7) and ours.conv.groups == 24
    assert not any(isinstance(m, nn.BatchNorm2d) for m in ours.modules())
    torch.testing.assert_close(after, before, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(ours.conv.weight, ref.conv.weight, atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(ours.conv.bias, ref.conv.bias, atol=1e-6, rtol=1e-6)
    with pytest.raises(ValueError, match="RepVGGDW keeps its channel count"):
        RepVGGDW(24, 32)


@pytest.mark.parametrize(("c1", "c2", "args"), [(32, 32, (True, 0.5, True)), (32, 48, (False,)),
                                                (16, 16, (True, 0.5, False))])  # fmt: skip
def test_cib_matches_ultralytics(block, c1, c2, args):
    ours = CIB(c1, c2, *args)
    assert ours.add == (args[0] and c1 == c2)
    x = torch.randn(2, c1, 9, 12)
    assert _same_as_ultralytics(ours, block.CIB(c1, c2, *args), x) < 1e-5


def test_c2fcib_matches_ultralytics(block):
    ours = C2fCIB(32, 48, 2, True, True)
    assert ours.uses_cib and all(isinstance(m, CIB) for m in ours.m)
    x = torch.randn(2, 32, 10, 14)
    assert _same_as_ultralytics(ours, block.C2fCIB(32, 48, 2, True, True), x) < 1e-5


def test_c2fcib_outside_its_cib_scales_is_a_c2f(block):
    """YOLOv10-N's backbone stage 8 is a C2f, YOLOv10-S's a C2fCIB: one YAML row for both."""
    at_n = C2fCIB(32, 48, 2, True, True, cib_scales=["s"], scale="n")
    at_s = C2fCIB(32, 48, 2, True, True, cib_scales=["s"], scale="s")
    assert not at_n.uses_cib and all(isinstance(m, Bottleneck) for m in at_n.m)
    assert at_s.uses_cib and all(isinstance(m, CIB) for m in at_s.m)
    assert C2fCIB(32, 48, 1, cib_scales=["s"]).uses_cib  # no scale known: CIB
    x = torch.randn(1, 32, 8, 8)
    assert _same_as_ultralytics(at_n, block.C2f(32, 48, 2, True), x) < 1e-5
    c2f = C2f(32, 48, 2, True)
    c2f.load_state_dict(at_n.state_dict())
    with torch.no_grad():
        assert torch.equal(c2f.eval()(x), at_n(x))
    with pytest.raises(ValueError, match="cib_scales must be a list"):
        C2fCIB(32, 48, 1, cib_scales="s", scale="n")


@pytest.mark.parametrize("channels", [64, 256])
def test_psa_matches_ultralytics(block, channels):
    ours = PSA(channels, channels)
    assert ours.attn.num_heads == max(channels // 2 // 64, 1)
    x = torch.randn(2, channels, 6, 5)
    assert _same_as_ultralytics(ours, block.PSA(channels, channels), x) < 1e-4
    with pytest.raises(ValueError, match="PSA keeps its channel count"):
        PSA(channels, channels // 2)


def test_yolov10_yaml_picks_the_stage_8_block_by_scale():
    n = fruitnet.build_model("yolov10n.yaml", nc=2)
    s = fruitnet.build_model("yolov10s.yaml", nc=2)
    assert n.scale == "n" and s.scale == "s"
    assert not n.model[8].uses_cib and s.model[8].uses_cib
    assert n.model[22].uses_cib and s.model[22].uses_cib  # the P5 head stage: CIB at every scale
    assert isinstance(n.model[22].m[0].cv1[2], RepVGGDW)  # lk=True: large-kernel depth-wise
    assert [type(n.model[i]).__name__ for i in (5, 7, 10, 20)] == ["SCDown", "SCDown", "PSA",
                                                                   "SCDown"]  # fmt: skip


def test_bad_v10_rows_name_the_layer(tmp_path):
    text = (fruitnet.config.config_root() / "models" / "yolov10.yaml").read_text()
    bad = tmp_path / "bad.yaml"
    bad.write_text(text.replace("- [-1, 1, PSA, [1024]] # 10", "- [-1, 1, PSA, [512]] # 10"))
    with pytest.raises(ModelConfigError, match=r"layer 10 \(PSA\): PSA keeps its channel count"):
        fruitnet.build_model(bad, scale="n")
    bad.write_text(text.replace("v10Detect, [nc]", "v10Detect, [nc, 0]"))
    with pytest.raises(ModelConfigError, match=r"layer 23 \(v10Detect\): max_det must be a pos"):
        fruitnet.build_model(bad, scale="n")
