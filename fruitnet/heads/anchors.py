"""The original anchor-based YOLOv5 detection head.

Reference: YOLOv5 (Jocher 2020, Ultralytics, v7.0 ``models/yolo.py`` ``Detect``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import torch
import torch.nn as nn

from fruitnet.heads.anchor_loss import AnchorLoss
from fruitnet.heads.base import Head, is_exporting
from fruitnet.ops.boxes import xywh2xyxy
from fruitnet.registry import register

YOLOV5_ANCHORS = (
    (10, 13, 16, 30, 33, 23),  # P3/8
    (30, 61, 62, 45, 59, 119),  # P4/16
    (116, 90, 156, 198, 373, 326),  # P5/32
)


@register("AnchorDetect", role="head", aliases=("YOLOv5Detect",))
class AnchorDetect(Head):
    """Coupled anchor-based head: one 1×1 Conv2d(c, na·(nc + 5)) per level.

    Each of the ``na`` anchors of a cell predicts (x, y, w, h, objectness, classes) as logits;
    decoded as ``xy = (2σ − 0.5 + cell) · stride`` and ``wh = (2σ)² · anchor`` (pixels).

    ``anchors`` is given in input pixels and stored as the persistent buffer :attr:`anchors`
    ``[nl, na, 2]`` in grid units of each level (YOLOv5's convention): the division happens when
    the model sets the strides, by ``head.set_strides(s)`` or ``head.stride = s`` (same effect;
    setting strides again rescales, it never divides twice).

    Shapes:
        Input: a list of ``nl`` maps ``[B, in_channels[i], H_i, W_i]``.
        Training: a list of raw maps ``[B, na, H_i, W_i, nc + 5]``.
        Eval: ``[B, na·Σ H_i·W_i, 5 + nc]``: (cx, cy, w, h) in input pixels, sigmoid objectness,
        sigmoid class scores (``output_format = "xywh_obj_cls"``).

    Args:
        nc: Number of classes.
        anchors: Per level, a flat (w0, h0, w1, h1, …) list in pixels (the YAML ``anchors:`` key).
        in_channels: Channels of each input level (given by the builder).

    Example:
        >>> head = AnchorDetect(1, in_channels=[64, 128, 256]).eval()
        >>> head.stride = [8, 16, 32]
        >>> levels = ((64, 8), (128, 16), (256, 32))
        >>> head([torch.zeros(1, c, 64 // s, 64 // s) for c, s in levels]).shape
        torch.Size([1, 252, 6])
    """

    output_format = "xywh_obj_cls"
    loss_names = ("box", "obj", "cls")
    anchor_axis = 1
    quant_branches = ("m.",)

    def __init__(
        self,
        nc: int = 80,
        anchors: Sequence[Sequence[float]] = YOLOV5_ANCHORS,
        *,
        in_channels: Sequence[int],
    ) -> None:
        super().__init__()
        if isinstance(anchors, int) or not all(len(a) % 2 == 0 and len(a) > 0 for a in anchors):
            raise ValueError(
                "AnchorDetect: anchors must be one flat (w, h, w, h, ...) pixel list per level, "
                f"e.g. [[10,13, 16,30, 33,23], ...]; got {anchors!r}"
            )
        if len(anchors) != len(in_channels):
            raise ValueError(
                f"AnchorDetect: {len(anchors)} anchor levels for {len(in_channels)} input levels; "
                "give one anchor list per input"
            )
        if len({len(a) for a in anchors}) != 1:
            raise ValueError("AnchorDetect: every level needs the same number of anchors")
        self.nc = int(nc)
        self.no = self.nc + 5
        self.nl = len(anchors)
        self.na = len(anchors[0]) // 2
        self.register_buffer(
            "anchors", torch.tensor(anchors, dtype=torch.float32).view(self.nl, self.na, 2)
        )
        self.m = nn.ModuleList(nn.Conv2d(c, self.na * self.no, 1) for c in in_channels)
        self.register_buffer("_stride", torch.zeros(self.nl), persistent=False)
        self._grid_cache: dict[int, tuple[tuple, torch.Tensor, torch.Tensor]] = {}

    @property
    def stride(self) -> torch.Tensor:
        """Per-level strides ``[nl]`` (zeros until the model sets them)."""
        return self._stride

    @stride.setter
    def stride(self, strides: Sequence[float] | torch.Tensor) -> None:
        self.set_strides(strides)

    def set_strides(self, strides: Sequence[float] | torch.Tensor) -> None:
        """Record the strides and express :attr:`anchors` in grid units of each level."""
        new = torch.as_tensor(strides, dtype=torch.float32, device=self._stride.device)
        if new.shape != (self.nl,) or not bool((new > 0).all()):
            raise ValueError(f"AnchorDetect: need {self.nl} positive strides, got {new.tolist()}")
        old = self._stride
        with torch.no_grad():
            if bool((old > 0).all()):  # already in grid units of the old strides
                self.anchors.mul_((old / new).view(-1, 1, 1).to(self.anchors))
            else:
                self.anchors.div_(new.view(-1, 1, 1).to(self.anchors))
            self._stride.copy_(new)
        self._grid_cache.clear()

    def bias_init(self) -> None:
        """Prior biases: obj += log(8 / (640 / s)²) (8 objects per 640² image), cls +=
        log(0.6 / (nc − 0.99999))."""
        if not bool((self._stride > 0).all()):
            raise RuntimeError("AnchorDetect.bias_init: strides are not set; call set_strides()")
        for conv, s in zip(self.m, self._stride.tolist()):
            bias = conv.bias.data.view(self.na, self.no)
            bias[:, 4] += math.log(8 / (640 / s) ** 2)
            bias[:, 5:] += math.log(0.6 / (self.nc - 0.99999))

    def forward(self, x: list[torch.Tensor]) -> list[torch.Tensor] | torch.Tensor:
        raw = []
        for i in range(self.nl):
            p = self.m[i](x[i])
            b, _, h, w = p.shape
            raw.append(p.view(b, self.na, self.no, h, w).permute(0, 1, 3, 4, 2).contiguous())
        if self.training:
            return raw
        return self.decode_fp32(raw)

    def decode(self, raw: list[torch.Tensor]) -> torch.Tensor:
        """Decode train-mode outputs ``[B, na, H_i, W_i, no]`` into ``[B, na·ΣHW, 5 + nc]``."""
        out = []
        for i, p in enumerate(raw):
            grid, anchor_px = self._grid(i, p)
            xy, wh, conf = p.sigmoid().split((2, 2, self.nc + 1), 4)
            xy = (xy * 2 + grid) * self._stride[i]
            wh = (wh * 2) ** 2 * anchor_px
            out.append(torch.cat((xy, wh, conf), 4).view(p.shape[0], -1, self.no))
        return torch.cat(out, 1)

    def _grid(self, i: int, p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Cell offsets ``[1, 1, H, W, 2]`` (x, y − 0.5), pixel anchors ``[1, na, 1, 1, 2]``."""
        key = (p.shape[2], p.shape[3], p.device, p.dtype)
        cached = self._grid_cache.get(i)
        if not is_exporting() and cached is not None and cached[0] == key:
            return cached[1], cached[2]
        if not is_exporting() and not bool((self._stride > 0).all()):
            raise RuntimeError(
                "AnchorDetect: strides are not set; the model must set head.stride after its "
                "stride probe (run the probe in train mode)"
            )
        ys = torch.arange(p.shape[2], device=p.device, dtype=p.dtype)
        xs = torch.arange(p.shape[3], device=p.device, dtype=p.dtype)
        gy, gx = torch.meshgrid(ys, xs, indexing="ij")
        grid = (torch.stack((gx, gy), -1) - 0.5).unsqueeze(0).unsqueeze(0)
        anchor_px = (self.anchors[i] * self._stride[i]).to(p.dtype).view(1, self.na, 1, 1, 2)
        if not is_exporting():
            self._grid_cache[i] = (key, grid, anchor_px)
        return grid, anchor_px

    def build_loss(self, hyp: dict[str, Any] | None = None) -> nn.Module:
        """The YOLOv5 loss for this head (:class:`fruitnet.heads.anchor_loss.AnchorLoss`).

        Args:
            hyp: Optional overrides of the YOLOv5 base gains ``box`` (0.05), ``obj`` (1.0),
                ``cls`` (0.5) (scaled inside by 3/nl, (imgsz/640)², nc/80 as in YOLOv5's train.py),
                ``anchor_t`` (4.0) and ``imgsz`` (640). Other keys are ignored.
        """
        return AnchorLoss.from_head(self, hyp)

    @classmethod
    def split_decoded(cls, pred: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``[B, A, 5 + nc]`` → xyxy ``boxes [B, A, 4]`` and ``scores = objectness × class``.

        With ``nc == 1`` YOLOv5 trains no class loss; the class logit keeps its prior (~1).
        """
        return xywh2xyxy(pred[..., :4]), pred[..., 5:] * pred[..., 4:5]
