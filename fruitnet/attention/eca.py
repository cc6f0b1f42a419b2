"""Efficient Channel Attention (ECA)."""

from __future__ import annotations

import math

import torch
import torch.nn as nn

from fruitnet.registry import register

__all__ = ["ECA", "eca_kernel_size"]


def eca_kernel_size(channels: int, gamma: int = 2, b: int = 1) -> int:
    """Adaptive ECA kernel: ``t = int(|(log2 C + b) / gamma|)``, made odd by adding 1.

    Gives 3 for 64 channels, 5 for 128 to 1024 and 7 for 2048.
    """
    t = int(abs((math.log2(channels) + b) / gamma))
    return t if t % 2 else t + 1


@register("ECA", role="attention", aliases=["ECAAttention"])
class ECA(nn.Module):
    """Global average pool → 1-D convolution across channels (no bias) → sigmoid → scale.

    Shapes: ``[B, channels, H, W]`` → ``[B, channels, H, W]``.

    The only parameters are the ``k`` kernel weights.

    Reference: Wang et al., "ECA-Net: Efficient Channel Attention for Deep Convolutional Neural
    Networks", CVPR 2020.

    Args:
        channels: Channels (taken from the input by the builder).
        kernel_size: Odd 1-D kernel size; ``None`` picks it from ``channels``
            (:func:`eca_kernel_size`).
    """

    def __init__(self, channels: int, kernel_size: int | None = None) -> None:
        super().__init__()
        k = eca_kernel_size(channels) if kernel_size is None else kernel_size
        self.kernel_size = k
        self.conv = nn.Conv1d(1, 1, k, padding=(k - 1) // 2, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.conv(x.mean((2, 3)).unsqueeze(1))  # channels as a 1-D sequence: [B, 1, C]
        return x * y.sigmoid().transpose(1, 2).unsqueeze(-1)
