"""Non-maximum suppression of one batch of candidate boxes, as every predictor runs it.

Input is what a head's :meth:`~fruitnet.heads.base.Head.split_decoded` returns: ``boxes
[B, A, 4]`` (xyxy pixels) and ``scores [B, A, nc]``. NMS is ``torchvision.ops.batched_nms``
(class-aware by offsetting per class) over the boxes above ``conf``; without ``multi_label``
each anchor keeps its best class.
"""

from __future__ import annotations

import torch
from torchvision.ops import batched_nms


def non_max_suppression(
    boxes: torch.Tensor,
    scores: torch.Tensor,
    conf: float,
    iou: float,
    max_det: int,
    classes: list[int] | None = None,
    agnostic: bool = False,
    multi_label: bool = False,
    max_nms: int = 30000,
    return_indices: bool = False,
) -> list[torch.Tensor] | tuple[list[torch.Tensor], list[torch.Tensor]]:
    """Class-aware NMS on a batch of candidate boxes.

    Args:
        boxes: ``[B, A, 4]`` xyxy boxes.
        scores: ``[B, A, nc]`` class scores in ``[0, 1]``.
        conf: Minimum class score.
        iou: IoU threshold of NMS.
        max_det: Detections kept per image.
        classes: Keep only these class ids.
        agnostic: One NMS over all classes instead of one per class.
        multi_label: Let one box carry several classes above ``conf`` (used for mAP).
        max_nms: Boxes entering NMS per image (highest scores first).
        return_indices: Also return, per image, the anchor index ``[n]`` (int64) of each kept
            row, to gather per-anchor extras such as mask coefficients.

    Returns:
        One ``[n, 6]`` tensor per image: ``x1, y1, x2, y2, score, class`` (and the anchor
        indices when ``return_indices``).
    """
    out, indices = [], []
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
            box, score, cls, anchor = box[keep], score[keep], cls[keep], anchor[keep]
        if score.numel() > max_nms:
            top = score.topk(max_nms).indices
            box, score, cls, anchor = box[top], score[top], cls[top], anchor[top]
        keep = batched_nms(box, score, torch.zeros_like(cls) if agnostic else cls, iou)[:max_det]
        out.append(torch.cat([box[keep], score[keep, None], cls[keep, None].float()], 1))
        indices.append(anchor[keep])
    return (out, indices) if return_indices else out
