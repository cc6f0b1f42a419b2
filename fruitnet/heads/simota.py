"""SimOTA: YOLOX's dynamic-k label assignment (optimal transport simplified to a top-k per GT).

Reference: Ge et al., "YOLOX: Exceeding YOLO Series in 2021", arXiv:2107.08430, §2.2 (Megvii
``yolox/models/yolo_head.py`` ``get_assignments`` / ``get_in_boxes_info`` /
``dynamic_k_matching``, version 0.3.0); OTA from Ge et al., CVPR 2021.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn as nn

from fruitnet.ops.boxes import bbox_iou

#: Cost added to pairs whose anchor centre is not both inside the GT box and its centre region.
OUTSIDE_COST = 1e5


def _strictly_inside(px, py, x1, y1, x2, y2) -> torch.Tensor:
    """Points strictly inside boxes (broadcast): the smallest of the four margins is > 0."""
    return torch.stack((px - x1, py - y1, x2 - px, y2 - py), -1).amin(-1) > 0


class SimOTAAssignment(NamedTuple):
    """Per-anchor targets of a batch; ``B`` images, ``A`` anchors."""

    fg_mask: torch.Tensor  # [B, A] bool positive anchors
    gt_index: torch.Tensor  # [B, A] int64 matched GT within its image (0 where background)
    ious: torch.Tensor  # [B, A] IoU of the prediction with its matched GT (0 where background)


class SimOTAAssigner(nn.Module):
    """Assign GTs to anchors by SimOTA, one image at a time (vectorised over GTs and anchors).

    Per image:

    1. **Candidates**: anchors whose centre ``(cell + 0.5) · stride`` lies strictly inside some
       GT box or inside some GT's centre region (the square of half-side
       ``center_radius · stride`` about the GT centre). Other anchors are never positive.
    2. **Cost** of (GT, candidate): ``BCE(√(σ(cls)·σ(obj)), one-hot) summed over classes
       + iou_weight · (−log(IoU + 1e-8)) + 1e5 · [centre not inside both the box and the centre
       region of that GT]``.
    3. **Dynamic k** per GT: ``max(1, ⌊Σ of its candidate_topk largest IoUs⌋)``; the GT takes its
       k lowest-cost candidates.
    4. An anchor taken by several GTs keeps the one with the lowest cost (over all GTs).

    Boxes are ``(cx, cy, w, h)`` in input pixels. Inputs are read only (no gradient).

    Args:
        center_radius: Half-side of the centre region in strides.
        candidate_topk: IoUs summed for the dynamic k (also its upper bound).
        iou_weight: Weight of the IoU cost.
    """

    def __init__(
        self, center_radius: float = 2.5, candidate_topk: int = 10, iou_weight: float = 3.0
    ) -> None:
        super().__init__()
        if center_radius <= 0 or candidate_topk < 1:
            raise ValueError(
                "SimOTAAssigner: center_radius must be > 0 and candidate_topk >= 1, got "
                f"{center_radius!r}, {candidate_topk!r}"
            )
        self.center_radius = float(center_radius)
        self.candidate_topk = int(candidate_topk)
        self.iou_weight = float(iou_weight)

    @torch.no_grad()
    def forward(
        self,
        pred_boxes: torch.Tensor,
        cls_logits: torch.Tensor,
        obj_logits: torch.Tensor,
        centres: torch.Tensor,
        strides: torch.Tensor,
        gt_boxes: torch.Tensor,
        gt_labels: torch.Tensor,
        gt_valid: torch.Tensor,
    ) -> SimOTAAssignment:
        """Assign a batch.

        Args:
            pred_boxes: ``[B, A, 4]`` decoded predictions, xywh pixels.
            cls_logits: ``[B, A, C]`` class logits.
            obj_logits: ``[B, A]`` objectness logits.
            centres: ``[A, 2]`` anchor centres in pixels.
            strides: ``[A]`` anchor strides.
            gt_boxes: ``[B, M, 4]`` GT boxes, xywh pixels (padded).
            gt_labels: ``[B, M]`` GT classes.
            gt_valid: ``[B, M]`` bool, real GT (True) or padding; real GTs come first.

        Returns:
            :class:`SimOTAAssignment`.
        """
        b, a = pred_boxes.shape[:2]
        device = pred_boxes.device
        fg_mask = torch.zeros(b, a, dtype=torch.bool, device=device)
        gt_index = torch.zeros(b, a, dtype=torch.long, device=device)
        ious = torch.zeros(b, a, dtype=pred_boxes.dtype, device=device)
        counts = gt_valid.sum(1).tolist()
        for i, n in enumerate(counts):
            if n == 0:
                continue
            fg_mask[i], gt_index[i], ious[i] = self.assign_image(
                pred_boxes[i], cls_logits[i], obj_logits[i], centres, strides,
                gt_boxes[i, :n], gt_labels[i, :n].long(),
            )  # fmt: skip
        return SimOTAAssignment(fg_mask, gt_index, ious)

    def candidates(
        self, centres: torch.Tensor, strides: torch.Tensor, gt_boxes: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``in_box`` and ``in_centre`` ``[M, A]``: anchor centre strictly inside each GT box /
        inside its centre region."""
        cx, cy = centres[:, 0], centres[:, 1]
        gx, gy, gw, gh = gt_boxes.unsqueeze(-1).unbind(1)  # each [M, 1]
        r = self.center_radius * strides
        in_box = _strictly_inside(cx, cy, gx - gw / 2, gy - gh / 2, gx + gw / 2, gy + gh / 2)
        in_centre = _strictly_inside(cx, cy, gx - r, gy - r, gx + r, gy + r)
        return in_box, in_centre

    def assign_image(
        self,
        pred_boxes: torch.Tensor,
        cls_logits: torch.Tensor,
        obj_logits: torch.Tensor,
        centres: torch.Tensor,
        strides: torch.Tensor,
        gt_boxes: torch.Tensor,
        gt_labels: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One image with ``M ≥ 1`` GTs → ``fg_mask [A]``, ``gt_index [A]``, ``ious [A]``."""
        a = pred_boxes.shape[0]
        in_box, in_centre = self.candidates(centres, strides, gt_boxes)
        candidate = (in_box | in_centre).any(0)  # [A]
        cand = candidate.nonzero().squeeze(1)  # [N]
        fg_mask = torch.zeros(a, dtype=torch.bool, device=pred_boxes.device)
        gt_index = torch.zeros(a, dtype=torch.long, device=pred_boxes.device)
        ious = torch.zeros(a, dtype=pred_boxes.dtype, device=pred_boxes.device)
        if cand.numel() == 0:
            return fg_mask, gt_index, ious

        pair_iou = bbox_iou(gt_boxes[:, None], pred_boxes[cand][None], xywh=True, eps=0.0)
        cost = (
            self.class_cost(cls_logits[cand], obj_logits[cand], gt_labels)
            + self.iou_weight * -torch.log(pair_iou + 1e-8)
            + OUTSIDE_COST * ~(in_box[:, cand] & in_centre[:, cand])
        )  # [M, N]

        # Dynamic k: at most candidate_topk, so the k lowest costs lie in that many.
        k_max = min(self.candidate_topk, cand.numel())
        dynamic_k = pair_iou.topk(k_max, dim=1).values.sum(1).int().clamp(min=1)  # [M]
        lowest = cost.topk(k_max, dim=1, largest=False).indices  # [M, k_max], ascending cost
        take = torch.arange(k_max, device=cost.device) < dynamic_k.unsqueeze(1)
        matching = torch.zeros_like(cost, dtype=torch.bool).scatter_(1, lowest, take)

        # An anchor taken by several GTs goes to its lowest-cost GT.
        shared = matching.sum(0) > 1  # [N]
        cheapest = torch.zeros_like(matching).scatter_(0, cost.argmin(0, keepdim=True), True)
        matching = torch.where(shared.unsqueeze(0), cheapest, matching)

        positive = matching.any(0)  # [N]
        matched = matching.to(torch.uint8).argmax(0)  # [N]
        fg_mask[cand] = positive
        gt_index[cand] = torch.where(positive, matched, 0)
        ious[cand] = (pair_iou * matching).sum(0)
        return fg_mask, gt_index, ious

    @staticmethod
    def class_cost(
        cls_logits: torch.Tensor, obj_logits: torch.Tensor, gt_labels: torch.Tensor
    ) -> torch.Tensor:
        """``Σ_c BCE(√(σ(cls_c)·σ(obj)), [c = label])`` for every (GT, anchor) pair → ``[M, N]``.

        Computed without the ``[M, N, C]`` tensor: with ``q`` the joint score,
        ``Σ_c −log(1 − q_c) + log(1 − q_g) − log q_g`` for GT class ``g``. Logs are clamped at
        −100 as ``torch.nn.functional.binary_cross_entropy`` does.
        """
        q = (cls_logits.float().sigmoid() * obj_logits.float().sigmoid().unsqueeze(-1)).sqrt()
        log_q = torch.log(q).clamp(min=-100)
        log_not_q = torch.log(1 - q).clamp(min=-100)  # [N, C]
        background = -log_not_q.sum(-1)  # [N]
        return background.unsqueeze(0) + (log_not_q - log_q)[:, gt_labels].T
