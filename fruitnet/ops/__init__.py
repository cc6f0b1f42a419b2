"""Tensor operations shared across fruitnet (boxes, anchors)."""

from fruitnet.ops.boxes import (
    bbox2dist,
    bbox_iou,
    box_iou,
    dist2bbox,
    make_anchors,
    xywh2xyxy,
    xyxy2xywh,
)

__all__ = [
    "bbox2dist",
    "bbox_iou",
    "box_iou",
    "dist2bbox",
    "make_anchors",
    "xywh2xyxy",
    "xyxy2xywh",
]
