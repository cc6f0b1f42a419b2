"""Feature fusion across pyramid levels: Concat (up-sampling is ``nn.Upsample``, registered in
:mod:`fruitnet.registry`)."""

from __future__ import annotations

import torch
import torch.nn as nn

from fruitnet.registry import register


@register("Concat", role="concat")
class Concat(nn.Module):
    """Concatenate a list of feature maps along ``dimension`` (channels by default).

    Shapes: ``[[B, C_i, H, W], ...]`` → ``[B, sum(C_i), H, W]``.
    """

    def __init__(self, dimension: int = 1) -> None:
        super().__init__()
        self.dimension = dimension

    def forward(self, x: list[torch.Tensor]) -> torch.Tensor:
        return torch.cat(x, self.dimension)
