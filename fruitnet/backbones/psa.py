"""Position-sensitive attention of YOLO11: Attention, PSABlock and the registered C2PSA."""

from __future__ import annotations

import torch
import torch.nn as nn

from fruitnet.backbones.conv import Conv, DWConv
from fruitnet.registry import register

__all__ = ["Attention", "C2PSA", "PSABlock"]


class Attention(nn.Module):
    """Multi-head self-attention over all ``H·W`` positions, plus a depth-wise positional term.

    Shapes: ``[B, dim, H, W]`` → ``[B, dim, H, W]``.

    ``qkv`` is laid out head by head (``[q_h, k_h, v_h]`` for each head h), keys/queries have
    ``key_dim = int(dim / num_heads * attn_ratio)`` channels per head, values ``dim / num_heads``.
    The 3×3 depth-wise ``pe`` runs on the values and is added to the attention output.

    Reference: Jocher & Qiu, Ultralytics YOLO11, 2024 (after Wang et al., YOLOv10, 2024).

    Args:
        dim: Channels; must be divisible by ``num_heads``.
        num_heads: Attention heads.
        attn_ratio: Key width as a fraction of the head width.
    """

    def __init__(self, dim: int, num_heads: int = 8, attn_ratio: float = 0.5) -> None:
        super().__init__()
        if dim % num_heads:
            raise ValueError(f"Attention: dim={dim} is not divisible by num_heads={num_heads}")
        self.num_heads = num_heads
        self.head_dim = dim // num_heads
        self.key_dim = int(self.head_dim * attn_ratio)
        self.scale = self.key_dim**-0.5
        self.qkv = Conv(dim, dim + 2 * self.key_dim * num_heads, 1, act=False)
        self.proj = Conv(dim, dim, 1, act=False)
        self.pe = DWConv(dim, dim, 3, act=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, h, w = x.shape
        per_head = 2 * self.key_dim + self.head_dim
        q, k, v = (
            self.qkv(x)
            .view(b, self.num_heads, per_head, h * w)
            .split((self.key_dim, self.key_dim, self.head_dim), dim=2)
        )
        attn = ((q * self.scale).transpose(-2, -1) @ k).softmax(dim=-1)
        out = (v @ attn.transpose(-2, -1)).view(b, c, h, w)
        return self.proj(out + self.pe(v.reshape(b, c, h, w)))


class PSABlock(nn.Module):
    """Attention then a 1×1 feed-forward network (``c → 2c → c``), each with a residual.

    Shapes: ``[B, channels, H, W]`` → ``[B, channels, H, W]``.

    Reference: Jocher & Qiu, Ultralytics YOLO11, 2024.

    Args:
        channels: Channels (divisible by ``num_heads``).
        attn_ratio: Key width as a fraction of the head width.
        num_heads: Attention heads.
        shortcut: Residual connections around the attention and the feed-forward network.
    """

    def __init__(
        self, channels: int, attn_ratio: float = 0.5, num_heads: int = 4, shortcut: bool = True
    ) -> None:
        super().__init__()
        self.attn = Attention(channels, num_heads=num_heads, attn_ratio=attn_ratio)
        self.ffn = nn.Sequential(
            Conv(channels, 2 * channels, 1), Conv(2 * channels, channels, 1, act=False)
        )
        self.add = shortcut

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(x) if self.add else self.attn(x)
        return x + self.ffn(x) if self.add else self.ffn(x)


@register("C2PSA", repeat_aware=True)
class C2PSA(nn.Module):
    """CSP block with ``repeats`` PSABlocks on one half of the channels (YOLO11 backbone end).

    Shapes: ``[B, in_channels, H, W]`` → ``[B, in_channels, H, W]`` (``out_channels`` must equal
    ``in_channels``).

    Hidden width ``c = int(in_channels * expansion)``; attention heads ``max(c // 64, 1)``.

    Reference: Jocher & Qiu, Ultralytics YOLO11, 2024.

    Args:
        in_channels: Input channels.
        out_channels: Output channels, equal to ``in_channels``.
        repeats: Number of PSABlocks.
        expansion: Hidden width as a fraction of ``in_channels``.

    Raises:
        ValueError: If ``out_channels != in_channels``.
    """

    def __init__(
        self, in_channels: int, out_channels: int, repeats: int = 1, expansion: float = 0.5
    ) -> None:
        super().__init__()
        if in_channels != out_channels:
            raise ValueError(
                f"C2PSA keeps its channel count: in_channels={in_channels} must equal "
                f"out_channels={out_channels}"
            )
        self.c = int(in_channels * expansion)
        self.cv1 = Conv(in_channels, 2 * self.c, 1)
        self.cv2 = Conv(2 * self.c, in_channels, 1)
        self.m = nn.Sequential(
            *(
                PSABlock(self.c, attn_ratio=0.5, num_heads=max(self.c // 64, 1))
                for _ in range(repeats)
            )
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        a, b = self.cv1(x).split((self.c, self.c), dim=1)
        return self.cv2(torch.cat((a, self.m(b)), 1))
