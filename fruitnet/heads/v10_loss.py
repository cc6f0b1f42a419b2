"""YOLOv10's consistent dual assignments: the YOLOv8 loss on both branches of ``v10Detect``.

The one-to-many branch is trained exactly like YOLOv8 (task-aligned assignment, top 10 anchors
per object); the one-to-one branch with the same metric (α 0.5, β 6.0: the paper's "consistent
matching metric") but one anchor per object, which is what lets inference skip NMS. Two ways to
weigh the branches (``e2e`` in the loss settings, ``train.loss`` of a run):

- ``sum`` (default): both losses summed, and so are their items: the paper's recipe and
  Ultralytics' ``E2EDetectLoss`` (the criterion pickled in YOLOv10 checkpoints as
  ``v10DetectLoss``); the one-to-one assigner keeps the top 1.
- ``decay``: Ultralytics 8.4's ``E2ELoss``, which ``yolo train`` uses for every head with a
  one-to-one branch: ``o2m · L_many + (1 − o2m) · L_one`` with ``o2m`` falling linearly from 0.8
  in the first epoch to 0.1 in the last (:meth:`DualAssignmentLoss.set_epoch`), the one-to-one
  assigner's top 7 cut to the best 1 after the claims of several objects are resolved, and the
  one-to-one branch's items reported.

Reference: Wang et al., "YOLOv10: Real-Time End-to-End Object Detection", NeurIPS 2024, §3.1;
Ultralytics 8.4.190 ``ultralytics/utils/loss.py`` ``E2EDetectLoss`` and ``E2ELoss``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
import torch.nn as nn

from fruitnet.heads.detect_loss import V8_DEFAULTS, DetectionLoss

#: Positives per object of the one-to-one branch (``sum``).
ONE2ONE_TOPK = 1
#: ``decay`` settings: weight of the one-to-many loss in the first and the last epoch, and the
#: one-to-one assigner's two cuts (Ultralytics 8.4 ``E2ELoss``).
DECAY_DEFAULTS = {"o2m": 0.8, "final_o2m": 0.1, "one2one_topk": 7, "one2one_topk2": 1}
MODES = ("sum", "decay")


class DualAssignmentLoss(nn.Module):
    """One-to-many plus one-to-one YOLOv8 loss for :class:`fruitnet.heads.v10detect.V10Detect`.

    Call: ``loss, items = loss_fn(raw, targets)`` with ``raw`` the head's train-mode list of
    ``[B, 2·(4·reg_max + nc), H_i, W_i]`` maps (one-to-many channels first, then one-to-one) and
    ``targets`` ``[N, 6]`` (image index, class, cx, cy, w, h; normalised). ``sum``: ``loss`` =
    the sum of both branches' :class:`~fruitnet.heads.detect_loss.DetectionLoss` (each gained,
    times B), ``items`` the sum of their detached gained ``[3]`` (box, cls, dfl) items.
    ``decay``: ``loss = o2m · L_many + o2o · L_one`` (:attr:`weights`), ``items`` the one-to-one
    branch's.

    Args:
        nc: Number of classes.
        reg_max: DFL bins per side.
        strides: Per-level strides of the head.
        hyp: Gains ``box``/``cls``/``dfl``, the one-to-many ``tal_topk`` (10), ``e2e`` (``sum``
            or ``decay``) and, for ``decay``, ``o2m`` (0.8), ``final_o2m`` (0.1),
            ``one2one_topk`` (7) and ``one2one_topk2`` (1); other keys are ignored.
        one2one_topk: Positives per object of the one-to-one branch for ``sum``.

    Raises:
        ValueError: An unknown ``e2e`` or a weight outside ``[0, 1]``.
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
        hyp = dict(hyp or {})
        self.mode = str(hyp.get("e2e", "sum"))
        if self.mode not in MODES:
            raise ValueError(
                f"v10Detect loss: e2e must be one of {', '.join(MODES)}, got {self.mode!r}"
            )
        gains = {k: v for k, v in hyp.items() if k in V8_DEFAULTS and k != "tal_topk2"}
        self.no = nc + 4 * reg_max
        self.one2many = DetectionLoss(nc, reg_max, strides, gains)
        if self.mode == "sum":
            one2one = {**gains, "tal_topk": one2one_topk}
        else:
            decay = {**DECAY_DEFAULTS, **{k: hyp[k] for k in DECAY_DEFAULTS if k in hyp}}
            self.o2m_start, self.o2m_final = float(decay["o2m"]), float(decay["final_o2m"])
            if not (0 <= self.o2m_final <= 1 and 0 <= self.o2m_start <= 1):
                raise ValueError(
                    f"v10Detect loss: o2m {self.o2m_start} and final_o2m {self.o2m_final} must "
                    "lie in [0, 1]"
                )
            one2one = {
                **gains, "tal_topk": int(decay["one2one_topk"]),
                "tal_topk2": int(decay["one2one_topk2"]),
            }  # fmt: skip
        self.one2one = DetectionLoss(nc, reg_max, strides, one2one)
        self.weights = (1.0, 1.0)  # (one-to-many, one-to-one); decay: set_epoch(0) sets 0.8 / 0.2
        self.set_epoch(0, 1)

    @classmethod
    def from_head(cls, head: nn.Module, hyp: Mapping[str, Any] | None = None) -> DualAssignmentLoss:
        """Build from a ``V10Detect`` head whose strides are set."""
        return cls(head.nc, head.reg_max, head.stride.detach().cpu(), hyp)

    def set_epoch(self, epoch: int, epochs: int) -> None:
        """``decay``: the one-to-many weight of epoch ``epoch`` (from 0) of ``epochs``,
        ``o2m_final + (o2m − o2m_final) · max(1 − epoch / (epochs − 1), 0)``; the one-to-one
        weight is ``1 −`` that. ``sum``: nothing changes."""
        if self.mode == "sum":
            return
        frac = max(1.0 - epoch / max(epochs - 1, 1), 0.0)
        o2m = frac * (self.o2m_start - self.o2m_final) + self.o2m_final
        self.weights = (o2m, max(1.0 - o2m, 0.0))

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
        if self.mode == "sum":
            return loss_many + loss_one, items_many + items_one
        w_many, w_one = self.weights
        return loss_many * w_many + loss_one * w_one, items_one
