"""The blocks YOLOv10 adds to the YOLOv8 body: SCDown, RepVGGDW, CIB, C2fCIB and PSA.

Definitions follow Ultralytics' ``ultralytics/nn/modules/block.py`` (hidden widths truncated with
``int()``); attribute names and registration order match it, so Ultralytics v10 checkpoints map
by name and shape.

Reference: Wang et al., "YOLOv10: Real-Time End-to-End Object Detection", NeurIPS 2024
(arXiv:2405.14458): spatial-channel decoupled down-sampling (SCDown, §3.2), the compact inverted
block with an optional large-kernel re-parameterised depth-wise convolution (CIB, RepVGGDW) used
by rank-guided block design (C2fCIB, §3.2), and partial self-attention (PSA, §3.2).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

from fruitnet.backbones.conv import Conv
from fruitnet.backbones.csp import YOLO11_CONTEXT, Bottleneck, C2fSkeleton
from fruitnet.backbones.psa import Attention
from fruitnet.registry import register

__all__ = ["CIB", "PSA", "C2fCIB", "RepVGGDW", "SCDown"]

#: Scales the registry names to C2fCIB (``scale_kwargs``), so a row's ``cib_scales`` can tell them.
V10_SCALES = ("n", "s", "m", "b", "l", "x")


def _same_channels(name: str, in_channels: int, out_channels: int) -> None:
    if in_channels != out_channels:
        raise ValueError(
            f"{name} keeps its channel count: in_channels={in_channels} must equal "
            f"out_channels={out_channels}"
        )


@register("SCDown")
class SCDown(nn.Module):
    """Spatial-channel decoupled down-sampling: a point-wise conv sets the channels, then a
    depth-wise strided conv reduces the resolution.

    Shapes: ``[B, in_channels, H, W]`` → ``[B, out_channels, ceil(H/stride), ceil(W/stride)]``.

    ``cv1`` = Conv(in, out, 1) (SiLU), ``cv2`` = depth-wise Conv(out, out, k, stride) without an
    activation. Costs ``in·out + k²·out`` weights instead of a full conv's ``k²·in·out``.

    Reference: Wang et al., YOLOv10, NeurIPS 2024, §3.2.

    Args:
        in_channels: Input channels.
        out_channels: Output channels.
        kernel_size: Kernel of the depth-wise conv.
        stride: Its stride.
    """

    def __init__(
        self, in_channels: int, out_channels: int, kernel_size: int = 3, stride: int = 2
    ) -> None:
        super().__init__()
        self.cv1 = Conv(in_channels, out_channels, 1)
        self.cv2 = Conv(
            out_channels, out_channels, kernel_size, stride, groups=out_channels, act=False
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.cv2(self.cv1(x))


def _folded(conv: nn.Module) -> tuple[torch.Tensor, torch.Tensor]:
    """``(weight, bias)`` of a :class:`Conv` with its BatchNorm folded in (eval statistics)."""
    weight = conv.conv.weight
    bias = conv.conv.bias if conv.conv.bias is not None else torch.zeros_like(weight[:, 0, 0, 0])
    bn = getattr(conv, "bn", None)
    if bn is None:  # already folded by DetectionModel.fuse
        return weight, bias
    scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
    return weight * scale.view(-1, 1, 1, 1), (bias - bn.running_mean) * scale + bn.bias


@register("RepVGGDW")
class RepVGGDW(nn.Module):
    """Depth-wise 7×7 and 3×3 branches (each conv + BN) summed, then SiLU; re-parameterisable
    into one 7×7 depth-wise conv for inference (:meth:`reparameterize`).

    Shapes: ``[B, channels, H, W]`` → ``[B, channels, H, W]`` (``out_channels`` must equal
    ``in_channels``).

    Reference: Ding et al., "RepVGG: Making VGG-style ConvNets Great Again", CVPR 2021; the
    large-kernel depth-wise form of Wang et al., YOLOv10, NeurIPS 2024, §3.2.

    Args:
        in_channels: Channels.
        out_channels: Equal to ``in_channels``.

    Raises:
        ValueError: If ``out_channels != in_channels``.
    """

    def __init__(self, in_channels: int, out_channels: int | None = None) -> None:
        super().__init__()
        out_channels = in_channels if out_channels is None else out_channels
        _same_channels("RepVGGDW", in_channels, out_channels)
        self.conv = Conv(in_channels, in_channels, 7, 1, 3, groups=in_channels, act=False)
        self.conv1 = Conv(in_channels, in_channels, 3, 1, 1, groups=in_channels, act=False)
        self.dim = in_channels
        self.act = nn.SiLU()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.conv1 is None:  # re-parameterised: one 7×7 conv holds both branches
            return self.act(self.conv(x))
        return self.act(self.conv(x) + self.conv1(x))

    @torch.no_grad()
    def reparameterize(self) -> None:
        """Fold both BatchNorms and the 3×3 branch (zero-padded to 7×7) into one biased 7×7
        depth-wise conv; outputs are unchanged (eval statistics). Idempotent."""
        if self.conv1 is None:
            return
        w7, b7 = _folded(self.conv)
        w3, b3 = _folded(self.conv1)
        fused = nn.Conv2d(self.dim, self.dim, 7, 1, 3, groups=self.dim, bias=True)
        fused = fused.to(device=w7.device, dtype=w7.dtype)
        fused.weight.copy_(w7 + F.pad(w3, [2, 2, 2, 2]))
        fused.bias.copy_(b7 + b3)
        self.conv = fused
        self.conv1 = None


@register("CIB")
class CIB(nn.Module):
    """Compact inverted block: depth-wise 3×3 → point-wise → depth-wise 3×3 (or RepVGGDW) →
    point-wise → depth-wise 3×3, with a residual when the channels match.

    Shapes: ``[B, in_channels, H, W]`` → ``[B, out_channels, H, W]``.

    ``cv1`` = [Conv(c1, c1, 3, g=c1), Conv(c1, 2c_, 1), RepVGGDW(2c_) if ``lk`` else
    Conv(2c_, 2c_, 3, g=2c_), Conv(2c_, c2, 1), Conv(c2, c2, 3, g=c2)], ``c_ = int(c2·e)``.

    Reference: Wang et al., YOLOv10, NeurIPS 2024, §3.2 (Fig. 3b).

    Args:
        in_channels: Input channels.
        out_channels: Output channels.
        shortcut: Residual connection (only if ``in_channels == out_channels``).
        expansion: Hidden width as a fraction of ``out_channels``.
        lk: Use the large-kernel :class:`RepVGGDW` for the middle depth-wise conv.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        shortcut: bool = True,
        expansion: float = 0.5,
        lk: bool = False,
    ) -> None:
        super().__init__()
        hidden = 2 * int(out_channels * expansion)
        middle = RepVGGDW(hidden) if lk else Conv(hidden, hidden, 3, groups=hidden)
        self.cv1 = nn.Sequential(
            Conv(in_channels, in_channels, 3, groups=in_channels),
            Conv(in_channels, hidden, 1),
            middle,
            Conv(hidden, out_channels, 1),
            Conv(out_channels, out_channels, 3, groups=out_channels),
        )
        self.add = shortcut and in_channels == out_channels

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.cv1(x) if self.add else self.cv1(x)


@register(
    "C2fCIB",
    repeat_aware=True,
    context=YOLO11_CONTEXT,
    scale_kwargs={s: {"scale": s} for s in V10_SCALES},
)
class C2fCIB(C2fSkeleton):
    """C2f whose inner blocks are :class:`CIB` (full hidden width, ``e = 1``).

    Shapes: ``[B, in_channels, H, W]`` → ``[B, out_channels, H, W]``.

    Rank-guided block design (YOLOv10 §3.2) puts CIBs only in the stages a scale can compress:
    YOLOv10-N keeps a C2f where YOLOv10-S has a C2fCIB (backbone stage 8). ``cib_scales`` says
    that in one YAML: at a model scale outside it the inner blocks are C2f's bottlenecks
    (``Bottleneck(c, c, shortcut, groups, (3, 3), e=1)``, so the layer *is* a C2f, weights and
    all). The builder passes the model ``scale`` (registry ``scale_kwargs``); without a scale,
    or without ``cib_scales``, the blocks are CIBs. Like Ultralytics' ``parse_model``, building a
    C2fCIB gives a later plain ``Detect`` the depth-wise class branch.

    Reference: Wang et al., YOLOv10, NeurIPS 2024, §3.2.

    Args:
        in_channels: Input channels.
        out_channels: Output channels.
        repeats: Number of inner blocks.
        shortcut: Residual connections inside the blocks.
        lk: Large-kernel RepVGGDW inside the CIBs.
        groups: Groups of the bottlenecks' second conv (bottleneck stages only; CIBs are
            depth-wise already). Kept for Ultralytics' positional order.
        expansion: Hidden width as a fraction of ``out_channels``.
        cib_scales: Model scales that use CIBs (``None``: every scale).
        scale: The model scale (set by the builder).
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        repeats: int = 1,
        shortcut: bool = False,
        lk: bool = False,
        groups: int = 1,
        expansion: float = 0.5,
        cib_scales: Sequence[str] | None = None,
        scale: str | None = None,
    ) -> None:
        if isinstance(cib_scales, str):
            raise ValueError(f"C2fCIB: cib_scales must be a list of scales, got {cib_scales!r}")
        uses_cib = cib_scales is None or scale is None or scale in cib_scales
        if uses_cib:

            def make_block(c: int) -> nn.Module:
                return CIB(c, c, shortcut, expansion=1.0, lk=lk)
        else:

            def make_block(c: int) -> nn.Module:
                return Bottleneck(c, c, shortcut, groups, (3, 3), expansion=1.0)

        super().__init__(in_channels, out_channels, repeats, expansion, make_block)
        self.uses_cib = uses_cib


@register("PSA")
class PSA(nn.Module):
    """Partial self-attention: multi-head attention and a feed-forward net on half the channels.

    Shapes: ``[B, channels, H, W]`` → ``[B, channels, H, W]`` (``out_channels`` must equal
    ``in_channels``).

    ``cv1`` (1×1) makes ``2c`` channels, ``c = int(in_channels·e)``, split in two; one half gets
    ``b + attn(b)`` then ``b + ffn(b)`` (:class:`~fruitnet.backbones.psa.Attention` with
    ``max(c // 64, 1)`` heads, key ratio 0.5; ffn = Conv(c, 2c, 1) → Conv(2c, c, 1, no act));
    ``cv2`` (1×1) fuses both halves. Unlike YOLO11's C2PSA it has no repeats and no PSABlock.

    Reference: Wang et al., YOLOv10, NeurIPS 2024, §3.2 (Fig. 3c).

    Args:
        in_channels: Input channels.
        out_channels: Equal to ``in_channels``.
        expansion: Half-width ``c`` as a fraction of ``in_channels``.

    Raises:
        ValueError: If ``out_channels != in_channels``.
    """

    def __init__(self, in_channels: int, out_channels: int, expansion: float = 0.5) -> None:
        super().__init__()
        _same_channels("PSA", in_channels, out_channels)
        self.c = int(in_channels * expansion)
        self.cv1 = Conv(in_channels, 2 * self.c, 1)
        self.cv2 = Conv(2 * self.c, in_channels, 1)
        self.attn = Attention(self.c, num_heads=max(self.c // 64, 1), attn_ratio=0.5)
        self.ffn = nn.Sequential(
            Conv(self.c, 2 * self.c, 1), Conv(2 * self.c, self.c, 1, act=False)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        a, b = self.cv1(x).split((self.c, self.c), dim=1)
        b = b + self.attn(b)
        b = b + self.ffn(b)
        return self.cv2(torch.cat((a, b), 1))
