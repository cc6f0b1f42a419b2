"""Box operations shared by heads, losses, evaluators and post-processors.

Conventions: ``xyxy`` is (x1, y1, x2, y2); ``xywh`` is (centre x, centre y, width, height), the
YOLO label convention (torchvision calls it ``cxcywh``). Every function works on any number of
leading dimensions and broadcasts like the PyTorch element-wise operators.

``bbox_iou`` reproduces the Ultralytics (YOLOv5/YOLOv8) IoU/CIoU numerics exactly, including where
``eps`` enters, because the v5/v8 loss values are checked against them. ``torchvision.ops`` gives
the same conversions (used here) and a pairwise IoU (re-exported as :func:`box_iou`), but its
``complete_box_iou_loss`` places ``eps`` differently (no height guard, ``eps`` outside the union),
so it differs from the YOLO losses in the last digits and is not used for them.

References:
    CIoU: Zheng et al., "Distance-IoU Loss", AAAI 2020. Anchor points / distance encoding:
    YOLOv8 (Jocher et al. 2023, Ultralytics) and GFL (Li et al., NeurIPS 2020).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torchvision.ops import box_convert
from torchvision.ops import box_iou as _tv_box_iou

__all__ = [
    "bbox2dist",
    "bbox_iou",
    "box_iou",
    "dist2bbox",
    "make_anchors",
    "xywh2xyxy",
    "xyxy2xywh",
]


def xywh2xyxy(boxes: torch.Tensor) -> torch.Tensor:
    """(cx, cy, w, h) → (x1, y1, x2, y2), shape ``[..., 4]`` → ``[..., 4]``."""
    return box_convert(boxes, "cxcywh", "xyxy")


def xyxy2xywh(boxes: torch.Tensor) -> torch.Tensor:
    """(x1, y1, x2, y2) → (cx, cy, w, h), shape ``[..., 4]`` → ``[..., 4]``."""
    return box_convert(boxes, "xyxy", "cxcywh")


def box_iou(boxes1: torch.Tensor, boxes2: torch.Tensor) -> torch.Tensor:
    """Pairwise IoU of xyxy boxes (``torchvision.ops.box_iou``): ``[N, 4], [M, 4]`` → ``[N, M]``."""
    return _tv_box_iou(boxes1, boxes2)


def bbox_iou(
    box1: torch.Tensor,
    box2: torch.Tensor,
    xywh: bool = False,
    ciou: bool = False,
    eps: float = 1e-7,
) -> torch.Tensor:
    """Element-wise IoU or Complete-IoU of two broadcastable box tensors.

    The numerics follow the YOLOv5/YOLOv8 losses: for xyxy input the heights get ``+eps`` (the
    xywh input is used as given), the union gets ``+eps``, the enclosing diagonal gets ``+eps`` and
    the CIoU trade-off ``alpha = v / (1 - IoU + v + eps)`` is treated as a constant (no gradient).

    Args:
        box1: Boxes ``[..., 4]``.
        box2: Boxes ``[..., 4]``, broadcastable against ``box1``.
        xywh: Whether the boxes are (cx, cy, w, h); otherwise (x1, y1, x2, y2).
        ciou: Return CIoU = IoU − ρ²/c² − α·v instead of IoU.
        eps: Numerical guard.

    Returns:
        IoU (or CIoU) of shape ``broadcast(box1, box2).shape[:-1]``.
    """
    if xywh:
        (cx1, cy1, w1, h1), (cx2, cy2, w2, h2) = box1.unbind(-1), box2.unbind(-1)
        ax1, ax2, ay1, ay2 = cx1 - w1 / 2, cx1 + w1 / 2, cy1 - h1 / 2, cy1 + h1 / 2
        bx1, bx2, by1, by2 = cx2 - w2 / 2, cx2 + w2 / 2, cy2 - h2 / 2, cy2 + h2 / 2
    else:
        (ax1, ay1, ax2, ay2), (bx1, by1, bx2, by2) = box1.unbind(-1), box2.unbind(-1)
        w1, h1 = ax2 - ax1, ay2 - ay1 + eps
        w2, h2 = bx2 - bx1, by2 - by1 + eps

    inter_w = (torch.minimum(ax2, bx2) - torch.maximum(ax1, bx1)).clamp(min=0)
    inter_h = (torch.minimum(ay2, by2) - torch.maximum(ay1, by1)).clamp(min=0)
    inter = inter_w * inter_h
    union = w1 * h1 + w2 * h2 - inter + eps
    iou = inter / union
    if not ciou:
        return iou

    enclose_w = torch.maximum(ax2, bx2) - torch.minimum(ax1, bx1)
    enclose_h = torch.maximum(ay2, by2) - torch.minimum(ay1, by1)
    diag2 = enclose_w.pow(2) + enclose_h.pow(2) + eps
    # Squared centre distance, written on doubled centres (x1 + x2) to avoid four divisions.
    centre2 = ((bx1 + bx2 - ax1 - ax2).pow(2) + (by1 + by2 - ay1 - ay2).pow(2)) / 4
    v = (4 / math.pi**2) * (torch.atan(w2 / h2) - torch.atan(w1 / h1)).pow(2)
    with torch.no_grad():
        alpha = v / (1 - iou + v + eps)
    return iou - (centre2 / diag2 + v * alpha)


def make_anchors(
    feats: Sequence[torch.Tensor],
    strides: Sequence[float] | torch.Tensor,
    offset: float = 0.5,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Anchor points (cell centres, in grid units of their level) for a list of feature maps.

    Only the shapes of ``feats`` are read (``H, W = f.shape[2], f.shape[3]``); the grids are built
    with ``torch.arange`` on those sizes, so a traced/ONNX graph keeps dynamic H and W.

    Args:
        feats: Per-level tensors ``[B, C, H_i, W_i]`` (any trailing dims after W are ignored).
        strides: One stride per level.
        offset: Added to the integer cell index (0.5 = cell centre).

    Returns:
        ``(points, stride_tensor)`` of shapes ``[A, 2]`` (x, y) and ``[A, 1]``,
        ``A = Σ H_i·W_i``, levels concatenated in order, row-major within a level.
    """
    ref = feats[0]
    if isinstance(strides, torch.Tensor):
        strides = strides.to(ref.device, ref.dtype)
    else:
        strides = torch.tensor(strides, dtype=ref.dtype, device=ref.device)
    points, stride_list = [], []
    for i, feat in enumerate(feats):
        h, w = feat.shape[2], feat.shape[3]
        xs = torch.arange(w, dtype=ref.dtype, device=ref.device) + offset
        ys = torch.arange(h, dtype=ref.dtype, device=ref.device) + offset
        grid_y, grid_x = torch.meshgrid(ys, xs, indexing="ij")
        level_points = torch.stack((grid_x, grid_y), -1).reshape(-1, 2)
        points.append(level_points)
        stride_list.append(torch.ones_like(level_points[:, :1]) * strides[i])
    return torch.cat(points), torch.cat(stride_list)


def dist2bbox(
    distance: torch.Tensor, anchor_points: torch.Tensor, xywh: bool = True, dim: int = -1
) -> torch.Tensor:
    """Decode (left, top, right, bottom) distances from anchor points into boxes.

    Args:
        distance: Distances with size 4 along ``dim``.
        anchor_points: Points (x, y) with size 2 along ``dim``, broadcastable against ``distance``.
        xywh: Return (cx, cy, w, h) if True, else (x1, y1, x2, y2).
        dim: The coordinate dimension.

    Returns:
        Boxes with size 4 along ``dim``.
    """
    lt, rb = distance.chunk(2, dim)
    top_left = anchor_points - lt
    bottom_right = anchor_points + rb
    if xywh:
        return torch.cat(((top_left + bottom_right) / 2, bottom_right - top_left), dim)
    return torch.cat((top_left, bottom_right), dim)


def bbox2dist(
    anchor_points: torch.Tensor, bbox: torch.Tensor, max_dist: float | None = None
) -> torch.Tensor:
    """Encode xyxy boxes as (left, top, right, bottom) distances from anchor points.

    Args:
        anchor_points: Points ``[..., 2]``.
        bbox: xyxy boxes ``[..., 4]``, broadcastable against the points.
        max_dist: If given, distances are clamped to ``[0, max_dist]`` (the DFL target range is
            ``reg_max - 1 - 0.01``).

    Returns:
        Distances ``[..., 4]``.
    """
    top_left, bottom_right = bbox.chunk(2, -1)
    dist = torch.cat((anchor_points - top_left, bottom_right - anchor_points), -1)
    if max_dist is not None:
        dist = dist.clamp(0, max_dist)
    return dist


#: Side of the amodal search window, in units of the visible box's longer side.
AMODAL_WINDOW = 2.0


def amodal_region(boxes: torch.Tensor, window: float = AMODAL_WINDOW) -> torch.Tensor:
    """Where an occluded fruit's full extent may lie, given its visible ``xyxy`` box.

    The square of side ``window · max(w, h)`` centred on the box, joined with the box: a fruit
    whose visible part is a sliver still lies inside (its centre is at most one diameter away).
    The amodal mask loss and the amodal mask assembly crop to this same window, so the network
    is trained on exactly the pixels inference reads.

    Args:
        boxes: ``[..., 4]`` xyxy boxes.
        window: The square's side over the box's longer side.

    Returns:
        ``[..., 4]`` xyxy windows (not clipped to any image).
    """
    x1, y1, x2, y2 = boxes.unbind(-1)
    cx, cy = (x1 + x2) / 2, (y1 + y2) / 2
    half = window * torch.maximum(x2 - x1, y2 - y1) / 2
    return torch.stack(
        (
            torch.minimum(x1, cx - half),
            torch.minimum(y1, cy - half),
            torch.maximum(x2, cx + half),
            torch.maximum(y2, cy + half),
        ),
        -1,
    )
