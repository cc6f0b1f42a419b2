"""Mask prototypes of YOLACT-style instance segmentation, as the YOLOv8/YOLO11 ``Segment`` head.

References: YOLACT (Bolya et al., ICCV 2019) — instance masks as a linear combination of shared
prototype masks; the YOLOv8 layout (Jocher et al. 2023, Ultralytics ``nn/modules/block.py``
``Proto``): Conv3×3 → ConvTranspose2d(2, 2) → Conv3×3 → Conv1×1, so prototypes of the stride-8
level come out at stride 4.
"""

from __future__ import annotations

import torch
import torch.nn as nn

from fruitnet.backbones.conv import Conv
from fruitnet.registry import register


@register("Proto", scaled_args=("hidden_channels",))
class Proto(nn.Module):
    """Prototype masks from one feature map, upsampled ×2.

    Conv(c1, c_, 3) → ConvTranspose2d(c_, c_, 2, stride 2, bias) → Conv(c_, c_, 3) → Conv(c_, nm, 1)
    with ``c_ = hidden_channels`` and ``nm = out_channels``. Submodule names (``cv1``,
    ``upsample``, ``cv2``, ``cv3``) follow Ultralytics, so its weights map by name.

    Shapes: ``[B, in_channels, H, W]`` → ``[B, out_channels, 2H, 2W]``.

    Args:
        in_channels: Input channels (the finest head level).
        out_channels: Number of prototypes ``nm``.
        hidden_channels: Intermediate channels ``npr`` (width-scaled in a YAML, like an output
            channel count).

    Example:
        >>> Proto(64, 32, 64)(torch.zeros(1, 64, 8, 10)).shape
        torch.Size([1, 32, 16, 20])
    """

    def __init__(
        self, in_channels: int, out_channels: int = 32, hidden_channels: int = 256
    ) -> None:
        super().__init__()
        self.cv1 = Conv(in_channels, hidden_channels, 3)
        self.upsample = nn.ConvTranspose2d(hidden_channels, hidden_channels, 2, 2, 0, bias=True)
        self.cv2 = Conv(hidden_channels, hidden_channels, 3)
        self.cv3 = Conv(hidden_channels, out_channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.cv3(self.cv2(self.upsample(self.cv1(x))))
