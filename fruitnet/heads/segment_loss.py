"""The YOLOv8 instance-segmentation loss: the detection loss plus a prototype-mask BCE term.

References: YOLACT (Bolya et al., ICCV 2019) for masks assembled from coefficients and
prototypes, cropped to the box; YOLOv8-seg (Jocher et al. 2023, Ultralytics
``ultralytics/utils/loss.py`` ``v8SegmentationLoss``), whose numbers this reproduces; the amodal
term follows ORCNN (Follmann et al., WACV 2019).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
import torch.nn.functional as F

from fruitnet.heads.assigner import Assignment
from fruitnet.heads.detect_loss import DetectionLoss
from fruitnet.ops.boxes import amodal_region, xywh2xyxy


def _resize_matrix(lo: int, hi: int, n_in: int, n_out: int, like: torch.Tensor):
    """Rows ``lo:hi`` of the ``[n_out, n_in]`` matrix of a bilinear resize (``align_corners=False``,
    as ``F.interpolate``: source ``(dst + 0.5) · n_in / n_out - 0.5``, clamped at 0), restricted
    to the input span ``a:b`` they touch: ``(A [hi - lo, b - a], a, b)``."""
    src = (torch.arange(lo, hi, dtype=torch.float64) + 0.5) * (n_in / n_out) - 0.5
    src = src.clamp(min=0)
    i0 = src.floor().long()
    i1 = (i0 + 1).clamp(max=n_in - 1)
    lam = (src - i0).to(like.dtype)
    a, b = int(i0[0]), int(i1[-1]) + 1
    mat = torch.zeros(hi - lo, b - a, dtype=like.dtype)
    rows = torch.arange(hi - lo)
    mat.index_put_((rows, i0 - a), 1 - lam, accumulate=True)
    mat.index_put_((rows, i1 - a), lam, accumulate=True)
    return mat.to(like.device), a, b


def box_logits(
    coeffs: torch.Tensor, protos: torch.Tensor, window: tuple[int, int, int, int],
    size: tuple[int, int],
) -> torch.Tensor:  # fmt: skip
    """``[n, r1 - r0, c1 - c0]`` mask logits of ``window = (c0, r0, c1, r1)`` on a ``size = (h, w)``
    grid: ``coeffs [n, nm] @ protos [nm, hp, wp]``, the prototypes bilinearly resized to ``size``
    first when it differs from theirs (as Ultralytics does for ``mask_ratio`` below the stride).
    The resize is linear, so it is applied to the window's logits alone, through the rows of the
    resize matrices that reach it: equal to resizing the whole prototype map and cropping, at
    the cost of the window."""
    nm, hp, wp = protos.shape
    c0, r0, c1, r1 = window
    if (hp, wp) == tuple(size):
        return (coeffs @ protos[:, r0:r1, c0:c1].reshape(nm, -1)).reshape(-1, r1 - r0, c1 - c0)
    ay, ya, yb = _resize_matrix(r0, r1, hp, size[0], protos)
    ax, xa, xb = _resize_matrix(c0, c1, wp, size[1], protos)
    small = (coeffs @ protos[:, ya:yb, xa:xb].reshape(nm, -1)).reshape(-1, yb - ya, xb - xa)
    return ay @ small @ ax.T


def mask_bce(
    masks: torch.Tensor, index: torch.Tensor, coeffs: torch.Tensor, protos: torch.Tensor,
    boxes: torch.Tensor, area: torch.Tensor, value: torch.Tensor | None = None,
) -> torch.Tensor:  # fmt: skip
    """Σ over instances of the box-cropped mean BCE, each divided by its box's area fraction.

    Ultralytics computes the BCE over the whole (resized) prototype map and zeroes it outside
    the box (pixel ``(r, c)`` counts when ``x1 <= c < x2`` and ``y1 <= r < y2``); only the pixels
    inside count, so here the logits (:func:`box_logits`), the targets and the BCE are computed
    on the box's pixels alone, once per distinct box (the positive anchors of one GT share it):
    the same sum, a fraction of the work, forward and backward.

    Args:
        masks: ``[m, h, w]`` target masks (0/1) at the loss resolution, or with ``value`` index
            maps (``j + 1`` = target ``j``).
        index: ``[n]`` row of ``masks`` for each positive anchor.
        coeffs: ``[n, nm]`` coefficients of the positive anchors.
        protos: ``[nm, hp, wp]`` prototypes of their image.
        boxes: ``[n, 4]`` xyxy crop boxes in mask pixels.
        area: ``[n]`` box area / image area.
        value: ``[n]`` index-map value of each anchor's target (``overlap_mask``), else None.
    """
    h, w = masks.shape[-2:]
    total = coeffs.sum() * 0
    unique, inverse = torch.unique(boxes.detach(), dim=0, return_inverse=True)
    limit = torch.tensor([w, h, w, h], device=boxes.device, dtype=boxes.dtype)
    bounds = torch.minimum(torch.ceil(unique).clamp(min=0), limit).long().tolist()
    for k, (c0, r0, c1, r1) in enumerate(bounds):
        if c1 <= c0 or r1 <= r0:
            continue
        sel = inverse == k
        logits = box_logits(coeffs[sel], protos, (c0, r0, c1, r1), (h, w))
        target = masks[index[sel], r0:r1, c0:c1]
        if value is not None:
            target = target == value[sel].view(-1, 1, 1).to(target.dtype)
        target = target.to(logits.dtype)
        bce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
        total = total + (bce.flatten(1).sum(1) / (h * w) / area[sel]).sum()
    return total


class SegmentationLoss(DetectionLoss):
    """YOLOv8-seg loss for :class:`fruitnet.heads.segment.Segment` outputs.

    Detection terms (box, cls, dfl) exactly as :class:`DetectionLoss`. Mask term, per positive
    anchor: logits = coefficients @ prototypes, BCE-with-logits against the mask of its assigned
    GT, cropped to that GT's box (scaled to mask pixels), averaged over the image and divided by
    the box's area fraction (so: the mean over the box); summed over positives, divided by their
    number and multiplied by the box gain. When the GT masks are not at prototype resolution, the
    prototypes are resized (bilinear) to the masks, as Ultralytics does. Amodal term (heads with
    ``mask_count == 2``): the same BCE of the amodal coefficients against ``amodal_masks``, each
    cropped to the :func:`~fruitnet.ops.boxes.amodal_region` of its visible target box (the
    window the mask assembly crops amodal masks to: the fruit's hidden part lies beyond the
    visible box) and divided by that window's area fraction, same gain.

    Call: ``loss, items = loss_fn((raw, coeffs, protos), targets, masks=..., amodal_masks=...)``
    with the head's train-mode outputs, ``targets [N, 6]`` (image index, class, cx, cy, w, h
    normalised), and:

    * ``overlap_mask=False`` (default): ``masks [N, Hm, Wm]`` (uint8/bool/float), one per target
      row;
    * ``overlap_mask=True``: ``masks [B, Hm, Wm]`` index maps, value ``j + 1`` = the ``j``-th
      target of that image (in target order), 0 background.

    ``amodal_masks`` are always one per target row ``[N, Hm, Wm]`` (amodal masks overlap); None
    gives a zero amodal term. ``loss`` = (gained sum) · B; ``items`` = detached gained
    ``(box, seg, cls, dfl[, amodal])``.

    Args:
        nc: Number of classes.
        reg_max: DFL bins per side.
        strides: Per-level strides of the head.
        nm: Number of prototypes.
        hyp: Overrides of ``box``, ``cls``, ``dfl``, ``tal_topk`` and ``overlap_mask``.
        amodal: Whether the coefficients hold an amodal set after the visible one.
        min_box_side: See :class:`DetectionLoss`.
    """

    loss_names = ("box", "seg", "cls", "dfl")

    def __init__(
        self,
        nc: int,
        reg_max: int,
        strides: Sequence[float] | torch.Tensor,
        nm: int = 32,
        hyp: Mapping[str, Any] | None = None,
        amodal: bool = False,
        min_box_side: float | None | str = "auto",
    ) -> None:
        super().__init__(nc, reg_max, strides, hyp, min_box_side)
        self.nm, self.amodal = int(nm), bool(amodal)
        self.overlap = bool((hyp or {}).get("overlap_mask", False))
        if self.amodal:
            self.loss_names = (*SegmentationLoss.loss_names, "amodal")

    @classmethod
    def from_head(cls, head: Any, hyp: Mapping[str, Any] | None = None) -> SegmentationLoss:
        """Build from a :class:`~fruitnet.heads.segment.Segment` head whose strides are set."""
        return cls(
            head.nc, head.reg_max, head.stride.detach().cpu(), head.nm, hyp, head.mask_count == 2
        )

    def forward(
        self,
        outputs: tuple[list[torch.Tensor], torch.Tensor, torch.Tensor],
        targets: torch.Tensor,
        masks: torch.Tensor | None = None,
        amodal_masks: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        raw, coeffs, protos = outputs
        b = raw[0].shape[0]
        targets = targets.to(protos.device, protos.dtype)
        assigned, det_items, imgsz = self.terms(raw, targets)
        coeffs = coeffs.permute(0, 2, 1)  # [B, A, K]
        visible = coeffs[..., : self.nm]
        zero = protos.sum() * 0 + coeffs.sum() * 0  # keeps every output in the graph
        n_fg = assigned.fg_mask.sum()
        box_gain = self.gains[0]
        image = targets[:, 0].long()
        if n_fg > 0:
            masks = self._check_masks(masks, "masks", targets, b, self.overlap)
            seg = self._mask_term(
                assigned, visible, protos, masks, image, imgsz, crop=None, n_fg=n_fg, zero=zero
            )
        else:
            seg = zero
        parts = [det_items[0], seg * box_gain, det_items[1], det_items[2]]
        if self.amodal:
            amodal = zero
            if n_fg > 0 and amodal_masks is not None:
                amodal_masks = self._check_masks(amodal_masks, "amodal_masks", targets, b, False)
                amodal = self._mask_term(
                    assigned, coeffs[..., self.nm : 2 * self.nm], protos, amodal_masks, image,
                    imgsz, crop=targets[:, 2:6], n_fg=n_fg, zero=zero,
                )  # fmt: skip
            parts.append(amodal * box_gain)
        items = torch.stack(parts)
        return items.sum() * b, items.detach()

    def _mask_term(
        self,
        assigned: Assignment,
        coeffs: torch.Tensor,
        protos: torch.Tensor,
        masks: torch.Tensor,
        image: torch.Tensor,
        imgsz: torch.Tensor,
        crop: torch.Tensor | None,
        n_fg: torch.Tensor,
        zero: torch.Tensor,
    ) -> torch.Tensor:
        """The un-gained mask BCE: crop to the assigned GT box (``crop`` None) or, for amodal
        masks, to the :func:`~fruitnet.ops.boxes.amodal_region` of each visible target box
        (``crop`` = the ``[N, 4]`` normalised xywh target boxes), as the mask assembly crops."""
        masks = masks.to(protos.device)
        mh, mw = masks.shape[-2:]
        mask_scale = torch.tensor([mw, mh, mw, mh], device=protos.device, dtype=protos.dtype)
        if crop is None:
            norm = assigned.boxes / imgsz[[1, 0, 1, 0]]  # [B, A, 4] xyxy, 0..1
            area = (norm[..., 2] - norm[..., 0]) * (norm[..., 3] - norm[..., 1])
            boxes = norm * mask_scale
        else:  # amodal: the window around the visible GT box that inference crops to
            limit = torch.tensor([0, 0, mw, mh], device=protos.device, dtype=protos.dtype)
            window = amodal_region(xywh2xyxy(crop) * mask_scale)
            inst_boxes = torch.maximum(
                torch.minimum(window, limit[[2, 3, 2, 3]]), limit[:2].repeat(2)
            )
            x1, y1, x2, y2 = inst_boxes.unbind(1)
            inst_area = ((x2 - x1) * (y2 - y1) / (mh * mw)).clamp(min=1e-9)
        total = zero
        for i in range(protos.shape[0]):
            fg = assigned.fg_mask[i]
            if not bool(fg.any()):
                continue
            gt_index = assigned.gt_index[i][fg]
            rows = torch.nonzero(image == i).squeeze(1)[gt_index]
            if crop is None:
                fg_boxes, fg_area = boxes[i][fg], area[i][fg]
            else:
                fg_boxes, fg_area = inst_boxes[rows], inst_area[rows]
            if self.overlap and crop is None:  # image i's index map, value j + 1 = target j
                index, value = torch.full_like(gt_index, i), gt_index + 1
            else:
                index, value = rows, None
            total = total + mask_bce(
                masks, index, coeffs[i][fg], protos[i], fg_boxes, fg_area, value
            )
        return total / n_fg

    @staticmethod
    def _check_masks(
        masks: torch.Tensor | None, what: str, targets: torch.Tensor, b: int, overlap: bool
    ) -> torch.Tensor:
        """Masks of the layout the loss expects, or a ValueError that says which one."""
        want, layout = (b, "one index map per image") if overlap else (
            targets.shape[0], "one mask per target row")  # fmt: skip
        if masks is None:
            raise ValueError(f"SegmentationLoss: {what} are required ({layout}) for targets")
        if masks.ndim != 3 or masks.shape[0] != want:
            raise ValueError(
                f"SegmentationLoss: {what} must be [{want}, H, W] ({layout}), got "
                f"{list(masks.shape)}"
            )
        return masks
