"""The YOLOv8 detection loss: task-aligned assignment, BCE classes, CIoU boxes and DFL.

References: YOLOv8 (Jocher et al. 2023, Ultralytics); DFL from GFL (Li et al., NeurIPS 2020);
task-aligned assignment from TOOD (Feng et al., ICCV 2021); as Ultralytics'
``ultralytics/utils/loss.py`` ``v8DetectionLoss``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
import torch.nn as nn
import torch.nn.functional as F

from fruitnet.heads.assigner import Assignment, TaskAlignedAssigner
from fruitnet.ops.boxes import bbox2dist, bbox_iou, dist2bbox, make_anchors, xywh2xyxy

V8_DEFAULTS = {"box": 7.5, "cls": 0.5, "dfl": 1.5, "tal_topk": 10, "tal_topk2": None}


def pad_targets(
    targets: torch.Tensor, batch_size: int, scale: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Group flat targets by image into zero-padded per-image tensors.

    Args:
        targets: ``[N, 6]`` rows (image index, class, cx, cy, w, h), boxes normalised to 0..1.
        batch_size: Number of images ``B``.
        scale: ``[4]`` multiplier (w, h, w, h) from normalised to pixel units.

    Returns:
        ``labels [B, M, 1]``, pixel xyxy ``boxes [B, M, 4]`` and ``valid [B, M, 1]`` (bool),
        ``M`` = the largest number of targets in one image (0 when there are none). Targets keep
        their order within each image.
    """
    device = targets.device
    if targets.shape[0] == 0:
        empty = torch.zeros(batch_size, 0, 1, device=device)
        return empty, torch.zeros(batch_size, 0, 4, device=device), empty.bool()
    image = targets[:, 0].long()
    order = torch.sort(image, stable=True).indices
    targets, image = targets[order], image[order]
    counts = torch.bincount(image, minlength=batch_size)
    m = int(counts.max())
    first = torch.cumsum(counts, 0) - counts  # index of each image's first target
    slot = torch.arange(targets.shape[0], device=device) - first[image]
    labels = torch.zeros(batch_size, m, 1, device=device)
    boxes = torch.zeros(batch_size, m, 4, device=device)
    valid = torch.zeros(batch_size, m, 1, dtype=torch.bool, device=device)
    labels[image, slot, 0] = targets[:, 1]
    boxes[image, slot] = xywh2xyxy(targets[:, 2:6] * scale)
    valid[image, slot] = True
    return labels, boxes, valid


class DetectionLoss(nn.Module):
    """YOLOv8 loss for :class:`fruitnet.heads.detect.Detect` outputs.

    Components (each divided by ``S = max(Σ target scores, 1)``):
    box ``Σ (1 − CIoU)·w``, class ``Σ BCE(logits, soft targets)`` over all anchors and classes,
    DFL ``Σ DFL(ltrb)·w`` with ltrb targets clamped to ``[0, reg_max − 1 − 0.01]``; ``w`` is the
    positive anchor's target score. Gains box 7.5, cls 0.5, dfl 1.5.

    Call: ``loss, items = loss_fn(raw_outputs, targets)`` with ``raw_outputs`` the head's
    train-mode list ``[B, 4·reg_max + nc, H_i, W_i]`` and ``targets`` ``[N, 6]`` =
    (image index, class, cx, cy, w, h) normalised to the network input, whose size is
    ``(H_0, W_0) · stride_0``. ``loss`` = (gained sum) · B, for backward; ``items`` = detached
    ``[3]`` gained (box, cls, dfl), not multiplied by B.

    Args:
        nc: Number of classes.
        reg_max: DFL bins per side.
        strides: Per-level strides of the head.
        hyp: Overrides of ``box``, ``cls``, ``dfl`` gains, ``tal_topk`` and ``tal_topk2`` (the
            assigner's second cut, ``None`` = none); other keys ignored.
        min_box_side: Candidate-test floor for tiny GTs (see :class:`TaskAlignedAssigner`);
            default = the middle stride, as in Ultralytics 8.4.
    """

    loss_names = ("box", "cls", "dfl")

    def __init__(
        self,
        nc: int,
        reg_max: int,
        strides: Sequence[float] | torch.Tensor,
        hyp: Mapping[str, Any] | None = None,
        min_box_side: float | None | str = "auto",
    ) -> None:
        super().__init__()
        hyp = {**V8_DEFAULTS, **{k: v for k, v in (hyp or {}).items() if k in V8_DEFAULTS}}
        self.nc, self.reg_max, self.no = nc, reg_max, nc + 4 * reg_max
        self.gains = (float(hyp["box"]), float(hyp["cls"]), float(hyp["dfl"]))
        strides = torch.as_tensor(strides, dtype=torch.float32).flatten()
        if not bool((strides > 0).all()):
            raise ValueError("DetectionLoss: head strides are not set; build the loss after them")
        self.register_buffer("stride", strides.clone(), persistent=False)
        self.register_buffer("proj", torch.arange(reg_max, dtype=torch.float32), persistent=False)
        if min_box_side == "auto":
            min_box_side = float(strides[1] if len(strides) > 1 else strides[0])
        self.assigner = TaskAlignedAssigner(
            int(hyp["tal_topk"]),
            nc,
            alpha=0.5,
            beta=6.0,
            min_box_side=min_box_side,
            topk2=None if hyp["tal_topk2"] is None else int(hyp["tal_topk2"]),
        )

    @classmethod
    def from_head(cls, head: nn.Module, hyp: Mapping[str, Any] | None = None) -> DetectionLoss:
        """Build from a :class:`Detect` head whose strides are set."""
        return cls(head.nc, head.reg_max, head.stride.detach().cpu(), hyp)

    def forward(
        self, raw: list[torch.Tensor], targets: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        items = self.terms(raw, targets)[1]
        return items.sum() * raw[0].shape[0], items.detach()

    def terms(
        self, raw: list[torch.Tensor], targets: torch.Tensor
    ) -> tuple[Assignment, torch.Tensor, torch.Tensor]:
        """The assignment, the gained ``[3]`` (box, cls, dfl) items (not detached) and the input
        size ``(H, W)`` in pixels: what heads that add terms (masks) build on."""
        b = raw[0].shape[0]
        flat = torch.cat([r.view(b, self.no, -1) for r in raw], 2)
        pred_dist, logits = flat.split((4 * self.reg_max, self.nc), 1)
        pred_dist = pred_dist.permute(0, 2, 1).contiguous()  # [B, A, 4·reg_max]
        logits = logits.permute(0, 2, 1).contiguous()  # [B, A, nc]
        stride = self.stride.to(logits.device, logits.dtype)
        points, stride_a = make_anchors(raw, stride, 0.5)  # grid units, [A, 2] / [A, 1]
        imgsz = torch.tensor(raw[0].shape[2:], device=logits.device, dtype=logits.dtype) * stride[0]
        labels, gt_boxes, valid = pad_targets(
            targets.to(logits.device, logits.dtype), b, imgsz[[1, 0, 1, 0]]
        )
        pred_boxes = self.decode(points, pred_dist)  # xyxy, grid units

        assigned = self.assigner(
            logits.detach().sigmoid(),
            (pred_boxes.detach() * stride_a).to(gt_boxes.dtype),
            points * stride_a,
            labels,
            gt_boxes,
            valid,
        )
        scores_sum = assigned.scores.sum().clamp(min=1)
        loss_cls = F.binary_cross_entropy_with_logits(
            logits, assigned.scores.to(logits.dtype), reduction="none"
        ).sum()
        target_boxes = assigned.boxes / stride_a  # grid units, like the predictions
        loss_box, loss_dfl = self.box_losses(
            pred_dist, pred_boxes, points, target_boxes, assigned.scores, assigned.fg_mask
        )
        items = torch.stack((loss_box, loss_cls, loss_dfl)) / scores_sum
        items = items * torch.tensor(self.gains, device=items.device, dtype=items.dtype)
        return assigned, items, imgsz

    def decode(self, points: torch.Tensor, pred_dist: torch.Tensor) -> torch.Tensor:
        """Expected ltrb distances (softmax · bin index) → xyxy boxes in grid units."""
        b, a, _ = pred_dist.shape
        probs = pred_dist.view(b, a, 4, self.reg_max).softmax(3)
        dist = probs.matmul(self.proj.to(pred_dist.device, pred_dist.dtype))
        return dist2bbox(dist, points, xywh=False)

    def box_losses(
        self,
        pred_dist: torch.Tensor,
        pred_boxes: torch.Tensor,
        points: torch.Tensor,
        target_boxes: torch.Tensor,
        target_scores: torch.Tensor,
        fg_mask: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Un-normalised CIoU and DFL sums over foreground anchors (boxes in grid units)."""
        weight = target_scores[fg_mask].sum(-1)  # [n]
        ciou = bbox_iou(pred_boxes[fg_mask], target_boxes[fg_mask], ciou=True)
        loss_box = ((1.0 - ciou) * weight).sum()
        ltrb = bbox2dist(points, target_boxes, self.reg_max - 1 - 0.01)[fg_mask]  # [n, 4]
        dfl = distribution_focal_loss(pred_dist[fg_mask].view(-1, self.reg_max), ltrb.view(-1))
        loss_dfl = (dfl.view(-1, 4).mean(-1) * weight).sum()
        return loss_box, loss_dfl


def distribution_focal_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """DFL: cross-entropy towards the two bins around a continuous target (GFL eq. 6).

    Args:
        logits: ``[n, reg_max]`` bin logits.
        target: ``[n]`` distances in ``[0, reg_max − 1)``.

    Returns:
        ``[n]`` losses ``−(w_l·log p_l + w_r·log p_r)`` with ``l = ⌊target⌋``, ``r = l + 1``,
        ``w_l = r − target``, ``w_r = 1 − w_l``.
    """
    left = target.long()
    right = left + 1
    w_left = right - target
    w_right = 1 - w_left
    logp = F.log_softmax(logits, dim=-1)
    lp_left = logp.gather(-1, left.unsqueeze(-1)).squeeze(-1)
    lp_right = logp.gather(-1, right.unsqueeze(-1)).squeeze(-1)
    return -(lp_left * w_left + lp_right * w_right)
