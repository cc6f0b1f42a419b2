"""Tensor operations shared across fruitnet (boxes, anchors, instance masks)."""

from fruitnet.ops.boxes import (
    bbox2dist,
    bbox_iou,
    box_iou,
    dist2bbox,
    make_anchors,
    xywh2xyxy,
    xyxy2xywh,
)
from fruitnet.ops.masks import crop_mask, masks_to_rle, process_masks, rle_to_masks

__all__ = [
    "bbox2dist",
    "bbox_iou",
    "box_iou",
    "crop_mask",
    "dist2bbox",
    "make_anchors",
    "masks_to_rle",
    "process_masks",
    "rle_to_masks",
    "xywh2xyxy",
    "xyxy2xywh",
]
