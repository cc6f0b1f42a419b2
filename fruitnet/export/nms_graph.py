"""In-graph NMS for ONNX export: a wrapper whose graph ends in ONNX ``NonMaxSuppression``.

The wrapper reproduces :func:`fruitnet.ops.nms.non_max_suppression` (single label:
each anchor keeps its best class; class-aware NMS; ``score > conf``; best ``max_det`` by score)
inside the exported graph, for any batch size and input size:

1. The head's ``split_decoded`` (what every predictor uses) gives ``boxes [B, A, 4]`` (xyxy) and
   ``scores [B, A, nc]``; every score except the anchor's best class is zeroed, so per-class NMS
   equals torchvision's class-offset ``batched_nms`` on best-class boxes.
2. ONNX ``NonMaxSuppression`` (boxes ``[B, A, 4]``, scores ``[B, nc, A]``) returns selected
   ``(batch, class, anchor)`` triples; at most ``max_det`` per class and image.
3. Per image, the ``max_det`` best selections (``TopK``) are gathered into ``[B, max_det, 6]`` =
   ``x1, y1, x2, y2, score, class`` in network-input pixels; unused rows are all zeros.

For a mask head (``mask_count`` > 0) each row also carries the kept anchor's mask coefficients,
``[B, max_det, 6 + K]`` (``K = mask_count · nm``), and the graph has a second output, the
prototypes ``[B, nm, Hp, Wp]``; assembling the masks (coefficients @ prototypes, crop, resize to
the original image) is left to the runtime (:class:`fruitnet.inference.onnx_runtime.OnnxDetector`),
because it depends on each image's original size.

In eager mode the same function runs torchvision's NMS, so the wrapper can be called (and traced)
like any module; only the exported graph uses the ONNX operator.
"""

from __future__ import annotations

import torch
import torch.nn as nn
from torchvision.ops import batched_nms

NMS_OUTPUT_FORMAT = "xyxy_score_class"


class _NonMaxSuppression(torch.autograd.Function):
    """ONNX ``NonMaxSuppression`` semantics; exported as that operator (``center_point_box=0``)."""

    @staticmethod
    def forward(
        ctx,
        boxes: torch.Tensor,
        scores: torch.Tensor,
        max_output: torch.Tensor,
        iou_threshold: torch.Tensor,
        score_threshold: torch.Tensor,
    ) -> torch.Tensor:
        limit, iou, thr = int(max_output), float(iou_threshold), float(score_threshold)
        selected = []
        for b in range(boxes.shape[0]):
            cls, anchor = (scores[b] > thr).nonzero(as_tuple=True)
            score = scores[b][cls, anchor]
            keep = batched_nms(boxes[b][anchor], score, cls, iou)
            cls, anchor = cls[keep], anchor[keep]
            for c in cls.unique():
                rows = (cls == c).nonzero(as_tuple=True)[0][:limit]
                batch = torch.full_like(rows, b)
                selected.append(torch.stack((batch, cls[rows], anchor[rows]), 1))
        if not selected:
            return torch.zeros((0, 3), dtype=torch.int64)
        return torch.cat(selected).to(torch.int64)

    @staticmethod
    def symbolic(g, boxes, scores, max_output, iou_threshold, score_threshold):
        return g.op(
            "NonMaxSuppression",
            boxes,
            scores,
            max_output,
            iou_threshold,
            score_threshold,
            center_point_box_i=0,
        )


class NMSWrapper(nn.Module):
    """A detector followed by in-graph NMS: images ``[B, 3, H, W]`` → ``[B, max_det, 6]``, for
    a mask head ``([B, max_det, 6 + K], protos [B, nm, Hp, Wp])`` (module docstring).

    Args:
        model: A detection model in eval mode (decoded output); ``model.head`` splits it.
        conf: Score threshold (strictly greater is kept).
        iou: IoU threshold of NMS.
        max_det: Detections per image (rows of the output).
    """

    def __init__(
        self,
        model: nn.Module,
        conf: float,
        iou: float,
        max_det: int,
    ) -> None:
        super().__init__()
        self.model = model
        self.conf, self.iou, self.max_det = float(conf), float(iou), int(max_det)

    def forward(self, images: torch.Tensor) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        pred = self.model(images)
        head = self.model.head
        boxes, scores = head.split_decoded(pred)
        masks = head.split_masks(pred) if getattr(head, "mask_count", 0) else None
        boxes, scores = boxes.float(), scores.float()
        nc = scores.shape[2]
        best = scores.argmax(2, keepdim=True)
        onehot = torch.arange(nc, device=scores.device).view(1, 1, nc) == best
        per_class = (scores * onehot).transpose(1, 2).contiguous()  # [B, nc, A]
        selected = _NonMaxSuppression.apply(
            boxes,
            per_class,
            torch.tensor([self.max_det], dtype=torch.int64),
            torch.tensor([self.iou], dtype=torch.float32),
            torch.tensor([self.conf], dtype=torch.float32),
        )
        b, c, a = selected[:, 0], selected[:, 1], selected[:, 2]
        score = per_class[b, c, a]
        columns = [boxes[b, a], score.unsqueeze(1), c.unsqueeze(1).float()]
        if masks is not None:
            columns.append(masks[0].float()[b, a])
        det = torch.cat(columns, 1)  # [K, 6 (+ mask coefficients)]
        batch = torch.arange(images.shape[0], device=images.device).unsqueeze(1)
        # Rank every selection within its image; -1 marks "another image" and padding.
        ranked = torch.where(batch == b.unsqueeze(0), score.unsqueeze(0), -torch.ones_like(score))
        pad = -torch.ones_like(images[:, 0, 0, :1], dtype=score.dtype).expand(-1, self.max_det)
        ranked = torch.cat((ranked, pad), 1)
        det = torch.cat((det, det.new_zeros((self.max_det, det.shape[1]))), 0)
        value, index = ranked.topk(self.max_det, 1)
        out = det[index] * (value > 0).unsqueeze(2).to(det.dtype)
        return out if masks is None else (out, masks[1])
