"""Spatial Pyramid Pooling - Fast (SPPF), the last backbone stage of YOLOv5/v8/11/12."""

from __future__ import annotations

import torch
import torch.nn as nn

from fruitnet.backbones.conv import Conv
from fruitnet.registry import register

__all__ = ["SPPF"]


@register("SPPF")
class SPPF(nn.Module):
    """Three chained max-pools whose outputs are concatenated: SPP(5, 9, 13) at a third the cost.

    Shapes: ``[B, in_channels, H, W]`` → ``[B, out_channels, H, W]``.

    ``cv1`` halves the channels (``in_channels // 2``, SiLU), the same stride-1 pool is applied
    three times in series, and ``cv2`` fuses the four maps.

    Reference: He et al., "Spatial Pyramid Pooling in Deep Convolutional Networks", ECCV 2014;
    the fast form from Jocher et al., Ultralytics YOLOv5, 2020.

    Args:
        in_channels: Input channels.
        out_channels: Output channels.
        kernel_size: Max-pool kernel (odd); padding keeps the spatial size.
    """

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int = 5) -> None:
        super().__init__()
        hidden = in_channels // 2
        self.cv1 = Conv(in_channels, hidden, 1)
        self.cv2 = Conv(4 * hidden, out_channels, 1)
        self.m = nn.MaxPool2d(kernel_size, stride=1, padding=kernel_size // 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = [self.cv1(x)]
        for _ in range(3):
            y.append(self.m(y[-1]))
        return self.cv2(torch.cat(y, 1))
