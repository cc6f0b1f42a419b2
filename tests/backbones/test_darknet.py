"""YOLOX's CSPDarknet parts: Focus order, BaseConv / CSPLayer against Conv / C3, the nano switch."""

from __future__ import annotations

import pytest
import torch
import torch.nn as nn

import fruitnet
from fruitnet.backbones import C3, BaseConv, Conv, CSPLayer, Focus
from fruitnet.heads import YOLOXHead

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_focus_stacks_top_left_bottom_left_top_right_bottom_right():
    focus = Focus(1, 8, 1)
    seen = []
    focus.conv.register_forward_pre_hook(lambda _m, inputs: seen.append(inputs[0]))
    x = torch.arange(16.0).view(1, 1, 4, 4)
    assert focus(x).shape == (1, 8, 2, 2)
    (stacked,) = seen
    assert stacked[0].tolist() == [
        [[0, 2], [8, 10]],  # rows 0, 2 / columns 0, 2: top-left of each 2×2 block
        [[4, 6], [12, 14]],  # bottom-left
        [[1, 3], [9, 11]],  # top-right
        [[5, 7], [13, 15]],  # bottom-right
    ]


def test_baseconv_is_conv_and_its_depthwise_form_is_separable():
    torch.manual_seed(0)
    conv, base = Conv(16, 32, 3, 2).eval(), BaseConv(16, 32, 3, 2).eval()
    assert list(base.state_dict()) == list(conv.state_dict())  # conv.weight, bn.* (YOLOX's names)
    base.load_state_dict(conv.state_dict())
    x = torch.randn(2, 16, 12, 10)
    torch.testing.assert_close(base(x), conv(x), rtol=0, atol=0)

    dw = BaseConv(16, 32, 3, 2, depthwise=True)
    assert (dw.dconv.conv.groups, dw.dconv.conv.stride, dw.dconv.conv.out_channels) == (
        16, (2, 2), 16)  # fmt: skip
    assert dw.pconv.conv.kernel_size == (1, 1) and dw.pconv.conv.out_channels == 32
    n = sum(p.numel() for p in dw.parameters())
    assert n == 16 * 9 + 2 * 16 + 16 * 32 + 2 * 32
    assert dw(x).shape == (2, 32, 6, 5)


def test_csplayer_is_c3_and_its_depthwise_form_swaps_the_3x3_convs():
    torch.manual_seed(0)
    c3, csp = C3(32, 48, 2, False).eval(), CSPLayer(32, 48, 2, False).eval()
    csp.load_state_dict(c3.state_dict(), strict=True)
    x = torch.randn(1, 32, 8, 6)
    torch.testing.assert_close(csp(x), c3(x), rtol=0, atol=0)

    dw = CSPLayer(32, 48, 2, True, depthwise=True)
    assert [type(b.cv2).__name__ for b in dw.m] == ["BaseConv", "BaseConv"]
    assert all(b.cv2.depthwise and b.cv2.dconv.conv.groups == 24 for b in dw.m)
    assert all(isinstance(b.cv1, Conv) and b.cv1.conv.kernel_size == (1, 1) for b in dw.m)
    # registration order unchanged (cv1, cv2 per bottleneck), so official weights map by name
    assert [k.split(".")[2] for k in dw.state_dict() if k.startswith("m.0.")][:2] == ["cv1", "cv1"]


@pytest.mark.parametrize(("scale", "depthwise"), [("nano", True), ("tiny", False), ("s", False)])
def test_scale_nano_forces_depthwise_on_the_yolox_blocks_only(scale: str, depthwise: bool):
    model = fruitnet.build_model("yolox.yaml", nc=2, scale=scale)
    blocks = [m for m in model.model if isinstance(m, (BaseConv, CSPLayer, YOLOXHead))]
    assert len(blocks) == 6 + 8 + 1  # 4 + 2 downsampling BaseConvs, 4 + 4 CSPLayers, the head
    flags = [
        any(getattr(c, "depthwise", False) for c in m.modules() if isinstance(c, BaseConv))
        for m in blocks
    ]
    assert flags == [depthwise] * len(blocks)
    # the stem, the lateral 1×1 convs and the head's stems stay plain in every scale
    assert isinstance(model.model[0].conv, Conv) and model.model[0].conv.conv.groups == 1
    assert type(model.model[10]) is Conv and type(model.model[14]) is Conv
    assert all(type(s) is Conv for s in model.head.stems)


@pytest.mark.parametrize("config", ["yolox.yaml", "yolox-c3k2.yaml"])
def test_fuse_keeps_outputs(config: str):
    torch.manual_seed(0)
    model = fruitnet.build_model(config, nc=2, scale="nano").eval()
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, nn.BatchNorm2d):
                m.running_mean.uniform_(-0.1, 0.1)
                m.running_var.uniform_(0.5, 1.5)
        x = torch.rand(1, 3, 96, 128)
        before = model(x)
        after = model.fuse()(x)
    assert not any(isinstance(m, nn.BatchNorm2d) for m in model.modules())
    torch.testing.assert_close(after, before, atol=1e-4, rtol=1e-4)
