"""Convolutional Block Attention Module (CBAM), the original two-gate design."""

from __future__ import annotations

import torch
import torch.nn as nn

from fruitnet.registry import register

__all__ = ["CBAM", "ChannelGate", "SpatialGate"]


class ChannelGate(nn.Module):
    """Shared MLP ``C → C/r → C`` (biases, ReLU) on the average- and max-pooled vectors, summed,
    sigmoid, channel scale.

    Shapes: ``[B, channels, H, W]`` → ``[B, channels, H, W]``.

    Args:
        channels: Channels.
        reduction: Reduction ratio of the MLP; the hidden width is ``max(channels // r, 1)``.
    """

    def __init__(self, channels: int, reduction: int = 16) -> None:
        super().__init__()
        hidden = max(channels // reduction, 1)
        self.mlp = nn.Sequential(
            nn.Linear(channels, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, channels)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        logits = self.mlp(x.mean((2, 3))) + self.mlp(x.amax((2, 3)))
        return x * logits.sigmoid()[:, :, None, None]


class SpatialGate(nn.Module):
    """``cat[max over C, mean over C]`` → k×k conv (no bias) → BatchNorm → sigmoid → spatial scale.

    Shapes: ``[B, C, H, W]`` → ``[B, C, H, W]``.

    Args:
        kernel_size: Odd kernel size of the spatial convolution.
    """

    def __init__(self, kernel_size: int = 7) -> None:
        super().__init__()
        self.conv = nn.Conv2d(2, 1, kernel_size, padding=kernel_size // 2, bias=False)
        # The authors' BasicConv uses momentum 0.01; the model builder may override it.
        self.bn = nn.BatchNorm2d(1, eps=1e-5, momentum=0.01)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        pooled = torch.cat((x.amax(1, keepdim=True), x.mean(1, keepdim=True)), 1)
        return x * self.bn(self.conv(pooled)).sigmoid()


@register("CBAM", role="attention")
class CBAM(nn.Module):
    """Channel gate then spatial gate, as in Woo et al. (not Ultralytics' simplified ``CBAM``).

    Shapes: ``[B, channels, H, W]`` → ``[B, channels, H, W]``.

    Parameters: ``2·C·(C/r) + C/r + C`` for the channel MLP plus ``2·k² + 2`` for the spatial
    conv and its BatchNorm (100 for k = 7).

    Reference: Woo, Park, Lee & Kweon, "CBAM: Convolutional Block Attention Module", ECCV 2018.

    Args:
        channels: Channels (taken from the input by the builder).
        reduction: Reduction ratio of the channel MLP.
        kernel_size: Kernel size of the spatial gate.
    """

    def __init__(self, channels: int, reduction: int = 16, kernel_size: int = 7) -> None:
        super().__init__()
        self.channel_gate = ChannelGate(channels, reduction)
        self.spatial_gate = SpatialGate(kernel_size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.spatial_gate(self.channel_gate(x))
