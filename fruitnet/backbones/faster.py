"""FasterNet partial convolution blocks and the YOLOv8 C2f-Faster block built from them.

References:
    Chen et al., "Run, Don't Walk: Chasing Higher FLOPS for Faster Neural Networks", CVPR 2023.
    The YOLOv8 ``C2f-Faster`` variant widely used in agricultural detection papers: C2f with
    every bottleneck replaced by a FasterBlock whose first 1×1 is a Conv-BN-SiLU.
"""

from __future__ import annotations

import torch
import torch.nn as nn

from fruitnet.backbones.conv import Conv
from fruitnet.backbones.csp import C2fSkeleton
from fruitnet.registry import register

__all__ = ["C2fFaster", "DropPath", "FasterBlock", "PConv"]


class DropPath(nn.Module):
    """Stochastic depth: drops the whole residual branch per sample in training, identity in eval.

    Shapes: ``[B, ...]`` → ``[B, ...]``.

    Reference: Huang et al., "Deep Networks with Stochastic Depth", ECCV 2016.

    Args:
        drop_prob: Probability of dropping a sample's branch.
    """

    def __init__(self, drop_prob: float = 0.0) -> None:
        super().__init__()
        self.drop_prob = drop_prob

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or self.drop_prob == 0.0:
            return x
        keep = 1.0 - self.drop_prob
        mask = x.new_empty((x.shape[0],) + (1,) * (x.ndim - 1)).bernoulli_(keep)
        # Rescale kept samples so the expected activation matches eval mode.
        return x * mask / keep

    def extra_repr(self) -> str:
        return f"drop_prob={self.drop_prob}"


class PConv(nn.Module):
    """Partial convolution: a regular 3×3 conv on the first ``channels // n_div`` channels only.

    Shapes: ``[B, channels, H, W]`` → ``[B, channels, H, W]``; the other channels pass unchanged.

    Reference: Chen et al., FasterNet, CVPR 2023 (``Partial_conv3``, split-cat forward).

    Args:
        channels: Channels.
        n_div: One channel in ``n_div`` is convolved.
    """

    def __init__(self, channels: int, n_div: int = 4) -> None:
        super().__init__()
        self.dim_conv3 = channels // n_div
        self.dim_untouched = channels - self.dim_conv3
        self.partial_conv3 = nn.Conv2d(self.dim_conv3, self.dim_conv3, 3, 1, 1, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x1, x2 = x.split((self.dim_conv3, self.dim_untouched), 1)
        return torch.cat((self.partial_conv3(x1), x2), 1)


@register("FasterBlock", aliases=["Faster_Block"])
class FasterBlock(nn.Module):
    """FasterNet block: ``x + drop_path(mlp(pconv(x)))`` with ``mlp`` = 1×1 Conv-BN-act → 1×1 conv.

    Shapes: ``[B, in_channels, H, W]`` → ``[B, out_channels, H, W]``.

    With equal channels and the default ratio 2 it has ``9(C/4)² + 4C² + 4C`` parameters
    (PConv, the two 1×1 convolutions, the BatchNorm of width 2C). A 1×1 Conv adapts the channels
    first when ``in_channels != out_channels``. Attribute order (``mlp``, ``spatial_mixing``)
    follows FasterNet's ``MLPBlock`` so weights map by order.

    Reference: Chen et al., FasterNet, CVPR 2023.

    Args:
        in_channels: Input channels.
        out_channels: Output channels.
        n_div: PConv convolves one channel in ``n_div``.
        mlp_ratio: Hidden width of the MLP as a multiple of ``out_channels``.
        drop_path: Stochastic-depth probability of the residual branch.
        act: Activation after the first 1×1: ``True`` for SiLU (the YOLOv8 variant) or a module
            (``nn.GELU()`` / ``nn.ReLU()`` as in FasterNet-T0/T1 and larger).
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        n_div: int = 4,
        mlp_ratio: float = 2.0,
        drop_path: float = 0.1,
        act: bool | nn.Module = True,
    ) -> None:
        super().__init__()
        hidden = int(out_channels * mlp_ratio)
        self.drop_path = DropPath(drop_path) if drop_path > 0 else nn.Identity()
        self.mlp = nn.Sequential(
            Conv(out_channels, hidden, 1, act=act), nn.Conv2d(hidden, out_channels, 1, bias=False)
        )
        self.spatial_mixing = PConv(out_channels, n_div)
        self.adjust_channel = (
            Conv(in_channels, out_channels, 1) if in_channels != out_channels else None
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.adjust_channel is not None:
            x = self.adjust_channel(x)
        return x + self.drop_path(self.mlp(self.spatial_mixing(x)))


@register("C2fFaster", repeat_aware=True, aliases=["C2f_Faster", "C2f-Faster"])
class C2fFaster(C2fSkeleton):
    """C2f with FasterBlocks in place of the bottlenecks (YOLOv8 C2f-Faster).

    Shapes: ``[B, in_channels, H, W]`` → ``[B, out_channels, H, W]``.

    ``shortcut`` and ``groups`` are accepted so C2f YAML rows load unchanged, and ignored: the
    FasterBlock is always residual and has no grouped convolution.

    Reference: Chen et al., FasterNet, CVPR 2023; Jocher et al., Ultralytics YOLOv8, 2023.

    Args:
        in_channels: Input channels.
        out_channels: Output channels.
        repeats: Number of FasterBlocks.
        shortcut: Ignored (C2f compatibility).
        groups: Ignored (C2f compatibility).
        expansion: Hidden width as a fraction of ``out_channels``.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        repeats: int = 1,
        shortcut: bool = False,
        groups: int = 1,
        expansion: float = 0.5,
    ) -> None:
        super().__init__(in_channels, out_channels, repeats, expansion, lambda c: FasterBlock(c, c))
