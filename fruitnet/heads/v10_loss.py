"""YOLOv10's consistent dual assignments: the YOLOv8 loss on both branches of ``v10Detect``.

The one-to-many branch is trained exactly like YOLOv8 (task-aligned assignment, top 10 anchors
per object); the one-to-one branch with the same metric (α 0.5, β 6.0: the paper's "consistent
matching metric") but one anchor per object, which is what lets inference skip NMS. The two
losses are summed and so are their items, as Ultralytics' ``E2EDetectLoss`` (the criterion
pickled in YOLOv10 checkpoints as ``v10DetectLoss``).

Reference: Wang et al., "YOLOv10: Real-Time End-to-End Object Detection", NeurIPS 2024, §3.1;
Ultralytics 8.4.190 ``ultralytics/utils/loss.py`` ``E2EDetectLoss``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
import torch.nn as nn

from fruitnet.heads.detect_loss import V8_DEFAULTS, DetectionLoss

#: Positives per object of the one-to-one branch.
ONE2ONE_TOPK = 1


class DualAssignmentLoss(nn.Module):
    """One-to-many plus one-to-one YOLOv8 loss for :class:`fruitnet.heads.v10detect.V10Detect`.

    Call: ``loss, items = loss_fn(raw, targets)`` with ``raw`` the head's train-mode list of
    ``[B, 2·(4·reg_max + nc), H_i, W_i]`` maps (one-to-many channels first, then one-to-one) and
    ``targets`` ``[N, 6]`` (image index, class, cx, cy, w, h; normalised). ``loss`` = the sum of
    both branches' :class:`~fruitnet.heads.detect_loss.DetectionLoss` (each gained, times B);
    ``items`` = the sum of their detached gained ``[3]`` (box, cls, dfl) items.

    Args:
        nc: Number of classes.
        reg_max: DFL bins per side.
        strides: Per-level strides of the head.
        hyp: Gains ``box``/``cls``/``dfl`` and the one-to-many ``tal_topk`` (10); other keys are
            ignored.
        one2one_topk: Positives per object of the one-to-one branch.
    """

    loss_names = ("box", "cls", "dfl")

    def __init__(
        self,
        nc: int,
        reg_max: int,
        strides: Sequence[float] | torch.Tensor,
        hyp: Mapping[str, Any] | None = None,
        one2one_topk: int = ONE2ONE_TOPK,
    ) -> None:
        super().__init__()
        hyp = {k: v for k, v in (hyp or {}).items() if k in V8_DEFAULTS}
        self.no = nc + 4 * reg_max
        self.one2many = DetectionLoss(nc, reg_max, strides, hyp)
        self.one2one = DetectionLoss(nc, reg_max, strides, {**hyp, "tal_topk": one2one_topk})

    @classmethod
    def from_head(cls, head: nn.Module, hyp: Mapping[str, Any] | None = None) -> DualAssignmentLoss:
        """Build from a ``V10Detect`` head whose strides are set."""
        return cls(head.nc, head.reg_max, head.stride.detach().cpu(), hyp)

    def forward(
        self, raw: list[torch.Tensor], targets: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        if raw[0].shape[1] != 2 * self.no:
            raise ValueError(
                f"DualAssignmentLoss: expected {2 * self.no} channels per level (one-to-many and "
                f"one-to-one outputs of v10Detect in train mode), got {raw[0].shape[1]}"
            )
        one2many = [r[:, : self.no].contiguous() for r in raw]
        one2one = [r[:, self.no :].contiguous() for r in raw]
        loss_many, items_many = self.one2many(one2many, targets)
        loss_one, items_one = self.one2one(one2one, targets)
        return loss_many + loss_one, items_many + items_one
