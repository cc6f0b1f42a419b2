"""The YOLOv10 detection head: dual (one-to-many + one-to-one) branches, NMS-free inference.

Reference: Wang et al., "YOLOv10: Real-Time End-to-End Object Detection", NeurIPS 2024
(arXiv:2405.14458), §3.1 (consistent dual assignments) and §3.2 (lightweight classification head);
as Ultralytics 8.4.190's ``ultralytics/nn/modules/head.py`` ``v10Detect`` (with ``end2end`` on).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from typing import Any

import torch
import torch.nn as nn

from fruitnet.heads.base import is_exporting
from fruitnet.heads.detect import Detect
from fruitnet.heads.v10_loss import DualAssignmentLoss
from fruitnet.ops.boxes import dist2bbox
from fruitnet.registry import register

#: Detections the one-to-one branch keeps per image (Ultralytics' ``Detect.max_det``).
MAX_DET = 300


def _check(arguments: dict[str, Any]) -> str | None:
    max_det = arguments.get("max_det", MAX_DET)
    if isinstance(max_det, bool) or not isinstance(max_det, int) or max_det < 1:
        return f"max_det must be a positive integer, got {max_det!r}"
    return None


@register("v10Detect", role="head", aliases=("V10Detect",), check=_check)
class V10Detect(Detect):
    """YOLOv10 head: a one-to-many YOLOv8 branch for training and a one-to-one twin that
    predicts one box per object, so eval needs no NMS.

    Per level the one-to-many branch is :class:`~fruitnet.heads.detect.Detect` with the
    light class branch ([DWConv3×3, Conv1×1] → [DWConv3×3, Conv1×1] → Conv2d(c3, nc, 1),
    ``c3 = max(c0, min(nc, 100))``) and the box branch Conv3×3 → Conv3×3 → Conv2d(c2, 4·reg_max,
    1); ``one2one_cv2`` / ``one2one_cv3`` are deep copies made at construction (same initial
    weights; :meth:`bias_init` sets both). In training the one-to-one branch reads detached
    features, so only the one-to-many loss shapes the backbone (as Ultralytics).

    Shapes:
        Input: a list of ``nl`` maps ``[B, in_channels[i], H_i, W_i]``.
        Training: a list of raw maps ``[B, 2·(4·reg_max + nc), H_i, W_i]``: the one-to-many
        outputs (box logits, class logits), then the one-to-one outputs (:meth:`split_branches`).
        Eval (one-to-one branch only): ``[B, max_det, 6]`` rows ``x1, y1, x2, y2, score, class``
        in input pixels, best score first (``output_format = "xyxy_score_class_topk"``). The
        rows are the top ``max_det`` (anchor, class) pairs by sigmoid score among the
        ``max_det`` anchors with the best class score, so one anchor may give rows for two
        classes; when there are fewer than ``max_det`` anchors the last rows are zeros. The
        same selection is in the exported graph (TopK, no NonMaxSuppression).

    :attr:`nms_free` tells the predictor, the validator and the exporter to take these rows as
    the detections (score > conf, first max_det) instead of running NMS.

    Args:
        nc: Number of classes.
        max_det: Rows of the eval output (detections per image).
        reg_max: DFL bins per box side.
        in_channels: Channels of each input level (given by the builder).

    Example:
        >>> head = V10Detect(2, max_det=10, in_channels=[64, 128, 256]).eval()
        >>> head.set_strides([8, 16, 32])
        >>> levels = ((64, 8), (128, 16), (256, 32))
        >>> head([torch.zeros(1, c, 64 // s, 64 // s) for c, s in levels]).shape
        torch.Size([1, 10, 6])
    """

    output_format = "xyxy_score_class_topk"
    loss_names = ("box", "cls", "dfl")
    anchor_axis = 1  # the rows; their number is max_det, fixed in an export
    quant_branches = ("one2one_cv2.", "one2one_cv3.")
    nms_free = True

    def __init__(
        self,
        nc: int = 80,
        max_det: int = MAX_DET,
        reg_max: int = 16,
        *,
        in_channels: Sequence[int],
    ) -> None:
        super().__init__(nc, reg_max, "dwconv", in_channels=in_channels)
        problem = _check({"max_det": max_det})
        if problem:
            raise ValueError(f"v10Detect: {problem}")
        self.max_det = max_det
        self.one2one_cv2 = copy.deepcopy(self.cv2)
        self.one2one_cv3 = copy.deepcopy(self.cv3)

    def bias_init(self) -> None:
        """Detect's prior biases on both branches (box 2.0, class log(5 / nc / (640 / s)²))."""
        super().bias_init()
        for box, cls, s in zip(self.one2one_cv2, self.one2one_cv3, self.stride.tolist()):
            box[-1].bias.data.fill_(2.0)
            cls[-1].bias.data[: self.nc] = math.log(5 / self.nc / (640 / s) ** 2)

    def _branch(
        self, x: list[torch.Tensor], box: nn.ModuleList, cls: nn.ModuleList
    ) -> list[torch.Tensor]:
        return [torch.cat((box[i](x[i]), cls[i](x[i])), 1) for i in range(self.nl)]

    def forward(self, x: list[torch.Tensor]) -> list[torch.Tensor] | torch.Tensor:
        if not self.training:
            return self.decode_fp32(self._branch(x, self.one2one_cv2, self.one2one_cv3))
        one2many = self._branch(x, self.cv2, self.cv3)
        one2one = self._branch([xi.detach() for xi in x], self.one2one_cv2, self.one2one_cv3)
        return [torch.cat(pair, 1) for pair in zip(one2many, one2one)]

    def split_branches(
        self, raw: list[torch.Tensor]
    ) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """Train-mode maps → ``(one-to-many, one-to-one)`` lists of ``[B, no, H_i, W_i]`` maps,
        ``no = 4·reg_max + nc`` (the layout :class:`~fruitnet.heads.detect.Detect` trains on)."""
        return [r[:, : self.no] for r in raw], [r[:, self.no :] for r in raw]

    def decode(self, raw: list[torch.Tensor]) -> torch.Tensor:
        """One-to-one maps ``[B, no, H_i, W_i]`` (or the train-mode maps, whose one-to-one half is
        used) → ``[B, max_det, 6]`` rows (class docstring)."""
        if not is_exporting() and raw[0].shape[1] == 2 * self.no:  # (export: eval maps only)
            raw = self.split_branches(raw)[1]
        b = raw[0].shape[0]
        flat = torch.cat([r.reshape(b, self.no, -1) for r in raw], 2)
        box, cls = flat.split((4 * self.reg_max, self.nc), 1)
        anchors, strides = self._anchors_for(raw)
        xyxy = dist2bbox(self.dfl(box), anchors.unsqueeze(0), xywh=False, dim=1) * strides
        return self.select(xyxy.transpose(1, 2), cls.sigmoid().transpose(1, 2))

    def select(self, boxes: torch.Tensor, scores: torch.Tensor) -> torch.Tensor:
        """Top-``max_det`` selection without NMS: ``boxes [B, A, 4]``, ``scores [B, A, nc]`` →
        ``[B, max_det, 6]``.

        First the ``max_det`` anchors with the best class score, then the ``max_det`` best
        (anchor, class) scores among them (Ultralytics' ``Detect.get_topk_index``, whose order
        of equal scores it keeps). With fewer anchors than ``max_det``, and always in an exported
        graph (which must run at any input size), ``max_det`` zero rows are appended before
        selecting; rows that select one of them stay zero.
        """
        b, a, nc = scores.shape
        k = self.max_det
        if is_exporting() or a < k:
            boxes = torch.cat((boxes, boxes.new_zeros(b, k, 4)), 1)
            scores = torch.cat((scores, scores.new_zeros(b, k, nc)), 1)
        anchor = scores.amax(2).topk(k, dim=1).indices  # [B, k]
        candidates = scores.gather(1, anchor.unsqueeze(2).expand(-1, -1, nc))  # [B, k, nc]
        score, flat = candidates.flatten(1).topk(k, dim=1)
        label = flat % nc
        anchor = anchor.gather(1, torch.div(flat, nc, rounding_mode="floor"))
        box = boxes.gather(1, anchor.unsqueeze(2).expand(-1, -1, 4))
        rows = torch.cat((box, score.unsqueeze(2), label.unsqueeze(2).to(box.dtype)), 2)
        return rows * (score > 0).unsqueeze(2).to(rows.dtype)

    def build_loss(self, hyp: dict[str, Any] | None = None) -> nn.Module:
        """Consistent dual assignments (:class:`~fruitnet.heads.v10_loss.DualAssignmentLoss`):
        the YOLOv8 loss on the one-to-many branch (top 10) plus on the one-to-one branch (top 1).

        Args:
            hyp: Optional overrides: gains ``box`` (7.5), ``cls`` (0.5), ``dfl`` (1.5); the
                one-to-many ``tal_topk`` (10); ``e2e`` ``sum`` (default) or ``decay``
                (Ultralytics 8.4's ``E2ELoss``; see :mod:`fruitnet.heads.v10_loss`). Other keys
                are ignored.
        """
        return DualAssignmentLoss.from_head(self, hyp)

    @classmethod
    def split_decoded(cls, pred: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``[B, K, 6]`` rows → xyxy ``boxes [B, K, 4]`` and one-hot ``scores [B, K, C]`` (each
        row's score at its class; ``C`` = largest class id + 1, the rows do not carry nc).

        For code written for NMS heads only: the predictor, validator and exporter read the rows
        directly (:attr:`nms_free`).
        """
        classes = pred[..., 5].long()
        c = int(classes.max()) + 1 if classes.numel() else 1
        onehot = torch.nn.functional.one_hot(classes, c).to(pred.dtype)
        return pred[..., :4], onehot * pred[..., 4:5]
