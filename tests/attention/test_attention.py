"""Attention modules against their papers and the parameter counts of their reference models."""

from __future__ import annotations

import inspect

import pytest
import torch
import torch.nn as nn
import torch.nn.functional as F
import torchvision

from fruitnet import registry
from fruitnet.attention import CBAM, ECA, SE, CoordAtt
from fruitnet.attention.eca import eca_kernel_size


def n_params(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


@pytest.mark.parametrize("c", [64, 256, 2048])
def test_se_parameter_formula(c: int) -> None:
    assert n_params(SE(c)) == 2 * c * (c // 16) + c // 16 + c
    assert n_params(SE(c, bias=False)) == 2 * c * (c // 16)


@pytest.mark.parametrize("c", [64, 256, 2048])
def test_cbam_parameter_formula(c: int) -> None:
    # Channel MLP as SE, plus the 7×7 conv (2·49 weights) and its BatchNorm (weight + bias).
    assert n_params(CBAM(c)) == 2 * c * (c // 16) + c // 16 + c + 100


@pytest.mark.parametrize(("c", "k"), [(64, 3), (128, 5), (256, 5), (512, 5), (1024, 5), (2048, 7)])
def test_eca_adaptive_kernel(c: int, k: int) -> None:
    assert eca_kernel_size(c) == k
    assert ECA(c).conv.kernel_size == (k,)
    assert n_params(ECA(c)) == k
    assert n_params(ECA(c, 9)) == 9


@pytest.mark.parametrize("c", [16, 64, 512])
def test_coordatt_parameter_formula(c: int) -> None:
    mip = max(8, c // 32)
    # conv1 (C→mip, bias), BN(mip), conv_h and conv_w (mip→C, bias).
    assert n_params(CoordAtt(c)) == 3 * c * mip + 3 * mip + 2 * c


def test_signatures_take_hyper_parameters_only() -> None:
    defaults = {
        SE: {"reduction": 16},
        ECA: {"kernel_size": None},
        CoordAtt: {"reduction": 32},
        CBAM: {"reduction": 16, "kernel_size": 7},
    }
    for cls, expected in defaults.items():
        params = list(inspect.signature(cls).parameters.values())
        assert params[0].name == "channels"
        assert {p.name: p.default for p in params[1 : 1 + len(expected)]} == expected
        assert registry.get(cls.__name__).role == "attention"
    for alias, cls in {"SEAttention": SE, "SEBlock": SE, "ECAAttention": ECA}.items():
        assert registry.get(alias).cls is cls
    for alias in ("CA", "CoordAttention"):
        assert registry.get(alias).cls is CoordAtt


def test_se_matches_definition() -> None:
    torch.manual_seed(0)
    se = SE(32, 4)
    x = torch.randn(2, 32, 5, 7)
    fc1, fc2 = se.fc[0], se.fc[2]
    s = torch.sigmoid(fc2(F.relu(fc1(F.adaptive_avg_pool2d(x, 1).flatten(1)))))
    torch.testing.assert_close(se(x), x * s[:, :, None, None])


def test_eca_convolves_across_neighbouring_channels() -> None:
    eca = ECA(64)  # k = 3
    x = torch.randn(2, 64, 4, 6)
    gap = x.mean((2, 3))
    with torch.no_grad():
        eca.conv.weight.copy_(torch.tensor([[[1.0, 0.0, 0.0]]]))
    # Cross-correlation: channel c sees channel c-1; channel 0 sees the zero padding.
    expected = torch.sigmoid(torch.cat([torch.zeros(2, 1), gap[:, :-1]], 1))
    torch.testing.assert_close(eca(x), x * expected[:, :, None, None])


def test_cbam_matches_woo_et_al() -> None:
    torch.manual_seed(0)
    cbam = CBAM(32, 4).eval()
    with torch.no_grad():
        cbam.spatial_gate.bn.running_mean.fill_(0.3)
        cbam.spatial_gate.bn.running_var.fill_(2.0)
    x = torch.randn(2, 32, 6, 10)
    mlp = cbam.channel_gate.mlp
    avg = mlp(F.avg_pool2d(x, x.shape[2:]).flatten(1))
    mx = mlp(F.max_pool2d(x, x.shape[2:]).flatten(1))
    x1 = x * torch.sigmoid(avg + mx)[:, :, None, None]
    pooled = torch.cat([x1.max(1, keepdim=True)[0], x1.mean(1, keepdim=True)], 1)  # max first
    gate = cbam.spatial_gate
    x2 = x1 * torch.sigmoid(gate.bn(F.conv2d(pooled, gate.conv.weight, padding=3)))
    with torch.no_grad():
        torch.testing.assert_close(cbam(x), x2)


@pytest.mark.parametrize("train", [False, True])
def test_coordatt_matches_hou_et_al(train: bool) -> None:
    torch.manual_seed(0)
    ca = CoordAtt(32).train(train)
    x = torch.randn(2, 32, 6, 10)
    h, w = x.shape[2:]
    x_h = nn.AdaptiveAvgPool2d((None, 1))(x)
    x_w = nn.AdaptiveAvgPool2d((1, None))(x).permute(0, 1, 3, 2)
    y = ca.bn1(ca.conv1(torch.cat([x_h, x_w], 2)))
    y = y * F.relu6(y + 3) / 6  # h_swish
    y_h, y_w = torch.split(y, [h, w], 2)
    a_h = torch.sigmoid(ca.conv_h(y_h))
    a_w = torch.sigmoid(ca.conv_w(y_w.permute(0, 1, 3, 2)))
    expected = x * a_w * a_h
    torch.testing.assert_close(ca(x), expected)


def _resnet50_with(make: type[nn.Module]) -> nn.Module:
    """torchvision ResNet-50 with ``make(C)`` after each bottleneck's bn3 (before the add)."""
    model = torchvision.models.resnet50()
    for stage in (model.layer1, model.layer2, model.layer3, model.layer4):
        for bottleneck in stage:
            bottleneck.bn3 = nn.Sequential(bottleneck.bn3, make(bottleneck.bn3.num_features))
    return model


def test_se_resnet50_oracle() -> None:
    assert n_params(_resnet50_with(SE)) == 28_088_024  # SE-ResNet-50 of Hu et al., FC with bias


def test_cbam_resnet50_oracle() -> None:
    model = _resnet50_with(CBAM).eval()
    assert n_params(model) == 28_089_624  # CBAM-ResNet-50 of Woo et al.
    with torch.no_grad():
        assert model(torch.randn(1, 3, 64, 96)).shape == (1, 1000)


def test_mobilenetv2_coordatt_oracle() -> None:
    """Hou et al. insert CA after the depth-wise conv of every expanding inverted residual."""
    from torchvision.models.mobilenetv2 import InvertedResidual

    model = torchvision.models.mobilenet_v2()
    for block in model.features:
        if isinstance(block, InvertedResidual) and len(block.conv) == 4:  # expand_ratio != 1
            pw, dw, project, bn = block.conv
            hidden = project.in_channels
            block.conv = nn.Sequential(pw, dw, CoordAtt(hidden), project, bn)
    assert n_params(model) == 3_950_648  # MobileNetV2 + CA of Hou et al.
    with torch.no_grad():
        assert model.eval()(torch.randn(1, 3, 64, 96)).shape == (1, 1000)
