"""Detections: the one result type every predictor (torch, ONNX) returns for one image."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Detections:
    """Detections of one image, in original-image pixel coordinates.

    Attributes:
        boxes: ``[N, 4]`` float32 ``x1, y1, x2, y2`` in original image pixels.
        scores: ``[N]`` float32 confidences in ``[0, 1]``.
        classes: ``[N]`` int64 class ids.
        names: Class id → name.
        masks: Optional ``[N, H, W]`` bool instance masks at the original image size.
        image_shape: ``(height, width)`` of the original image.
    """

    boxes: np.ndarray
    scores: np.ndarray
    classes: np.ndarray
    names: dict[int, str] = field(default_factory=dict)
    masks: np.ndarray | None = None
    image_shape: tuple[int, int] = (0, 0)

    def __post_init__(self) -> None:
        self.boxes = np.asarray(self.boxes, dtype=np.float32).reshape(-1, 4)
        self.scores = np.asarray(self.scores, dtype=np.float32).reshape(-1)
        self.classes = np.asarray(self.classes, dtype=np.int64).reshape(-1)
        n = len(self.boxes)
        if len(self.scores) != n or len(self.classes) != n:
            raise ValueError(
                f"Detections: boxes ({n}), scores ({len(self.scores)}) and classes "
                f"({len(self.classes)}) must have the same length"
            )
        if self.masks is not None and len(self.masks) != n:
            raise ValueError(f"Detections: {len(self.masks)} masks for {n} boxes")

    def __len__(self) -> int:
        return len(self.boxes)

    def select(self, keep: np.ndarray) -> Detections:
        """A new :class:`Detections` holding only the rows ``keep`` (bool mask or indices)."""
        return Detections(
            self.boxes[keep],
            self.scores[keep],
            self.classes[keep],
            dict(self.names),
            None if self.masks is None else self.masks[keep],
            self.image_shape,
        )

    def to_records(self) -> list[dict]:
        """JSON-ready list of ``{"box", "score", "class_id", "class_name"}`` dicts."""
        return [
            {
                "box": [round(float(v), 2) for v in box],
                "score": round(float(score), 5),
                "class_id": int(cls),
                "class_name": self.names.get(int(cls), str(int(cls))),
            }
            for box, score, cls in zip(self.boxes, self.scores, self.classes)
        ]
