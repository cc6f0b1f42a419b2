"""Post-processing shared by every predictor: NMS on decoded head outputs, undoing the letterbox.

Both head output layouts are handled:

* ``"xywh_cls"`` (anchor-free Detect): ``[B, 4 + nc, A]``, xywh pixels + class scores;
* ``"xywh_obj_cls"`` (YOLOv5 AnchorDetect): ``[B, A, 5 + nc]``, xywh, objectness, class scores;
  the score of a class is objectness × class probability, as YOLOv5 does.

NMS is ``torchvision.ops.batched_nms`` (class-aware by offsetting per class) over the boxes above
``conf``; without ``multi_label`` each anchor keeps its best class.
"""

from __future__ import annotations

import numpy as np
import torch
from torchvision.ops import batched_nms, box_convert

OUTPUT_FORMATS = ("xywh_cls", "xywh_obj_cls")


def to_boxes_scores(pred: torch.Tensor, output_format: str) -> tuple[torch.Tensor, torch.Tensor]:
    """Split decoded head output into ``boxes [B, A, 4]`` (xyxy) and ``scores [B, A, nc]``."""
    if output_format == "xywh_cls":
        pred = pred.transpose(1, 2)
        boxes, scores = pred[..., :4], pred[..., 4:]
    elif output_format == "xywh_obj_cls":
        # With nc == 1 YOLOv5 trains no class loss; the class logit keeps its prior (~1).
        boxes, scores = pred[..., :4], pred[..., 5:] * pred[..., 4:5]
    else:
        raise ValueError(f"unknown output_format {output_format!r}; expected {OUTPUT_FORMATS}")
    return box_convert(boxes, "cxcywh", "xyxy"), scores


def non_max_suppression(
    pred: torch.Tensor,
    output_format: str = "xywh_cls",
    conf: float = 0.25,
    iou: float = 0.7,
    max_det: int = 300,
    classes: list[int] | None = None,
    agnostic: bool = False,
    multi_label: bool = False,
    max_nms: int = 30000,
) -> list[torch.Tensor]:
    """Class-aware NMS on a batch of decoded predictions.

    Args:
        pred: Decoded head output (layout by ``output_format``, see module docstring).
        output_format: The head's ``output_format``.
        conf: Minimum class score.
        iou: IoU threshold of NMS.
        max_det: Detections kept per image.
        classes: Keep only these class ids.
        agnostic: One NMS over all classes instead of one per class.
        multi_label: Let one box carry several classes above ``conf`` (used for mAP).
        max_nms: Boxes entering NMS per image (highest scores first).

    Returns:
        One ``[n, 6]`` tensor per image: ``x1, y1, x2, y2, score, class``.
    """
    boxes, scores = to_boxes_scores(pred, output_format)
    out = []
    for b in range(boxes.shape[0]):
        if multi_label:
            anchor, cls = (scores[b] > conf).nonzero(as_tuple=True)
            score = scores[b][anchor, cls]
        else:
            score, cls = scores[b].max(1)
            anchor = (score > conf).nonzero(as_tuple=True)[0]
            score, cls = score[anchor], cls[anchor]
        box = boxes[b][anchor]
        if classes is not None:
            keep = torch.isin(cls, torch.as_tensor(classes, device=cls.device))
            box, score, cls = box[keep], score[keep], cls[keep]
        if score.numel() > max_nms:
            top = score.topk(max_nms).indices
            box, score, cls = box[top], score[top], cls[top]
        keep = batched_nms(box, score, torch.zeros_like(cls) if agnostic else cls, iou)[:max_det]
        out.append(torch.cat([box[keep], score[keep, None], cls[keep, None].float()], 1))
    return out


def letterbox_params(
    shape: tuple[int, int], new_shape: tuple[int, int]
) -> tuple[float, tuple[float, float]]:
    """Scale and (pad_w, pad_h) that fit ``shape`` (h, w) centred into ``new_shape`` (h, w)."""
    ratio = min(new_shape[0] / shape[0], new_shape[1] / shape[1])
    unpadded = (round(shape[1] * ratio), round(shape[0] * ratio))
    return ratio, ((new_shape[1] - unpadded[0]) / 2, (new_shape[0] - unpadded[1]) / 2)


def scale_boxes(
    boxes: torch.Tensor | np.ndarray,
    original_shape: tuple[int, int],
    ratio_pad: tuple | None = None,
    input_shape: tuple[int, int] | None = None,
) -> torch.Tensor | np.ndarray:
    """Map xyxy boxes from the letterboxed network input back to original image pixels.

    Args:
        boxes: ``[n, 4+]`` xyxy in network-input pixels (extra columns untouched).
        original_shape: ``(h0, w0)`` of the original image.
        ratio_pad: ``((rh, rw), (pad_w, pad_h))`` as the data loader reports it; computed from
            ``input_shape`` when omitted.
        input_shape: ``(h, w)`` of the network input, needed when ``ratio_pad`` is omitted.

    Returns:
        Boxes in original pixels, clipped to the image (same type as ``boxes``).
    """
    if ratio_pad is None:
        if input_shape is None:
            raise ValueError("scale_boxes needs ratio_pad or input_shape")
        gain, (pad_w, pad_h) = letterbox_params(original_shape, input_shape)
        gain_w = gain_h = gain
    else:
        (gain_h, gain_w), (pad_w, pad_h) = ratio_pad
    out = boxes.clone() if isinstance(boxes, torch.Tensor) else np.array(boxes, dtype=np.float32)
    out[:, [0, 2]] = (out[:, [0, 2]] - pad_w) / gain_w
    out[:, [1, 3]] = (out[:, [1, 3]] - pad_h) / gain_h
    h0, w0 = original_shape
    if isinstance(out, torch.Tensor):
        out[:, [0, 2]] = out[:, [0, 2]].clamp(0, w0)
        out[:, [1, 3]] = out[:, [1, 3]].clamp(0, h0)
    else:
        out[:, [0, 2]] = out[:, [0, 2]].clip(0, w0)
        out[:, [1, 3]] = out[:, [1, 3]].clip(0, h0)
    return out
