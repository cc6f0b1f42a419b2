"""Convolution building blocks shared by every detector: Conv (Conv2d-BN-SiLU) and DWConv.

Reference: the YOLOv5/YOLOv8 ``Conv`` (Jocher et al., Ultralytics,
``ultralytics/nn/modules/conv.py``).
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn

from fruitnet.registry import register


def autopad(kernel_size: int | tuple[int, int], dilation: int = 1) -> int | tuple[int, int]:
    """'Same' padding for an odd kernel, dilation-aware: ``d * (k - 1) // 2`` per axis."""
    if isinstance(kernel_size, int):
        return dilation * (kernel_size - 1) // 2
    return tuple(dilation * (k - 1) // 2 for k in kernel_size)  # type: ignore[return-value]


def make_activation(act: bool | nn.Module) -> nn.Module:
    """``True`` → SiLU, ``False`` → Identity, a module → that module (never a global default)."""
    if act is True:
        return nn.SiLU()
    if act is False or act is None:
        return nn.Identity()
    if isinstance(act, nn.Module):
        return act
    raise TypeError(f"act must be a bool or an nn.Module, got {act!r}")


@register("Conv")
class Conv(nn.Module):
    """Conv2d (no bias, 'same' padding) → BatchNorm2d → SiLU.

    Shapes: ``[B, in_channels, H, W]`` → ``[B, out_channels, ceil(H/stride), ceil(W/stride)]``.

    Args:
        in_channels: Input channels.
        out_channels: Output channels.
        kernel_size: Kernel size.
        stride: Stride.
        padding: Explicit padding; ``None`` gives 'same' padding.
        groups: Convolution groups.
        dilation: Dilation.
        act: ``True`` for SiLU, ``False`` for none, or an activation module.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int | tuple[int, int] = 1,
        stride: int = 1,
        padding: int | tuple[int, int] | None = None,
        groups: int = 1,
        dilation: int = 1,
        act: bool | nn.Module = True,
    ) -> None:
        super().__init__()
        padding = autopad(kernel_size, dilation) if padding is None else padding
        self.conv = nn.Conv2d(
            in_channels,
            out_channels,
            kernel_size,
            stride,
            padding,
            dilation=dilation,
            groups=groups,
            bias=False,
        )
        self.bn = nn.BatchNorm2d(out_channels)
        self.act = make_activation(act)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.bn(self.conv(x)))

    def forward_fused(self, x: torch.Tensor) -> torch.Tensor:
        """Forward after :func:`fruitnet.fuse.fuse_conv_bn` folded ``bn`` into ``conv``."""
        return self.act(self.conv(x))


@register("DWConv")
class DWConv(Conv):
    """Depth-wise Conv: a :class:`Conv` with ``groups = gcd(in_channels, out_channels)``.

    Shapes: ``[B, in_channels, H, W]`` → ``[B, out_channels, H/stride, W/stride]``.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int = 1,
        stride: int = 1,
        dilation: int = 1,
        act: bool | nn.Module = True,
    ) -> None:
        super().__init__(
            in_channels,
            out_channels,
            kernel_size,
            stride,
            groups=math.gcd(in_channels, out_channels),
            dilation=dilation,
            act=act,
        )
