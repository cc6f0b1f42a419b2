"""YOLOv8/YOLO11 instance-segmentation head: Detect + mask coefficients + shared prototypes.

References: YOLACT (Bolya et al., ICCV 2019) — per-instance coefficients over shared prototype
masks; YOLOv8-seg (Jocher et al. 2023, Ultralytics ``nn/modules/head.py`` ``Segment``); the optional
amodal branch follows ORCNN (Follmann et al., WACV 2019: a second mask head for the whole, partly
hidden object next to the visible one), here as a second coefficient branch over the same
prototypes.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
import torch.nn as nn

from fruitnet.backbones.conv import Conv
from fruitnet.heads.detect import Detect
from fruitnet.heads.proto import Proto
from fruitnet.heads.segment_loss import SegmentationLoss
from fruitnet.registry import register


def _coefficient_branch(c: int, c4: int, nm: int) -> nn.Sequential:
    return nn.Sequential(Conv(c, c4, 3), Conv(c4, c4, 3), nn.Conv2d(c4, nm, 1))


@register("Segment", role="head", context_kwargs=("cls_branch",), scaled_args=("npr",))
class Segment(Detect):
    """Detect head plus ``nm`` mask coefficients per anchor and ``nm`` prototype masks.

    ``proto = Proto(c0, npr, nm)`` on the finest level (prototypes at stride 4); per level a
    coefficient branch ``cv4 = Conv(c, c4, 3) → Conv(c4, c4, 3) → Conv2d(c4, nm, 1)`` with
    ``c4 = max(c0 // 4, nm)``. With ``amodal=True`` a second branch ``cv5`` of the same structure
    predicts amodal-mask coefficients over the same prototypes. Submodules are created in
    Ultralytics' order (``cv2``, ``cv3``, ``dfl``, ``proto``, ``cv4``; then ``cv5``), so its
    ``Segment`` state dicts map by name and by order. In a YAML, ``npr`` is width-scaled like an
    output channel count (yolov8n: 256 → 64); ``nm`` is not.

    Shapes (``K = nm · mask_count``: visible coefficients first, then amodal ones;
    ``A = Σ H_i·W_i``; prototypes at twice the finest level's resolution):
        Input: a list of ``nl`` maps ``[B, in_channels[i], H_i, W_i]``.
        Training: ``(raw, coeffs, protos)``: ``raw`` = Detect's list
        ``[B, 4·reg_max + nc, H_i, W_i]``, ``coeffs [B, K, A]``, ``protos [B, nm, 2H_0, 2W_0]``.
        Eval: ``(decoded, coeffs, protos)``: ``decoded [B, 4 + nc, A]`` exactly as Detect's
        (``output_format = "xywh_cls+masks"``).

    Args:
        nc: Number of classes.
        nm: Number of prototypes (and of coefficients per mask).
        npr: Prototype-branch channels.
        amodal: Add the amodal coefficient branch (``mask_count = 2``).
        reg_max: DFL bins per box side.
        cls_branch: ``"conv"`` (YOLOv8) or ``"dwconv"`` (YOLO11; from the graph's context).
        in_channels: Channels of each input level (given by the builder).

    Example:
        >>> head = Segment(2, 8, 16, in_channels=[32, 64, 128]).eval()
        >>> head.set_strides([8, 16, 32])
        >>> levels = ((32, 8), (64, 16), (128, 32))
        >>> dec, coeffs, protos = head([torch.zeros(1, c, 64 // s, 64 // s) for c, s in levels])
        >>> dec.shape, coeffs.shape, protos.shape
        (torch.Size([1, 6, 84]), torch.Size([1, 8, 84]), torch.Size([1, 8, 16, 16]))
    """

    output_format = "xywh_cls+masks"
    loss_names = ("box", "seg", "cls", "dfl")
    quant_branches = ("cv2.", "cv3.", "proto.", "cv4.", "cv5.")
    mask_count = 1

    def __init__(
        self,
        nc: int = 80,
        nm: int = 32,
        npr: int = 256,
        amodal: bool = False,
        reg_max: int = 16,
        cls_branch: str = "conv",
        *,
        in_channels: Sequence[int],
    ) -> None:
        super().__init__(nc, reg_max, cls_branch, in_channels=in_channels)
        if not isinstance(amodal, bool):
            raise ValueError(f"Segment: amodal must be true or false, got {amodal!r}")
        for what, value in (("nm", nm), ("npr", npr)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"Segment: {what} must be a positive int, got {value!r}")
        self.nm, self.npr, self.amodal = int(nm), int(npr), amodal
        self.mask_count = 2 if amodal else 1
        if amodal:
            self.loss_names = (*Segment.loss_names, "amodal")
        c4 = max(in_channels[0] // 4, self.nm)
        self.proto = Proto(in_channels[0], self.nm, self.npr)
        self.cv4 = nn.ModuleList(_coefficient_branch(c, c4, self.nm) for c in in_channels)
        self.cv5 = (
            nn.ModuleList(_coefficient_branch(c, c4, self.nm) for c in in_channels)
            if amodal
            else None
        )

    def forward(self, x: list[torch.Tensor]) -> tuple[Any, torch.Tensor, torch.Tensor]:
        raw = [torch.cat((self.cv2[i](x[i]), self.cv3[i](x[i])), 1) for i in range(self.nl)]
        outputs = (raw, self.coefficients(x), self.proto(x[0]))
        return outputs if self.training else self.decode_fp32(outputs)

    def coefficients(self, x: list[torch.Tensor]) -> torch.Tensor:
        """Mask coefficients ``[B, nm · mask_count, A]`` (visible, then amodal)."""
        b = x[0].shape[0]
        branches = [self.cv4] if self.cv5 is None else [self.cv4, self.cv5]
        return torch.cat(
            [torch.cat([m[i](x[i]).view(b, self.nm, -1) for i in range(self.nl)], 2)
             for m in branches],
            1,
        )  # fmt: skip

    def decode(
        self, outputs: tuple[list[torch.Tensor], torch.Tensor, torch.Tensor]
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Train-mode ``(raw, coeffs, protos)`` → eval-mode ``(decoded, coeffs, protos)``."""
        if not (isinstance(outputs, tuple) and len(outputs) == 3):
            raise TypeError("Segment.decode takes the train-mode tuple (raw, coeffs, protos)")
        raw, coeffs, protos = outputs
        return super().decode(raw), coeffs, protos

    def build_loss(self, hyp: dict[str, Any] | None = None) -> nn.Module:
        """The YOLOv8 segmentation loss (:class:`~fruitnet.heads.segment_loss.SegmentationLoss`).

        Args:
            hyp: Optional overrides of the detection gains (``box`` also weighs the mask terms),
                ``tal_topk`` and ``overlap_mask`` (False: one mask per target); other keys are
                ignored.
        """
        return SegmentationLoss.from_head(self, hyp)

    @classmethod
    def split_decoded(cls, pred: Sequence[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """``(decoded, coeffs, protos)`` → xyxy ``boxes [B, A, 4]``, ``scores [B, A, nc]``."""
        return super().split_decoded(pred[0])

    @classmethod
    def split_masks(cls, pred: Sequence[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """``(decoded, coeffs, protos)`` → ``coeffs [B, A, K]`` and ``protos [B, nm, Hp, Wp]``."""
        return pred[1].transpose(1, 2), pred[2]
