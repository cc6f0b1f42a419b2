"""Area attention of YOLO12: AAttn, ABlock and the registered A2C2f.

Area attention splits the ``H·W`` tokens into ``area`` equal contiguous groups (rows of the
feature map, in raster order) and runs self-attention inside each group, cutting the cost by
``area`` while keeping a large receptive field.

References:
    Tian, Ye & Doermann, "YOLOv12: Attention-Centric Real-Time Object Detectors", 2025.
    Jocher et al., Ultralytics YOLO12, 2025.
"""

from __future__ import annotations

import torch
import torch.nn as nn

from fruitnet.backbones.conv import Conv, DWConv
from fruitnet.backbones.csp import YOLO11_CONTEXT, C3k
from fruitnet.registry import register

__all__ = ["A2C2f", "AAttn", "ABlock"]


class AAttn(nn.Module):
    """Multi-head area attention with a 7×7 depth-wise positional term on the values.

    Shapes: ``[B, dim, H, W]`` → ``[B, dim, H, W]``; ``H·W`` must be divisible by ``area``.

    ``qkv`` is laid out head by head (``[q_h, k_h, v_h]``), each ``dim // num_heads`` wide.

    Reference: Tian et al., YOLOv12, 2025.

    Args:
        dim: Channels.
        num_heads: Attention heads.
        area: Number of token groups attention is restricted to (1 = global attention).
    """

    def __init__(self, dim: int, num_heads: int, area: int = 1) -> None:
        super().__init__()
        self.area = area
        self.num_heads = num_heads
        self.head_dim = dim // num_heads
        self.all_head_dim = self.head_dim * num_heads
        self.qkv = Conv(dim, 3 * self.all_head_dim, 1, act=False)
        self.proj = Conv(self.all_head_dim, dim, 1, act=False)
        self.pe = DWConv(self.all_head_dim, self.all_head_dim, 7, act=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, _, h, w = x.shape
        n = h * w
        # Traced sizes are tensors; the check would freeze into the graph as a constant.
        if not torch.jit.is_tracing() and n % self.area:
            raise ValueError(f"AAttn: H*W={h}*{w} is not divisible by area={self.area}")
        tokens = self.qkv(x).flatten(2).transpose(1, 2)  # [B, N, 3·all_head_dim]
        groups = b * self.area
        q, k, v = (
            tokens.reshape(groups, n // self.area, self.num_heads, 3 * self.head_dim)
            .permute(0, 2, 3, 1)
            .split((self.head_dim, self.head_dim, self.head_dim), dim=2)
        )
        attn = ((q * self.head_dim**-0.5).transpose(-2, -1) @ k).softmax(dim=-1)
        out = v @ attn.transpose(-2, -1)  # [B·area, heads, head_dim, N/area]
        out = self._to_map(out, b, h, w)
        return self.proj(out + self.pe(self._to_map(v, b, h, w)))

    def _to_map(self, t: torch.Tensor, b: int, h: int, w: int) -> torch.Tensor:
        """``[B·area, heads, head_dim, N/area]`` → ``[B, all_head_dim, H, W]``."""
        t = t.permute(0, 3, 1, 2).reshape(b, h * w, self.all_head_dim)
        return t.transpose(1, 2).reshape(b, self.all_head_dim, h, w)


class ABlock(nn.Module):
    """Area attention then a 1×1 MLP (``dim → int(dim·mlp_ratio) → dim``), both residual.

    Shapes: ``[B, dim, H, W]`` → ``[B, dim, H, W]``.

    Convolution weights start from a truncated normal (std 0.02), as in the YOLO12 design.

    Reference: Tian et al., YOLOv12, 2025.

    Args:
        dim: Channels.
        num_heads: Attention heads.
        mlp_ratio: MLP hidden width as a fraction of ``dim``.
        area: Number of token groups for the area attention.
    """

    def __init__(self, dim: int, num_heads: int, mlp_ratio: float = 1.2, area: int = 1) -> None:
        super().__init__()
        self.attn = AAttn(dim, num_heads=num_heads, area=area)
        hidden = int(dim * mlp_ratio)
        self.mlp = nn.Sequential(Conv(dim, hidden, 1), Conv(hidden, dim, 1, act=False))
        for module in self.modules():
            if isinstance(module, nn.Conv2d):
                nn.init.trunc_normal_(module.weight, std=0.02)
                if module.bias is not None:
                    nn.init.zeros_(module.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(x)
        return x + self.mlp(x)


@register(
    "A2C2f",
    repeat_aware=True,
    scale_kwargs={
        "l": {"residual": True, "mlp_ratio": 1.2},
        "x": {"residual": True, "mlp_ratio": 1.2},
    },
    context=YOLO11_CONTEXT,
)
class A2C2f(nn.Module):
    """Residual ELAN block with area-attention stages (YOLO12).

    Shapes: ``[B, in_channels, H, W]`` → ``[B, out_channels, H, W]``.

    ``cv1`` maps to ``c = int(out_channels · expansion)`` channels (a multiple of 32); each of the
    ``repeats`` stages is two ABlocks with ``c // 32`` heads (or a ``C3k(c, c, 2)`` when ``a2`` is
    off); ``cv2`` fuses the ``1 + repeats`` maps. With ``a2`` and ``residual`` the output is
    ``x + gamma · y`` with a per-channel layer scale ``gamma`` initialised to 0.01. Scales l/x set
    ``residual=True, mlp_ratio=1.2`` (as ``parse_model`` in ``ultralytics/nn/tasks.py``).

    Reference: Tian et al., YOLOv12, 2025; Jocher et al., Ultralytics YOLO12, 2025.

    Args:
        in_channels: Input channels.
        out_channels: Output channels.
        repeats: Number of stages.
        a2: Use area-attention stages (otherwise C3k stages).
        area: Token groups of the area attention.
        residual: Layer-scaled residual connection around the block (needs equal channels).
        mlp_ratio: ABlock MLP width ratio.
        expansion: Hidden width as a fraction of ``out_channels``.
        groups: Groups of the C3k convolutions (``a2=False``).
        shortcut: Residuals inside the C3k stages (``a2=False``).

    Raises:
        ValueError: If the hidden width is not a multiple of 32 with ``a2``, or ``residual`` is
            requested with different input and output channels.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        repeats: int = 1,
        a2: bool = True,
        area: int = 1,
        residual: bool = False,
        mlp_ratio: float = 2.0,
        expansion: float = 0.5,
        groups: int = 1,
        shortcut: bool = True,
    ) -> None:
        super().__init__()
        hidden = int(out_channels * expansion)
        if a2 and hidden % 32:
            raise ValueError(
                f"A2C2f: hidden width int({out_channels}*{expansion})={hidden} must be a "
                "multiple of 32 (one attention head per 32 channels)"
            )
        if a2 and residual and in_channels != out_channels:
            raise ValueError(
                f"A2C2f: residual=True needs in_channels ({in_channels}) == out_channels "
                f"({out_channels})"
            )
        self.cv1 = Conv(in_channels, hidden, 1)
        self.cv2 = Conv((1 + repeats) * hidden, out_channels, 1)
        self.gamma = nn.Parameter(0.01 * torch.ones(out_channels)) if a2 and residual else None
        self.m = nn.ModuleList(
            nn.Sequential(*(ABlock(hidden, hidden // 32, mlp_ratio, area) for _ in range(2)))
            if a2
            else C3k(hidden, hidden, 2, shortcut, groups)
            for _ in range(repeats)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = [self.cv1(x)]
        for stage in self.m:
            y.append(stage(y[-1]))
        out = self.cv2(torch.cat(y, 1))
        if self.gamma is not None:
            return x + self.gamma.view(1, -1, 1, 1) * out
        return out
