"""The YOLOX loss: SimOTA assignment, IoU loss on boxes, BCE on objectness and classes, and an
optional L1 loss on the raw box offsets (YOLOX switches it on for its last, mosaic-free epochs).

Reference: Ge et al., "YOLOX: Exceeding YOLO Series in 2021", arXiv:2107.08430 (Megvii
``yolox/models/yolo_head.py`` ``get_losses``, ``losses.py`` ``IOUloss``, version 0.3.0).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
import torch.nn as nn
import torch.nn.functional as F

from fruitnet.heads.detect_loss import pad_targets
from fruitnet.heads.simota import SimOTAAssigner, SimOTAAssignment
from fruitnet.ops.boxes import bbox_iou, make_anchors, xyxy2xywh

#: ``iou`` is YOLOX's ``reg_weight``; ``l1_epochs``: L1 on for the last that many epochs when
#: the trainer reports epochs (:meth:`YOLOXLoss.set_epoch`; YOLOX couples it to closing mosaic,
#: its ``no_aug_epochs`` 15, fruitnet's ``augment.close_mosaic`` default 10).
YOLOX_DEFAULTS = {
    "iou": 5.0, "obj": 1.0, "cls": 1.0, "l1": 1.0, "use_l1": False, "l1_epochs": 10,
    "center_radius": 2.5, "candidate_topk": 10,
}  # fmt: skip


class YOLOXLoss(nn.Module):
    """YOLOX loss for :class:`fruitnet.heads.yolox.YOLOXHead` outputs.

    Positives come from :class:`~fruitnet.heads.simota.SimOTAAssigner` on the detached
    predictions. With ``F = max(number of positives in the batch, 1)``:

    * ``iou`` = ``5 · Σ_pos (1 − IoU²) / F`` (IoU of the decoded box with its GT);
    * ``obj`` = ``Σ_all anchors BCE(obj logit, positive) / F``;
    * ``cls`` = ``Σ_pos BCE(class logits, one-hot · IoU) / F``;
    * ``l1`` = ``Σ_pos |t − t*| / F`` on the raw offsets ``t`` against
      ``t* = (g_xy / s − cell, log(g_wh / s + 1e-8))``, only while :attr:`use_l1` is set
      (0 otherwise).

    Call: ``loss, items = loss_fn(raw_outputs, targets)`` with ``raw_outputs`` the head's
    train-mode list ``[B, 5 + nc, H_i, W_i]`` and ``targets`` ``[N, 6]`` = (image index, class,
    cx, cy, w, h) normalised to the network input, whose size is ``(H_0, W_0) · stride_0``.
    ``items`` = detached ``[4]`` (iou, obj, cls, l1), YOLOX's loss terms; ``loss`` = their sum ·
    B, fruitnet's convention for every head (the default ``lr0`` is tuned for it; YOLOX itself
    back-propagates the plain sum with lr 0.01 per 64 images).

    Args:
        nc: Number of classes.
        strides: Per-level strides of the head.
        hyp: Overrides of ``YOLOX_DEFAULTS`` (gains ``iou``, ``obj``, ``cls``, ``l1``;
            ``use_l1``, ``l1_epochs``, ``center_radius``, ``candidate_topk``); other keys ignored.
    """

    loss_names = ("iou", "obj", "cls", "l1")

    def __init__(
        self,
        nc: int,
        strides: Sequence[float] | torch.Tensor,
        hyp: Mapping[str, Any] | None = None,
    ) -> None:
        super().__init__()
        hyp = {**YOLOX_DEFAULTS, **{k: v for k, v in (hyp or {}).items() if k in YOLOX_DEFAULTS}}
        strides = torch.as_tensor(strides, dtype=torch.float32).flatten()
        if not bool((strides > 0).all()):
            raise ValueError("YOLOXLoss: head strides are not set; build the loss after them")
        self.nc = int(nc)
        self.no = self.nc + 5
        self.register_buffer("stride", strides.clone(), persistent=False)
        self.gains = tuple(float(hyp[k]) for k in ("iou", "obj", "cls", "l1"))
        self.use_l1 = bool(hyp["use_l1"])
        self.l1_epochs = int(hyp["l1_epochs"])
        self.assigner = SimOTAAssigner(float(hyp["center_radius"]), int(hyp["candidate_topk"]))

    @classmethod
    def from_head(cls, head: nn.Module, hyp: Mapping[str, Any] | None = None) -> YOLOXLoss:
        """Build from a :class:`YOLOXHead` whose strides are set."""
        return cls(head.nc, head.stride.detach().cpu(), hyp)

    def set_epoch(self, epoch: int, epochs: int) -> None:
        """Switch the L1 term on for the last ``l1_epochs`` epochs (``epoch`` counts from 0).

        Only switches on: ``use_l1=True`` in the hyper-parameters keeps it on from the start.
        """
        if self.l1_epochs > 0 and epoch >= epochs - self.l1_epochs:
            self.use_l1 = True

    def forward(
        self, raw: list[torch.Tensor], targets: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        items = self.terms(raw, targets)[1]
        return items.sum() * raw[0].shape[0], items.detach()

    def terms(
        self, raw: list[torch.Tensor], targets: torch.Tensor
    ) -> tuple[SimOTAAssignment, torch.Tensor]:
        """The assignment and the gained ``[4]`` (iou, obj, cls, l1) items (not detached)."""
        b = raw[0].shape[0]
        pred = torch.cat([r.flatten(2) for r in raw], 2).permute(0, 2, 1)  # [B, A, 5 + nc]
        stride = self.stride.to(pred.device, pred.dtype)
        cells, stride_a = make_anchors(raw, stride, 0.0)  # [A, 2], [A, 1]
        offsets, obj, cls = pred[..., :4], pred[..., 4], pred[..., 5:]
        xy, wh = (offsets[..., :2] + cells) * stride_a, offsets[..., 2:].exp() * stride_a
        boxes = torch.cat((xy, wh), 2)  # decoded, xywh pixels
        imgsz = torch.tensor(raw[0].shape[2:], device=pred.device, dtype=pred.dtype) * stride[0]
        labels, gt_xyxy, valid = pad_targets(
            targets.to(pred.device, pred.dtype), b, imgsz[[1, 0, 1, 0]]
        )
        gt_boxes = xyxy2xywh(gt_xyxy)
        gt_labels = labels.squeeze(-1).long()
        assigned = self.assigner(
            boxes.detach(), cls.detach(), obj.detach(), (cells + 0.5) * stride_a,
            stride_a.squeeze(1), gt_boxes, gt_labels, valid.squeeze(-1),
        )  # fmt: skip

        fg = assigned.fg_mask
        n_fg = max(int(fg.sum()), 1)
        image = torch.arange(b, device=pred.device).unsqueeze(1).expand_as(fg)[fg]
        matched = assigned.gt_index[fg]
        target_boxes = gt_boxes[image, matched]  # [n, 4]
        iou = bbox_iou(boxes[fg], target_boxes, xywh=True, eps=1e-16)
        loss_iou = (1.0 - iou.square()).sum()
        loss_obj = F.binary_cross_entropy_with_logits(obj, fg.to(obj.dtype), reduction="sum")
        cls_target = F.one_hot(gt_labels[image, matched], self.nc).to(cls.dtype)
        cls_target = cls_target * assigned.ious[fg].unsqueeze(1)
        loss_cls = F.binary_cross_entropy_with_logits(cls[fg], cls_target, reduction="sum")
        if self.use_l1:
            s = stride_a.expand(b, -1, -1)[fg]  # [n, 1]
            l1_target = torch.cat(
                (target_boxes[:, :2] / s - cells.expand(b, -1, -1)[fg],
                 torch.log(target_boxes[:, 2:] / s + 1e-8)), 1,
            )  # fmt: skip
            loss_l1 = (offsets[fg] - l1_target).abs().sum()
        else:
            loss_l1 = loss_iou.new_zeros(())
        items = torch.stack((loss_iou, loss_obj, loss_cls, loss_l1)) / n_fg
        items = items * torch.tensor(self.gains, device=items.device, dtype=items.dtype)
        return assigned, items
