"""Anchor-free, decoupled YOLOv8/YOLO11 detection head with DFL box regression.

Reference: YOLOv8 (Jocher et al. 2023, Ultralytics); box distributions from GFL/DFL (Li et al.,
NeurIPS 2020); as Ultralytics' ``ultralytics/nn/modules/head.py`` ``Detect``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import torch
import torch.nn as nn

from fruitnet.backbones.conv import Conv, DWConv
from fruitnet.heads.base import Head, is_exporting
from fruitnet.heads.detect_loss import DetectionLoss
from fruitnet.heads.dfl import DFL, ExportDFL
from fruitnet.ops.boxes import dist2bbox, make_anchors, xywh2xyxy
from fruitnet.registry import register

CLS_BRANCHES = ("conv", "dwconv")


def _class_branch(c: int, c3: int, nc: int, kind: str) -> nn.Sequential:
    if kind == "conv":  # YOLOv5u / YOLOv8
        return nn.Sequential(Conv(c, c3, 3), Conv(c3, c3, 3), nn.Conv2d(c3, nc, 1))
    # YOLO11 / YOLO12: depth-wise 3×3 followed by a point-wise 1×1, twice.
    return nn.Sequential(
        nn.Sequential(DWConv(c, c, 3), Conv(c, c3, 1)),
        nn.Sequential(DWConv(c3, c3, 3), Conv(c3, c3, 1)),
        nn.Conv2d(c3, nc, 1),
    )


@register("Detect", role="head", context_kwargs=("cls_branch",))
class Detect(Head):
    """Decoupled anchor-free detection head (one box and one class branch per pyramid level).

    Box branch per level: Conv(c, c2, 3) → Conv(c2, c2, 3) → Conv2d(c2, 4·reg_max, 1) with
    ``c2 = max(16, c0 // 4, 4·reg_max)``. Class branch with ``c3 = max(c0, min(nc, 100))``:
    ``"conv"`` = Conv3×3 → Conv3×3 → Conv2d(c3, nc, 1) (YOLOv5u/v8); ``"dwconv"`` =
    [DWConv3×3, Conv1×1] → [DWConv3×3, Conv1×1] → Conv2d(c3, nc, 1) (YOLO11/12). Submodule names
    and parameter order (``cv2``, ``cv3``, ``dfl``) follow Ultralytics so weights map by order.

    Shapes:
        Input: a list of ``nl`` maps ``[B, in_channels[i], H_i, W_i]``.
        Training: a list of raw maps ``[B, 4·reg_max + nc, H_i, W_i]`` (box logits first).
        Eval: ``[B, 4 + nc, A]``, ``A = Σ H_i·W_i`` (8400 at 640²): (cx, cy, w, h) in input pixels,
        then sigmoid class scores (``output_format = "xywh_cls"``).

    The model must set :attr:`stride` (e.g. ``head.set_strides([8, 16, 32])``) after its stride
    probe, then call :meth:`bias_init`.

    Args:
        nc: Number of classes.
        reg_max: DFL bins per box side.
        cls_branch: ``"conv"`` or ``"dwconv"`` (the builder passes it from the graph's context
            when C3k2/A2C2f are present).
        in_channels: Channels of each input level (given by the builder).

    Example:
        >>> head = Detect(2, in_channels=[64, 128, 256]).eval()
        >>> head.set_strides([8, 16, 32])
        >>> levels = ((64, 8), (128, 16), (256, 32))
        >>> head([torch.zeros(1, c, 64 // s, 64 // s) for c, s in levels]).shape
        torch.Size([1, 6, 84])
    """

    output_format = "xywh_cls"
    loss_names = ("box", "cls", "dfl")
    anchor_axis = 2
    quant_branches = ("cv2.", "cv3.")

    def __init__(
        self,
        nc: int = 80,
        reg_max: int = 16,
        cls_branch: str = "conv",
        *,
        in_channels: Sequence[int],
    ) -> None:
        super().__init__()
        if cls_branch not in CLS_BRANCHES:
            raise ValueError(f"Detect: cls_branch must be in {CLS_BRANCHES}, got {cls_branch!r}")
        if not in_channels:
            raise ValueError("Detect: in_channels must list one channel count per input level")
        self.nc = int(nc)
        self.nl = len(in_channels)
        self.reg_max = int(reg_max)
        self.no = self.nc + 4 * self.reg_max
        self.cls_branch = cls_branch
        c0 = in_channels[0]
        c2 = max(16, c0 // 4, 4 * self.reg_max)
        c3 = max(c0, min(self.nc, 100))
        self.cv2 = nn.ModuleList(
            nn.Sequential(Conv(c, c2, 3), Conv(c2, c2, 3), nn.Conv2d(c2, 4 * self.reg_max, 1))
            for c in in_channels
        )
        self.cv3 = nn.ModuleList(_class_branch(c, c3, self.nc, cls_branch) for c in in_channels)
        self.dfl = DFL(self.reg_max) if self.reg_max > 1 else nn.Identity()
        self.register_buffer("stride", torch.zeros(self.nl), persistent=False)
        self._cache_key: tuple | None = None
        self._anchors = torch.empty(0)
        self._strides = torch.empty(0)

    def set_strides(self, strides: Sequence[float] | torch.Tensor) -> None:
        """Record the per-level strides (input pixels per cell) found by the model's probe."""
        strides = torch.as_tensor(strides, dtype=torch.float32, device=self.stride.device)
        if strides.shape != (self.nl,):
            raise ValueError(f"Detect: expected {self.nl} strides, got {strides.tolist()}")
        self.stride = strides
        self._cache_key = None

    def bias_init(self) -> None:
        """Prior biases: box logits 2.0; class logits log(5 / nc / (640 / s)²) (≈0.01 objects)."""
        if not bool((self.stride > 0).all()):
            raise RuntimeError("Detect.bias_init: strides are not set; call set_strides() first")
        for box, cls, s in zip(self.cv2, self.cv3, self.stride.tolist()):
            box[-1].bias.data.fill_(2.0)
            cls[-1].bias.data[: self.nc] = math.log(5 / self.nc / (640 / s) ** 2)

    def forward(self, x: list[torch.Tensor]) -> list[torch.Tensor] | torch.Tensor:
        raw = [torch.cat((self.cv2[i](x[i]), self.cv3[i](x[i])), 1) for i in range(self.nl)]
        if self.training:
            return raw
        return self.decode_fp32(raw)

    def decode(self, raw: list[torch.Tensor]) -> torch.Tensor:
        """Decode train-mode outputs ``[B, no, H_i, W_i]`` into ``[B, 4 + nc, A]``."""
        b = raw[0].shape[0]
        flat = torch.cat([r.view(b, self.no, -1) for r in raw], 2)
        box, cls = flat.split((4 * self.reg_max, self.nc), 1)
        anchors, strides = self._anchors_for(raw)
        xywh = dist2bbox(self.dfl(box), anchors.unsqueeze(0), xywh=True, dim=1) * strides
        return torch.cat((xywh, cls.sigmoid()), 1)

    def _anchors_for(self, raw: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """Anchor points ``[2, A]`` and strides ``[1, A]``, cached per shape (not in export)."""
        if is_exporting():
            points, strides = make_anchors(raw, self.stride, 0.5)
            return points.transpose(0, 1), strides.transpose(0, 1)
        key = (tuple(r.shape[2:] for r in raw), raw[0].device, raw[0].dtype)
        if key != self._cache_key:
            if not bool((self.stride > 0).all()):
                raise RuntimeError(
                    "Detect: strides are not set; the model must call head.set_strides(...) after "
                    "its stride probe (run the probe in train mode)"
                )
            points, strides = make_anchors(raw, self.stride, 0.5)
            self._anchors, self._strides = points.transpose(0, 1), strides.transpose(0, 1)
            self._cache_key = key
        return self._anchors, self._strides

    def build_loss(self, hyp: dict[str, Any] | None = None) -> nn.Module:
        """The YOLOv8 loss for this head (:class:`fruitnet.heads.detect_loss.DetectionLoss`).

        Args:
            hyp: Optional overrides: gains ``box`` (7.5), ``cls`` (0.5), ``dfl`` (1.5); assigner
                ``tal_topk`` (10). Other keys are ignored, so a full training config may be passed.
        """
        return DetectionLoss.from_head(self, hyp)

    @classmethod
    def split_decoded(cls, pred: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``[B, 4 + nc, A]`` → xyxy ``boxes [B, A, 4]`` and ``scores [B, A, nc]``."""
        pred = pred.transpose(1, 2)
        return xywh2xyxy(pred[..., :4]), pred[..., 4:]

    def prepare_export(self) -> None:
        """The DFL with its softmax on the last axis (:class:`~fruitnet.heads.dfl.ExportDFL`)."""
        if isinstance(self.dfl, DFL):
            self.dfl = ExportDFL(self.dfl)
