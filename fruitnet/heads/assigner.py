"""Task-aligned label assignment for the anchor-free YOLOv8 loss.

Reference: TOOD task-aligned assignment (Feng et al., ICCV 2021), as configured by YOLOv8
(Jocher et al. 2023, Ultralytics ``ultralytics/utils/tal.py`` ``TaskAlignedAssigner``): topk 10,
α 0.5, β 6.0.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn as nn

from fruitnet.ops.boxes import bbox_iou, xywh2xyxy, xyxy2xywh


class Assignment(NamedTuple):
    """Per-anchor targets; ``B`` images, ``A`` anchors, ``C`` classes."""

    labels: torch.Tensor  # [B, A] int64 class of the assigned GT (GT 0's where background)
    boxes: torch.Tensor  # [B, A, 4] xyxy box of the assigned GT (GT 0's where background)
    scores: torch.Tensor  # [B, A, C] soft one-hot targets, zero where background
    fg_mask: torch.Tensor  # [B, A] bool foreground anchors
    gt_index: torch.Tensor  # [B, A] int64 index of the assigned GT within its image


class TaskAlignedAssigner(nn.Module):
    """Assign GT boxes to anchors by the alignment metric ``t = s^α · CIoU^β``.

    Per GT: candidates are the anchor centres strictly inside the GT box; among them the
    ``topk`` largest ``t`` are positives. An anchor that is positive for several GTs keeps the GT
    with the largest CIoU (over every GT that has it as a candidate). The class target of a
    positive anchor is ``t · max_IoU(gt) / max_t(gt)`` (per GT, maxima over its positives), so the
    best-aligned anchor of each GT gets that GT's best CIoU as its target score.

    With ``topk2`` < ``topk`` (Ultralytics 8.4's one-to-one assignment of end-to-end heads: 7
    then 1), each GT then keeps only its ``topk2`` best-aligned positives once the anchors
    claimed by several GTs are resolved.

    Ultralytics 8.4 also floors, for the candidate test only, each side of a GT box at the middle
    stride (16 px) so tiny boxes keep candidates: ``min_box_side`` reproduces it (``None`` = the
    plain box, as in Ultralytics ≤ 8.3 and TOOD).

    Shapes (``B`` images, ``A`` anchors, ``M`` padded GTs per image, ``C`` classes):
        ``pd_scores [B, A, C]`` (probabilities), ``pd_boxes [B, A, 4]`` xyxy, ``anchor_points
        [A, 2]`` (same unit as the boxes), ``gt_labels [B, M, 1]``, ``gt_boxes [B, M, 4]`` xyxy,
        ``mask_gt [B, M, 1]`` (1 = real GT, 0 = padding) → :class:`Assignment`.

    Args:
        topk: Positives per GT.
        num_classes: Number of classes ``C``.
        alpha: Exponent of the classification score.
        beta: Exponent of the CIoU.
        eps: Guard in the in-box test and the normalisation.
        min_box_side: Floor for GT sides in the candidate test (pixels), or ``None``.
        topk2: Positives per GT kept after the claims are resolved (``None`` = ``topk``).
    """

    def __init__(
        self,
        topk: int = 10,
        num_classes: int = 80,
        alpha: float = 0.5,
        beta: float = 6.0,
        eps: float = 1e-9,
        min_box_side: float | None = None,
        topk2: int | None = None,
    ) -> None:
        super().__init__()
        self.topk = topk
        self.topk2 = topk if topk2 is None else int(topk2)
        self.num_classes = num_classes
        self.alpha = alpha
        self.beta = beta
        self.eps = eps
        self.min_box_side = min_box_side

    @torch.no_grad()
    def forward(
        self,
        pd_scores: torch.Tensor,
        pd_boxes: torch.Tensor,
        anchor_points: torch.Tensor,
        gt_labels: torch.Tensor,
        gt_boxes: torch.Tensor,
        mask_gt: torch.Tensor,
    ) -> Assignment:
        b, a, c = pd_scores.shape
        m = gt_boxes.shape[1]
        if m == 0:
            return Assignment(
                labels=torch.zeros(b, a, dtype=torch.long, device=pd_scores.device),
                boxes=torch.zeros_like(pd_boxes),
                scores=torch.zeros_like(pd_scores),
                fg_mask=torch.zeros(b, a, dtype=torch.bool, device=pd_scores.device),
                gt_index=torch.zeros(b, a, dtype=torch.long, device=pd_scores.device),
            )
        labels = gt_labels.view(b, m).long()
        valid = mask_gt.view(b, m, 1).bool()

        candidates = self.in_box(anchor_points, gt_boxes) & valid  # [B, M, A]
        overlaps, align = self._metrics(pd_scores, pd_boxes, labels, gt_boxes, candidates)

        # Top-k per GT; rows of padding GTs select nothing.
        top = align.topk(min(self.topk, a), dim=-1).indices
        in_topk = torch.zeros_like(candidates).scatter_(-1, top, True)
        positive = in_topk & candidates  # [B, M, A]

        # An anchor claimed by several GTs goes to the GT it overlaps most.
        claimed = positive.sum(1, keepdim=True) > 1  # [B, 1, A]
        best_gt = torch.zeros_like(positive).scatter_(1, overlaps.argmax(1, keepdim=True), True)
        positive = torch.where(claimed, best_gt, positive)
        if self.topk2 != self.topk:  # keep each GT's topk2 best-aligned positives
            top2 = (align * positive).topk(min(self.topk2, a), dim=-1).indices
            positive = positive & torch.zeros_like(positive).scatter_(-1, top2, True)

        fg_mask = positive.any(1)  # [B, A]
        gt_index = positive.to(torch.uint8).argmax(1)  # [B, A], 0 for background
        target_labels = labels.gather(1, gt_index)
        target_boxes = gt_boxes.gather(1, gt_index.unsqueeze(-1).expand(-1, -1, 4))
        one_hot = torch.zeros_like(pd_scores).scatter_(-1, target_labels.clamp(min=0)[..., None], 1)
        one_hot = one_hot * fg_mask.unsqueeze(-1)

        # Normalise each GT's metrics so its best anchor gets its best CIoU.
        align = align * positive
        max_align = align.amax(-1, keepdim=True)  # [B, M, 1]
        max_overlap = (overlaps * positive).amax(-1, keepdim=True)
        norm = (align * max_overlap / (max_align + self.eps)).amax(1)  # [B, A]
        scores = one_hot * norm.unsqueeze(-1)
        return Assignment(target_labels, target_boxes, scores, fg_mask, gt_index)

    def in_box(self, points: torch.Tensor, gt_boxes: torch.Tensor) -> torch.Tensor:
        """Whether each anchor point is strictly inside each GT: ``[A, 2], [B, M, 4] → [B, M, A]``.

        With ``min_box_side`` set, sides shorter than it are widened to it about the box centre.
        """
        if self.min_box_side is not None:  # padding rows are masked out by the caller
            xywh = xyxy2xywh(gt_boxes)
            side = xywh[..., 2:].clamp(min=self.min_box_side)
            gt_boxes = xywh2xyxy(torch.cat((xywh[..., :2], side), -1))
        x1, y1, x2, y2 = gt_boxes.unsqueeze(-1).unbind(-2)  # each [B, M, 1]
        px, py = points[:, 0], points[:, 1]
        inside = (px - x1 > self.eps) & (py - y1 > self.eps)
        return inside & (x2 - px > self.eps) & (y2 - py > self.eps)

    def _metrics(
        self,
        pd_scores: torch.Tensor,
        pd_boxes: torch.Tensor,
        labels: torch.Tensor,
        gt_boxes: torch.Tensor,
        candidates: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """CIoU (clamped at 0) and alignment metric for candidate pairs, zero elsewhere.

        Only the candidate (image, GT, anchor) triples are evaluated, so memory scales with
        the number of candidates rather than B·M·A·4.
        """
        bi, gi, ai = candidates.nonzero(as_tuple=True)
        ciou = bbox_iou(gt_boxes[bi, gi], pd_boxes[bi, ai], ciou=True).clamp(min=0)
        score = pd_scores[bi, ai, labels[bi, gi]]
        overlaps = torch.zeros(candidates.shape, dtype=pd_boxes.dtype, device=pd_boxes.device)
        align = torch.zeros(candidates.shape, dtype=pd_scores.dtype, device=pd_scores.device)
        overlaps[bi, gi, ai] = ciou
        align[bi, gi, ai] = score.pow(self.alpha) * ciou.pow(self.beta)
        return overlaps, align
