"""The Distribution Focal Loss integral: expected distance from a softmax over ``reg_max`` bins.

Reference: GFL/DFL (Li et al., "Generalized Focal Loss", NeurIPS 2020), as used by YOLOv8
(Jocher et al. 2023, Ultralytics).
"""

from __future__ import annotations

import torch
import torch.nn as nn


class DFL(nn.Module):
    """Softmax over ``reg_max`` bins per box side, then the expectation Σ p_k·k.

    The expectation is a frozen 1×1 convolution whose weights are ``0, 1, …, reg_max − 1``, kept as
    a (non-trainable) parameter ``conv.weight`` so checkpoints map one-to-one onto Ultralytics'.

    Shapes: ``[B, 4·reg_max, A]`` → ``[B, 4, A]`` (distances in grid units, ltrb order).

    Args:
        reg_max: Number of bins per side.
    """

    def __init__(self, reg_max: int = 16) -> None:
        super().__init__()
        self.reg_max = reg_max
        self.conv = nn.Conv2d(reg_max, 1, 1, bias=False).requires_grad_(False)
        with torch.no_grad():
            self.conv.weight.copy_(torch.arange(reg_max, dtype=torch.float).view(1, reg_max, 1, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, _, a = x.shape
        # [B, 4, bins, A] → bins as channels so the 1×1 conv takes the expectation per side.
        probs = x.view(b, 4, self.reg_max, a).transpose(1, 2).softmax(1)
        return self.conv(probs).view(b, 4, a)


class ExportDFL(nn.Module):
    """:class:`DFL` with its softmax on the last axis (same result).

    The training DFL takes the softmax over the bins on axis 1 of ``[B, bins, 4, A]``; ONNX
    Runtime runs a softmax that is not on the last axis as transpose → softmax → transpose, about
    15 % of a yolov8n inference on CPU. Here the bins are moved last once and the expectation is a
    matmul with the same frozen bin values.
    """

    def __init__(self, dfl: nn.Module) -> None:
        super().__init__()
        self.reg_max = int(dfl.reg_max)
        self.register_buffer("bins", dfl.conv.weight.detach().reshape(self.reg_max, 1).clone())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, _, a = x.shape
        probs = x.view(b, 4, self.reg_max, a).transpose(2, 3).softmax(3)  # [B, 4, A, bins]
        return (probs @ self.bins).view(b, 4, a)
