"""YOLOX's decoupled, anchor-free detection head: separate class and box/objectness branches.

Reference: Ge et al., "YOLOX: Exceeding YOLO Series in 2021", arXiv:2107.08430 (Megvii
``yolox/models/yolo_head.py`` ``YOLOXHead``, version 0.3.0).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import torch
import torch.nn as nn

from fruitnet.backbones.conv import Conv
from fruitnet.backbones.darknet import NANO_DEPTHWISE, BaseConv
from fruitnet.heads.base import Head, is_exporting
from fruitnet.heads.yolox_loss import YOLOXLoss
from fruitnet.ops.boxes import make_anchors, xywh2xyxy
from fruitnet.registry import register


def _branch(channels: int, depthwise: bool) -> nn.Sequential:
    return nn.Sequential(
        BaseConv(channels, channels, 3, depthwise=depthwise),
        BaseConv(channels, channels, 3, depthwise=depthwise),
    )


@register("YOLOXHead", role="head", scaled_args=("hidden_channels",), scale_kwargs=NANO_DEPTHWISE)
class YOLOXHead(Head):
    """Per level: a 1×1 stem, then a class branch and a box branch (two 3×3 convs each).

    ``stems[i]`` = Conv(c_i, h, 1); ``cls_convs[i]`` / ``reg_convs[i]`` = two 3×3
    :class:`~fruitnet.backbones.darknet.BaseConv` (depth-wise separable with ``depthwise``, forced
    at scale ``nano``); ``cls_preds[i]`` = Conv2d(h, nc, 1) on the class branch, ``reg_preds[i]`` =
    Conv2d(h, 4, 1) and ``obj_preds[i]`` = Conv2d(h, 1, 1) on the box branch. ``h =
    hidden_channels`` (YOLOX: ``256 · width``; the builder scales the YAML value like a block's
    output channels). Module names follow YOLOX, so official weights map by name.

    Anchor-free, one prediction per cell: ``xy = (t_xy + cell) · stride`` (cell = the integer
    column/row, no half-cell offset), ``wh = exp(t_wh) · stride``.

    Shapes:
        Input: a list of ``nl`` maps ``[B, in_channels[i], H_i, W_i]``.
        Training: a list of raw maps ``[B, 5 + nc, H_i, W_i]`` = (t_x, t_y, t_w, t_h, objectness
        logit, class logits).
        Eval: ``[B, A, 5 + nc]``, ``A = Σ H_i·W_i``: (cx, cy, w, h) in input pixels, sigmoid
        objectness, sigmoid class scores (``output_format = "yolox_xywh_obj_cls"``; YOLOX's own
        eval output). Scores for NMS are objectness × class.

    Args:
        nc: Number of classes.
        hidden_channels: Width ``h`` of the stems and branches.
        depthwise: Depth-wise separable branch convolutions (YOLOX-Nano).
        prior_prob: Initial class and objectness probability (bias ``−log((1 − p) / p)``).
        in_channels: Channels of each input level (given by the builder).

    Example:
        >>> head = YOLOXHead(2, 32, in_channels=[64, 128, 256]).eval()
        >>> head.set_strides([8, 16, 32])
        >>> levels = ((64, 8), (128, 16), (256, 32))
        >>> head([torch.zeros(1, c, 64 // s, 64 // s) for c, s in levels]).shape
        torch.Size([1, 84, 7])
    """

    output_format = "yolox_xywh_obj_cls"
    loss_names = YOLOXLoss.loss_names
    anchor_axis = 1
    quant_branches = (
        "stems.", "cls_convs.", "reg_convs.", "cls_preds.", "reg_preds.", "obj_preds.",
    )  # fmt: skip

    def __init__(
        self,
        nc: int = 80,
        hidden_channels: int = 256,
        depthwise: bool = False,
        prior_prob: float = 0.01,
        *,
        in_channels: Sequence[int],
    ) -> None:
        super().__init__()
        if not in_channels:
            raise ValueError("YOLOXHead: in_channels must list one channel count per input level")
        if not 0 < prior_prob < 1:
            raise ValueError(f"YOLOXHead: prior_prob must be in (0, 1), got {prior_prob!r}")
        self.nc = int(nc)
        self.nl = len(in_channels)
        self.no = self.nc + 5
        self.prior_prob = float(prior_prob)
        h = int(hidden_channels)
        self.stems = nn.ModuleList(Conv(c, h, 1) for c in in_channels)
        self.cls_convs = nn.ModuleList(_branch(h, depthwise) for _ in in_channels)
        self.reg_convs = nn.ModuleList(_branch(h, depthwise) for _ in in_channels)
        self.cls_preds = nn.ModuleList(nn.Conv2d(h, self.nc, 1) for _ in in_channels)
        self.reg_preds = nn.ModuleList(nn.Conv2d(h, 4, 1) for _ in in_channels)
        self.obj_preds = nn.ModuleList(nn.Conv2d(h, 1, 1) for _ in in_channels)
        self.register_buffer("stride", torch.zeros(self.nl), persistent=False)
        self._cache_key: tuple | None = None
        self._grid = torch.empty(0)
        self._grid_strides = torch.empty(0)

    def set_strides(self, strides: Sequence[float] | torch.Tensor) -> None:
        """Record the per-level strides (input pixels per cell) found by the model's probe."""
        strides = torch.as_tensor(strides, dtype=torch.float32, device=self.stride.device)
        if strides.shape != (self.nl,) or not bool((strides > 0).all()):
            raise ValueError(f"YOLOXHead: need {self.nl} positive strides, got {strides.tolist()}")
        self.stride = strides
        self._cache_key = None

    def bias_init(self) -> None:
        """Class and objectness biases ``−log((1 − p) / p)`` (p = ``prior_prob``, 0.01)."""
        bias = -math.log((1 - self.prior_prob) / self.prior_prob)
        for conv in (*self.cls_preds, *self.obj_preds):
            conv.bias.data.fill_(bias)

    def forward(self, x: list[torch.Tensor]) -> list[torch.Tensor] | torch.Tensor:
        raw = []
        for i in range(self.nl):
            stem = self.stems[i](x[i])
            reg = self.reg_convs[i](stem)
            cls = self.cls_preds[i](self.cls_convs[i](stem))
            raw.append(torch.cat((self.reg_preds[i](reg), self.obj_preds[i](reg), cls), 1))
        if self.training:
            return raw
        return self.decode_fp32(raw)

    def decode(self, raw: list[torch.Tensor]) -> torch.Tensor:
        """Decode train-mode outputs ``[B, 5 + nc, H_i, W_i]`` into ``[B, A, 5 + nc]``."""
        pred = torch.cat([r.flatten(2) for r in raw], 2).permute(0, 2, 1)
        grid, strides = self.grid_for(raw)
        xy = (pred[..., :2] + grid) * strides
        wh = pred[..., 2:4].exp() * strides
        return torch.cat((xy, wh, pred[..., 4:].sigmoid()), 2)

    def grid_for(self, raw: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """Cell indices ``[A, 2]`` (column, row; no offset) and strides ``[A, 1]``, cached per
        shape (rebuilt in-graph while exporting)."""
        if is_exporting():
            return make_anchors(raw, self.stride, 0.0)
        key = (tuple(r.shape[2:] for r in raw), raw[0].device, raw[0].dtype)
        if key != self._cache_key:
            if not bool((self.stride > 0).all()):
                raise RuntimeError(
                    "YOLOXHead: strides are not set; the model must call head.set_strides(...) "
                    "after its stride probe"
                )
            self._grid, self._grid_strides = make_anchors(raw, self.stride, 0.0)
            self._cache_key = key
        return self._grid, self._grid_strides

    def build_loss(self, hyp: dict[str, Any] | None = None) -> nn.Module:
        """The YOLOX loss for this head (:class:`fruitnet.heads.yolox_loss.YOLOXLoss`).

        Args:
            hyp: Optional overrides: gains ``iou`` (5.0), ``obj`` (1.0), ``cls`` (1.0), ``l1``
                (1.0); ``use_l1`` (False) and ``l1_epochs`` (10); SimOTA ``center_radius`` (2.5)
                and ``candidate_topk`` (10). Other keys are ignored, so a full training config
                may be passed.
        """
        return YOLOXLoss.from_head(self, hyp)

    @classmethod
    def split_decoded(cls, pred: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``[B, A, 5 + nc]`` → xyxy ``boxes [B, A, 4]`` and ``scores = objectness × class``
        (YOLOX's ``postprocess``)."""
        return xywh2xyxy(pred[..., :4]), pred[..., 5:] * pred[..., 4:5]
