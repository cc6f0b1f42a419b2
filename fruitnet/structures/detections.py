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
        masks: Optional ``[N, H, W]`` bool visible instance masks at the original image size
            (``H, W`` = ``image_shape`` when that is set).
        image_shape: ``(height, width)`` of the original image.
        amodal_masks: Optional ``[N, H, W]`` bool amodal masks (the whole object, occluded parts
            included), same shape as ``masks``; only with ``masks``.

    Raises:
        ValueError: Lengths that disagree, or masks that are not ``[N, H, W]`` at the image size.
    """

    boxes: np.ndarray
    scores: np.ndarray
    classes: np.ndarray
    names: dict[int, str] = field(default_factory=dict)
    masks: np.ndarray | None = None
    image_shape: tuple[int, int] = (0, 0)
    amodal_masks: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.boxes = np.asarray(self.boxes, dtype=np.float32).reshape(-1, 4)
        self.scores = np.asarray(self.scores, dtype=np.float32).reshape(-1)
        self.classes = np.asarray(self.classes, dtype=np.int64).reshape(-1)
        self.image_shape = tuple(int(s) for s in self.image_shape)
        n = len(self.boxes)
        if len(self.scores) != n or len(self.classes) != n:
            raise ValueError(
                f"Detections: boxes ({n}), scores ({len(self.scores)}) and classes "
                f"({len(self.classes)}) must have the same length"
            )
        self.masks = self._check_masks(self.masks, "masks")
        self.amodal_masks = self._check_masks(self.amodal_masks, "amodal_masks")
        if self.amodal_masks is not None:
            if self.masks is None:
                raise ValueError("Detections: amodal_masks given without (visible) masks")
            if self.amodal_masks.shape != self.masks.shape:
                raise ValueError(
                    f"Detections: amodal_masks {self.amodal_masks.shape} and masks "
                    f"{self.masks.shape} must have the same shape"
                )

    def _check_masks(self, masks: np.ndarray | None, what: str) -> np.ndarray | None:
        """``masks`` as a bool ``[N, H, W]`` array, checked against the boxes and image size."""
        if masks is None:
            return None
        masks = np.asarray(masks)
        n = len(self.boxes)
        if masks.ndim != 3 or len(masks) != n:
            raise ValueError(f"Detections: {what} of shape {masks.shape} for {n} boxes; "
                             f"expected [{n}, H, W]")  # fmt: skip
        if self.image_shape != (0, 0) and masks.shape[1:] != self.image_shape:
            raise ValueError(f"Detections: {what} are {masks.shape[1]}x{masks.shape[2]}, the "
                             f"image is {self.image_shape[0]}x{self.image_shape[1]}")  # fmt: skip
        return masks if masks.dtype == bool else masks > 0

    def __len__(self) -> int:
        return len(self.boxes)

    def select(self, keep: np.ndarray) -> Detections:
        """A new :class:`Detections` holding only the rows ``keep`` (bool mask or indices)."""
        keep = np.asarray(keep)
        if keep.dtype != bool:
            keep = keep.astype(np.int64).reshape(-1)
        return Detections(
            self.boxes[keep],
            self.scores[keep],
            self.classes[keep],
            dict(self.names),
            None if self.masks is None else self.masks[keep],
            self.image_shape,
            None if self.amodal_masks is None else self.amodal_masks[keep],
        )

    def to_records(self, rle: bool = False) -> list[dict]:
        """JSON-ready list of ``{"box", "score", "class_id", "class_name"}`` dicts.

        Args:
            rle: Also write each instance's mask as COCO run-length encoding ``"mask": {"size":
                [h, w], "counts": str}`` (``pycocotools.mask.encode``; decode with
                ``pycocotools.mask.decode`` after ``counts.encode()``), and ``"amodal_mask"``
                when amodal masks are present. Nothing is added when there are no masks.
        """
        records = [
            {
                "box": [round(float(v), 2) for v in box],
                "score": round(float(score), 5),
                "class_id": int(cls),
                "class_name": self.names.get(int(cls), str(int(cls))),
            }
            for box, score, cls in zip(self.boxes, self.scores, self.classes)
        ]
        if rle and self.masks is not None:
            for key, masks in (("mask", self.masks), ("amodal_mask", self.amodal_masks)):
                if masks is None:
                    continue
                for record, encoded in zip(records, encode_rle(masks)):
                    record[key] = encoded
        return records


def encode_rle(masks: np.ndarray) -> list[dict]:
    """Bool ``[N, H, W]`` masks → COCO RLE dicts ``{"size": [H, W], "counts": str}``."""
    from pycocotools import mask as mask_utils

    if len(masks) == 0:
        return []
    fortran = np.asfortranarray(np.asarray(masks, dtype=np.uint8).transpose(1, 2, 0))
    encoded = mask_utils.encode(fortran)
    return [{"size": [int(s) for s in e["size"]], "counts": e["counts"].decode("ascii")}
            for e in encoded]  # fmt: skip
