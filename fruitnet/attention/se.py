"""Squeeze-and-Excitation channel attention."""

from __future__ import annotations

import torch
import torch.nn as nn

from fruitnet.registry import register

__all__ = ["SE"]


@register("SE", role="attention", aliases=["SEAttention", "SEBlock"])
class SE(nn.Module):
    """Global average pool → FC ``C → C/r`` → ReLU → FC ``C/r → C`` → sigmoid → channel scale.

    Shapes: ``[B, channels, H, W]`` → ``[B, channels, H, W]``.

    With the official biases it has ``2·C·(C/r) + C/r + C`` parameters.

    Reference: Hu, Shen & Sun, "Squeeze-and-Excitation Networks", CVPR 2018.

    Args:
        channels: Channels (taken from the input by the builder).
        reduction: Squeeze ratio ``r``; the hidden width is ``max(channels // r, 1)``.
        bias: Biases on both FC layers (the official design; many YOLO ports drop them).
    """

    def __init__(self, channels: int, reduction: int = 16, bias: bool = True) -> None:
        super().__init__()
        hidden = max(channels // reduction, 1)
        self.fc = nn.Sequential(
            nn.Linear(channels, hidden, bias=bias),
            nn.ReLU(inplace=True),
            nn.Linear(hidden, channels, bias=bias),
            nn.Sigmoid(),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        weights = self.fc(x.mean((2, 3)))
        return x * weights[:, :, None, None]
