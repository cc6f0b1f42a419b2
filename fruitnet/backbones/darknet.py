"""CSPDarknet parts of YOLOX: the Focus stem, BaseConv and CSPLayer with YOLOX-Nano's depth-wise
option.

YOLOX's SPPBottleneck (max-pools 5, 9, 13 side by side) is :class:`~fruitnet.backbones.sppf.SPPF`
(a 5-pool three times in series gives the same maps with the same convolutions), and its BaseConv
without the depth-wise option is :class:`~fruitnet.backbones.conv.Conv`; the model YAML uses those.
The two blocks here exist because YOLOX-Nano swaps some convolutions (not all) for depth-wise
separable ones: the builder forces ``depthwise=True`` at the scale named ``nano`` (registry
``scale_kwargs``, as C3k2's ``c3k`` at m/l/x), so one ``yolox.yaml`` serves every scale.
BatchNorm uses eps 1e-3 / momentum 0.03 like every fruitnet model, which is also what YOLOX's exps
set (``init_yolo``). Sub-module names follow YOLOX's where they differ from Ultralytics'
(``dconv``/``pconv``), so official weights map by name.

Reference: Ge et al., "YOLOX: Exceeding YOLO Series in 2021", arXiv:2107.08430 (Megvii
``yolox/models/network_blocks.py``, ``darknet.py``); Focus from Jocher et al., YOLOv5 (2020).
"""

from __future__ import annotations

from collections import OrderedDict

import torch
import torch.nn as nn

from fruitnet.backbones.conv import Conv, autopad
from fruitnet.backbones.csp import C3
from fruitnet.registry import register

__all__ = ["NANO_DEPTHWISE", "BaseConv", "CSPLayer", "Focus"]

#: The model scale at which YOLOX uses depth-wise separable convolutions (YOLOX-Nano).
NANO_DEPTHWISE = {"nano": {"depthwise": True}}


@register("Focus")
class Focus(nn.Module):
    """Space-to-depth stem: every 2×2 pixel block becomes 4 channels, then one Conv.

    The four sub-images are stacked in YOLOX's (and YOLOv5's) order: top-left, bottom-left,
    top-right, bottom-right.

    Shapes: ``[B, in_channels, H, W]`` → ``[B, out_channels, H/(2·stride), W/(2·stride)]``
    (``H``, ``W`` even).

    Reference: Jocher et al., YOLOv5 (2020); the YOLOX stem (Ge et al. 2021).

    Args:
        in_channels: Input channels.
        out_channels: Output channels.
        kernel_size: Kernel of the convolution after the space-to-depth step.
        stride: Stride of that convolution.
    """

    def __init__(
        self, in_channels: int, out_channels: int, kernel_size: int = 1, stride: int = 1
    ) -> None:
        super().__init__()
        self.conv = Conv(4 * in_channels, out_channels, kernel_size, stride)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = torch.cat(
            (x[..., ::2, ::2], x[..., 1::2, ::2], x[..., ::2, 1::2], x[..., 1::2, 1::2]), 1
        )
        return self.conv(x)


@register("BaseConv", scale_kwargs=NANO_DEPTHWISE)
class BaseConv(nn.Sequential):
    """YOLOX's convolution: Conv2d → BatchNorm → SiLU, or with ``depthwise`` its DWConv.

    ``depthwise=False``: children ``conv`` (no bias, 'same' padding), ``bn``, ``act`` — the
    numbers of :class:`~fruitnet.backbones.conv.Conv`. ``depthwise=True`` (forced at scale
    ``nano``): ``dconv`` = depth-wise ``kernel_size`` Conv (groups = in_channels, with the
    stride), then ``pconv`` = point-wise 1×1 Conv, each with BatchNorm and SiLU.

    Shapes: ``[B, in_channels, H, W]`` → ``[B, out_channels, H/stride, W/stride]``.

    Reference: Ge et al., YOLOX (2021), ``BaseConv`` / ``DWConv``; depth-wise separable
    convolutions from Howard et al., MobileNets (2017).

    Args:
        in_channels: Input channels.
        out_channels: Output channels.
        kernel_size: Kernel size (odd).
        stride: Stride.
        depthwise: Depth-wise separable form (YOLOX-Nano).
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int = 1,
        stride: int = 1,
        depthwise: bool = False,
    ) -> None:
        if depthwise:
            layers = OrderedDict(
                dconv=Conv(in_channels, in_channels, kernel_size, stride, groups=in_channels),
                pconv=Conv(in_channels, out_channels, 1),
            )
        else:
            conv = nn.Conv2d(
                in_channels, out_channels, kernel_size, stride, autopad(kernel_size), bias=False
            )
            layers = OrderedDict(conv=conv, bn=nn.BatchNorm2d(out_channels), act=nn.SiLU())
        super().__init__(layers)
        self.depthwise = depthwise


@register("CSPLayer", repeat_aware=True, scale_kwargs=NANO_DEPTHWISE)
class CSPLayer(C3):
    """YOLOX's CSPLayer: :class:`~fruitnet.backbones.csp.C3` whose bottlenecks' 3×3 convolution
    is depth-wise separable (:class:`BaseConv` ``depthwise=True``) when ``depthwise`` is set.

    With ``depthwise=False`` it is C3 (same modules, same numbers). The builder forces
    ``depthwise=True`` at scale ``nano``.

    Shapes: ``[B, in_channels, H, W]`` → ``[B, out_channels, H, W]``.

    Reference: Wang et al., CSPNet (CVPRW 2020); Ge et al., YOLOX (2021), ``CSPLayer``.

    Args:
        in_channels: Input channels.
        out_channels: Output channels.
        repeats: Number of bottlenecks.
        shortcut: Residual connections inside the bottlenecks.
        expansion: Hidden width as a fraction of ``out_channels``.
        depthwise: Depth-wise separable 3×3 convolutions in the bottlenecks (YOLOX-Nano).
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        repeats: int = 1,
        shortcut: bool = True,
        expansion: float = 0.5,
        depthwise: bool = False,
    ) -> None:
        super().__init__(in_channels, out_channels, repeats, shortcut, 1, expansion)
        if depthwise:
            hidden = int(out_channels * expansion)
            for block in self.m:  # replacing keeps the module order (cv1, cv2)
                block.cv2 = BaseConv(hidden, hidden, 3, depthwise=True)
