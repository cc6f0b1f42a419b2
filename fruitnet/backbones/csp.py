"""CSP feature blocks of the YOLOv5/v8/11 families: Bottleneck, C3, C3k, C2f and C3k2.

Definitions follow Ultralytics' ``ultralytics/nn/modules/block.py`` (hidden widths truncated with
``int()``). Attribute names (``cv1``, ``cv2``, ``cv3``, ``m``) and registration order match
Ultralytics so a checkpoint importer can map weights by order and shape.

References:
    Wang et al., "CSPNet: A New Backbone that can Enhance Learning Capability of CNN", CVPRW 2020.
    Jocher et al., Ultralytics YOLOv5 (2020), YOLOv8 (2023) and YOLO11 (2024).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn as nn

from fruitnet.backbones.conv import Conv
from fruitnet.registry import register

__all__ = ["Bottleneck", "C2f", "C2fSkeleton", "C3", "C3k", "C3k2"]

# Tells a later head that the graph is YOLO11-style (depth-wise class branch, as Ultralytics'
# ``Detect`` with ``legacy=False``, set by ``parse_model`` when a C3k2 or A2C2f is built).
YOLO11_CONTEXT = {"cls_branch": "dwconv"}


@register("Bottleneck")
class Bottleneck(nn.Module):
    """Two stacked convolutions with an optional residual connection.

    Shapes: ``[B, in_channels, H, W]`` → ``[B, out_channels, H, W]``.

    The residual is added only when ``shortcut`` is set and the channel counts match.

    Reference: He et al., "Deep Residual Learning for Image Recognition", CVPR 2016; the YOLOv5
    variant (Jocher et al., Ultralytics 2020).

    Args:
        in_channels: Input channels.
        out_channels: Output channels.
        shortcut: Add the input to the output when shapes allow it.
        groups: Groups of the second convolution.
        kernel_sizes: Kernel sizes of the first and second convolution.
        expansion: Hidden width as a fraction of ``out_channels``.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        shortcut: bool = True,
        groups: int = 1,
        kernel_sizes: tuple[int, int] = (3, 3),
        expansion: float = 0.5,
    ) -> None:
        super().__init__()
        hidden = int(out_channels * expansion)
        self.cv1 = Conv(in_channels, hidden, kernel_sizes[0])
        self.cv2 = Conv(hidden, out_channels, kernel_sizes[1], groups=groups)
        self.add = shortcut and in_channels == out_channels

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.cv2(self.cv1(x))
        return x + y if self.add else y


class _CSP3(nn.Module):
    """C3 skeleton: two parallel 1×1 branches, bottlenecks on the first, 1×1 fusion of both."""

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        repeats: int,
        shortcut: bool,
        groups: int,
        expansion: float,
        kernel_sizes: tuple[int, int],
    ) -> None:
        super().__init__()
        hidden = int(out_channels * expansion)
        self.cv1 = Conv(in_channels, hidden, 1)
        self.cv2 = Conv(in_channels, hidden, 1)
        self.cv3 = Conv(2 * hidden, out_channels, 1)
        self.m = nn.Sequential(
            *(
                Bottleneck(hidden, hidden, shortcut, groups, kernel_sizes, expansion=1.0)
                for _ in range(repeats)
            )
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.cv3(torch.cat((self.m(self.cv1(x)), self.cv2(x)), 1))


@register("C3", repeat_aware=True)
class C3(_CSP3):
    """CSP bottleneck with three convolutions (YOLOv5).

    Shapes: ``[B, in_channels, H, W]`` → ``[B, out_channels, H, W]``.

    Bottlenecks use a 1×1 then a 3×3 convolution at full hidden width (``expansion=1.0``).

    Reference: Wang et al., CSPNet, CVPRW 2020; Jocher et al., Ultralytics YOLOv5, 2020.

    Args:
        in_channels: Input channels.
        out_channels: Output channels.
        repeats: Number of bottlenecks.
        shortcut: Residual connections inside the bottlenecks.
        groups: Groups of the bottlenecks' 3×3 convolutions.
        expansion: Hidden width as a fraction of ``out_channels``.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        repeats: int = 1,
        shortcut: bool = True,
        groups: int = 1,
        expansion: float = 0.5,
    ) -> None:
        super().__init__(in_channels, out_channels, repeats, shortcut, groups, expansion, (1, 3))


@register("C3k", repeat_aware=True)
class C3k(_CSP3):
    """C3 with square ``kernel_size`` bottlenecks; the inner block of C3k2 and A2C2f (YOLO11).

    Shapes: ``[B, in_channels, H, W]`` → ``[B, out_channels, H, W]``.

    Reference: Jocher & Qiu, Ultralytics YOLO11, 2024.

    Args:
        in_channels: Input channels.
        out_channels: Output channels.
        repeats: Number of bottlenecks.
        shortcut: Residual connections inside the bottlenecks.
        groups: Groups of the bottlenecks' second convolutions.
        expansion: Hidden width as a fraction of ``out_channels``.
        kernel_size: Kernel size of both bottleneck convolutions.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        repeats: int = 1,
        shortcut: bool = True,
        groups: int = 1,
        expansion: float = 0.5,
        kernel_size: int = 3,
    ) -> None:
        super().__init__(
            in_channels,
            out_channels,
            repeats,
            shortcut,
            groups,
            expansion,
            (kernel_size, kernel_size),
        )


class C2fSkeleton(nn.Module):
    """The C2f data flow, shared by C2f, C3k2 and C2f-Faster; not registered itself.

    ``cv1`` makes ``2c`` channels, split in two halves; each inner block runs on the newest
    feature map and every intermediate map is concatenated before ``cv2``. ``split`` (not
    ``chunk``) keeps the ONNX graph free of shape-dependent ``Split`` attributes.

    Args:
        in_channels: Input channels.
        out_channels: Output channels.
        repeats: Number of inner blocks.
        expansion: Hidden width ``c`` as a fraction of ``out_channels``.
        make_block: Builds one inner block from the hidden width ``c``.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        repeats: int,
        expansion: float,
        make_block: Callable[[int], nn.Module],
    ) -> None:
        super().__init__()
        self.c = int(out_channels * expansion)
        self.cv1 = Conv(in_channels, 2 * self.c, 1)
        self.cv2 = Conv((2 + repeats) * self.c, out_channels, 1)
        self.m = nn.ModuleList(make_block(self.c) for _ in range(repeats))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = list(self.cv1(x).split((self.c, self.c), 1))
        for block in self.m:
            y.append(block(y[-1]))
        return self.cv2(torch.cat(y, 1))


@register("C2f", repeat_aware=True)
class C2f(C2fSkeleton):
    """CSP bottleneck with two convolutions and dense concatenation (YOLOv8).

    Shapes: ``[B, in_channels, H, W]`` → ``[B, out_channels, H, W]``.

    Reference: Jocher et al., Ultralytics YOLOv8, 2023.

    Args:
        in_channels: Input channels.
        out_channels: Output channels.
        repeats: Number of 3×3/3×3 bottlenecks (full hidden width).
        shortcut: Residual connections inside the bottlenecks.
        groups: Groups of the bottlenecks' second convolutions.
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
        super().__init__(
            in_channels,
            out_channels,
            repeats,
            expansion,
            lambda c: Bottleneck(c, c, shortcut, groups, (3, 3), expansion=1.0),
        )


@register(
    "C3k2",
    repeat_aware=True,
    scale_kwargs={"m": {"c3k": True}, "l": {"c3k": True}, "x": {"c3k": True}},
    context=YOLO11_CONTEXT,
)
class C3k2(C2fSkeleton):
    """C2f whose inner blocks are C3k (``c3k=True``) or half-width bottlenecks (YOLO11).

    Shapes: ``[B, in_channels, H, W]`` → ``[B, out_channels, H, W]``.

    Model scales m/l/x force ``c3k=True`` (as ``parse_model`` in ``ultralytics/nn/tasks.py``).

    Reference: Jocher & Qiu, Ultralytics YOLO11, 2024.

    Args:
        in_channels: Input channels.
        out_channels: Output channels.
        repeats: Number of inner blocks.
        c3k: Use ``C3k(c, c, 2)`` inner blocks instead of ``Bottleneck(c, c, expansion=0.5)``.
        expansion: Hidden width as a fraction of ``out_channels``.
        groups: Groups of the inner convolutions.
        shortcut: Residual connections inside the inner blocks.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        repeats: int = 1,
        c3k: bool = False,
        expansion: float = 0.5,
        groups: int = 1,
        shortcut: bool = True,
    ) -> None:
        def make_block(c: int) -> nn.Module:
            if c3k:
                return C3k(c, c, 2, shortcut, groups)
            return Bottleneck(c, c, shortcut, groups)

        super().__init__(in_channels, out_channels, repeats, expansion, make_block)
