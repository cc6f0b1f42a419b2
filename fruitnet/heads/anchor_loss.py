"""The YOLOv5 loss for the anchor-based head: shape-matched anchors, CIoU, IoU objectness.

Reference: YOLOv5 (Jocher 2020, Ultralytics, v7.0 ``utils/loss.py`` ``ComputeLoss`` and the gain
scaling of ``train.py``); summarised in ``docs/reference.md``, "Losses".
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import torch
import torch.nn as nn
import torch.nn.functional as F

from fruitnet.ops.boxes import bbox_iou

V5_DEFAULTS = {"box": 0.05, "obj": 1.0, "cls": 0.5, "anchor_t": 4.0, "imgsz": 640}

# Own cell, then the neighbour to the left, above, right, below (grid units). Subtracting the
# offset from the GT centre and truncating lands in that neighbour.
NEIGHBOUR_OFFSETS = ((0.0, 0.0), (0.5, 0.0), (0.0, 0.5), (-0.5, 0.0), (0.0, -0.5))


class LevelTargets(NamedTuple):
    """Matches of one pyramid level; ``n`` (GT, anchor, cell) triples."""

    image: torch.Tensor  # [n] image index
    anchor: torch.Tensor  # [n] anchor index within the level
    gj: torch.Tensor  # [n] cell row
    gi: torch.Tensor  # [n] cell column
    box: torch.Tensor  # [n, 4] GT (x, y) relative to the cell corner, (w, h); grid units
    anchor_wh: torch.Tensor  # [n, 2] matched anchor size, grid units
    cls: torch.Tensor  # [n] class index


class AnchorLoss(nn.Module):
    """YOLOv5 loss for :class:`fruitnet.heads.anchors.AnchorDetect` outputs.

    Matching: a GT matches an anchor if ``max(r, 1/r) < anchor_t`` for both ``r = gt_wh /
    anchor_wh`` (all levels, all anchors); each match is also assigned to the two neighbouring
    cells nearest to the GT centre (x: left if frac(x) < 0.5, right if frac(x) > 0.5; same in y;
    never off the grid). Box loss: mean (1 − CIoU) per level; objectness BCE against the detached
    CIoU clamped at 0 (zero elsewhere), weighted per level by ``balance`` = [4.0, 1.0, 0.4];
    class BCE on one-hot targets only if ``nc > 1``. Gains (YOLOv5 train.py scaling):
    box ``0.05·3/nl``, obj ``1.0·(imgsz/640)²·3/nl``, cls ``0.5·nc/80·3/nl``.

    Call: ``loss, items = loss_fn(raw_outputs, targets)``; ``raw_outputs`` = the head's train
    list ``[B, na, H_i, W_i, nc + 5]``, ``targets`` ``[N, 6]`` = (image index, class, cx, cy, w, h)
    normalised to the network input. ``loss`` = (box + obj + cls) · B; ``items`` = detached
    ``[3]`` (box, obj, cls) not multiplied by B.

    Args:
        nc: Number of classes.
        anchors: ``[nl, na, 2]`` anchor sizes in grid units of each level.
        hyp: Overrides of the base gains ``box``, ``obj``, ``cls``, of ``anchor_t`` and of the
            training image size ``imgsz`` (used by the obj gain only); other keys are ignored.
    """

    loss_names = ("box", "obj", "cls")

    def __init__(
        self, nc: int, anchors: torch.Tensor, hyp: Mapping[str, Any] | None = None
    ) -> None:
        super().__init__()
        hyp = {**V5_DEFAULTS, **{k: v for k, v in (hyp or {}).items() if k in V5_DEFAULTS}}
        self.nc = nc
        self.nl, self.na = anchors.shape[:2]
        self.register_buffer("anchors", anchors.detach().float().clone(), persistent=False)
        off = torch.tensor(NEIGHBOUR_OFFSETS, dtype=torch.float32)
        self.register_buffer("offsets", off, persistent=False)
        self.anchor_t = float(hyp["anchor_t"])
        self.balance: Sequence[float] = (
            (4.0, 1.0, 0.4) if self.nl == 3 else (4.0, 1.0, 0.25, 0.06, 0.02)[: self.nl]
        )
        level_scale = 3 / self.nl
        self.gains = (
            float(hyp["box"]) * level_scale,
            float(hyp["obj"]) * (float(hyp["imgsz"]) / 640) ** 2 * level_scale,
            float(hyp["cls"]) * nc / 80 * level_scale,
        )

    @classmethod
    def from_head(cls, head: nn.Module, hyp: Mapping[str, Any] | None = None) -> AnchorLoss:
        """Build from an :class:`AnchorDetect` head whose strides are set."""
        if not bool((head.stride > 0).all()):
            raise ValueError("AnchorLoss: head strides are not set; build the loss after them")
        return cls(head.nc, head.anchors.detach().cpu(), hyp)

    def forward(
        self, raw: list[torch.Tensor], targets: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        p0 = raw[0]
        zero = p0.new_zeros(())
        loss_box, loss_obj, loss_cls = zero, zero, zero
        for i, (p, t) in enumerate(zip(raw, self.build_targets(raw, targets))):
            tobj = torch.zeros(p.shape[:4], dtype=p.dtype, device=p.device)
            n = t.image.shape[0]
            if n:
                pred = p[t.image, t.anchor, t.gj, t.gi]  # [n, nc + 5]
                pxy = pred[:, :2].sigmoid() * 2 - 0.5
                pwh = (pred[:, 2:4].sigmoid() * 2) ** 2 * t.anchor_wh
                ciou = bbox_iou(torch.cat((pxy, pwh), 1), t.box, xywh=True, ciou=True)
                loss_box = loss_box + (1.0 - ciou).mean()
                tobj[t.image, t.anchor, t.gj, t.gi] = ciou.detach().clamp(min=0).to(p.dtype)
                if self.nc > 1:
                    onehot = torch.zeros_like(pred[:, 5:])
                    onehot[torch.arange(n, device=p.device), t.cls] = 1.0
                    loss_cls = loss_cls + F.binary_cross_entropy_with_logits(pred[:, 5:], onehot)
            obj = F.binary_cross_entropy_with_logits(p[..., 4], tobj)
            loss_obj = loss_obj + obj * self.balance[i]
        items = torch.stack((loss_box, loss_obj, loss_cls))
        items = items * torch.tensor(self.gains, device=items.device, dtype=items.dtype)
        return items.sum() * p0.shape[0], items.detach()

    def build_targets(self, raw: list[torch.Tensor], targets: torch.Tensor) -> list[LevelTargets]:
        """Match targets to anchors and cells on every level (vectorised over targets/anchors).

        Args:
            raw: Train-mode head outputs ``[B, na, H_i, W_i, no]`` (only shapes are read).
            targets: ``[N, 6]`` (image, class, cx, cy, w, h), normalised.

        Returns:
            One :class:`LevelTargets` per level.
        """
        device = raw[0].device
        targets = targets.to(device, torch.float32)
        nt, na = targets.shape[0], self.na
        anchor_idx = torch.arange(na, device=device, dtype=torch.float32)
        # [na, nt, 7]: every target paired with every anchor index of a level.
        pairs = torch.cat(
            (targets.unsqueeze(0).expand(na, nt, 6), anchor_idx.view(na, 1, 1).expand(na, nt, 1)),
            2,
        )
        out = []
        for i, p in enumerate(raw):
            h, w = p.shape[2], p.shape[3]
            anchors = self.anchors[i].to(device)
            gain = torch.tensor([1, 1, w, h, w, h, 1], device=device, dtype=torch.float32)
            t = pairs * gain  # boxes in grid units
            ratio = t[..., 4:6] / anchors[:, None]  # [na, nt, 2]
            t = t[torch.max(ratio, 1 / ratio).amax(2) < self.anchor_t]  # [n, 7]
            gxy = t[:, 2:4]
            gxy_far = gain[[2, 3]] - gxy  # distance to the right / bottom edge
            near_low = (gxy % 1 < 0.5) & (gxy > 1)  # left / upper neighbour exists and is nearer
            near_high = (gxy_far % 1 < 0.5) & (gxy_far > 1)  # right / lower neighbour
            keep = torch.cat((torch.ones_like(near_low[:, :1]), near_low, near_high), 1).T  # [5, n]
            t = t.unsqueeze(0).expand(5, -1, -1)[keep]
            offsets = self.offsets.to(device)[:, None].expand(-1, keep.shape[1], -1)[keep]
            gxy, gwh = t[:, 2:4], t[:, 4:6]
            cell = (gxy - offsets).long()
            anchor = t[:, 6].long()
            out.append(
                LevelTargets(
                    image=t[:, 0].long(),
                    anchor=anchor,
                    gj=cell[:, 1].clamp(0, h - 1),
                    gi=cell[:, 0].clamp(0, w - 1),
                    box=torch.cat((gxy - cell, gwh), 1),
                    anchor_wh=anchors[anchor],
                    cls=t[:, 1].long(),
                )
            )
        return out
