"""Coordinate attention: channel attention factorised into height and width directions."""

from __future__ import annotations

import torch
import torch.nn as nn

from fruitnet.registry import register

__all__ = ["CoordAtt"]


@register("CoordAtt", role="attention", aliases=["CA", "CoordAttention"])
class CoordAtt(nn.Module):
    """Pool along W and along H, shared 1×1 conv-BN-h_swish, then per-direction 1×1 + sigmoid.

    Shapes: ``[B, channels, H, W]`` → ``[B, channels, H, W]``; ``out = x · a_h · a_w`` with
    ``a_h`` of shape ``[B, C, H, 1]`` and ``a_w`` of shape ``[B, C, 1, W]``.

    The hidden width is ``mip = max(8, channels // reduction)``; all 1×1 convolutions have biases.

    Reference: Hou, Zhou & Feng, "Coordinate Attention for Efficient Mobile Network Design",
    CVPR 2021.

    Args:
        channels: Channels (taken from the input by the builder).
        reduction: Reduction ratio of the shared transform.
    """

    def __init__(self, channels: int, reduction: int = 32) -> None:
        super().__init__()
        mip = max(8, channels // reduction)
        self.conv1 = nn.Conv2d(channels, mip, 1)
        self.bn1 = nn.BatchNorm2d(mip)
        self.act = nn.Hardswish()
        self.conv_h = nn.Conv2d(mip, channels, 1)
        self.conv_w = nn.Conv2d(mip, channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = x.shape[2]
        pooled_h = x.mean(3, keepdim=True)  # [B, C, H, 1]
        pooled_w = x.mean(2, keepdim=True).transpose(2, 3)  # [B, C, W, 1]
        y = self.act(self.bn1(self.conv1(torch.cat((pooled_h, pooled_w), 2))))
        # Slicing (not split with a size list) keeps H and W dynamic in the exported graph.
        a_h = self.conv_h(y[:, :, :h]).sigmoid()
        a_w = self.conv_w(y[:, :, h:].transpose(2, 3)).sigmoid()
        return x * a_h * a_w
