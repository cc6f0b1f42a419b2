"""Inference on images: load a checkpoint, letterbox, detect, map boxes back to original pixels.

Example:
    >>> import fruitnet
    >>> predictor = fruitnet.load("runs/train/exp/weights/best.pt")  # doctest: +SKIP
    >>> det = predictor.predict("orchard.jpg")  # doctest: +SKIP
    >>> det.boxes, det.scores, [predictor.names[c] for c in det.classes]  # doctest: +SKIP
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Union

import cv2
import numpy as np
import torch
import torch.nn as nn

from fruitnet.data.letterbox import letterbox
from fruitnet.engine.postprocess import non_max_suppression, scale_boxes
from fruitnet.engine.results import Detections
from fruitnet.engine.validator import resolve_device

ImageInput = Union[str, os.PathLike, np.ndarray]  # noqa: UP007 (a runtime alias)


class PredictError(ValueError):
    """An input the predictor cannot use (unreadable image, bad array shape)."""


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Decode an image file to a BGR uint8 array.

    Raises:
        PredictError: Missing file or not a decodable image.
    """
    path = Path(path)
    if not path.is_file():
        raise PredictError(f"{path}: image not found")
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise PredictError(f"{path}: cannot decode image (not an image file or corrupt)")
    return img


class Predictor:
    """A loaded detector with its pre- and post-processing.

    Args:
        model: A :class:`~fruitnet.model.DetectionModel` (put in eval mode and fused here).
        imgsz: Square network input size (the letterbox target).
        device: Where to run.
        conf: Minimum score of kept detections.
        iou: NMS IoU threshold.
        max_det: Detections kept per image.

    Attributes:
        names: Class id → name.
    """

    def __init__(
        self,
        model: nn.Module,
        imgsz: int = 640,
        device: str | torch.device = "cpu",
        conf: float = 0.25,
        iou: float = 0.7,
        max_det: int = 300,
    ) -> None:
        self.device = resolve_device(device)
        self.model = model.eval().to(self.device)
        self.names = dict(model.names)
        stride = int(model.stride.max())
        self.imgsz = int(np.ceil(imgsz / stride) * stride)
        self.conf, self.iou, self.max_det = conf, iou, max_det
        self.output_format = model.head.output_format

    def _to_rgb(self, image: ImageInput, bgr: bool) -> np.ndarray:
        if isinstance(image, (str, os.PathLike)):
            return cv2.cvtColor(read_image(image), cv2.COLOR_BGR2RGB)
        if not isinstance(image, np.ndarray):
            raise PredictError(
                f"expected an image path or a numpy array, got {type(image).__name__}"
            )
        if image.ndim == 2:
            image = np.repeat(image[:, :, None], 3, axis=2)
        if image.ndim != 3 or image.shape[2] not in (3, 4) or min(image.shape[:2]) < 1:
            raise PredictError(f"expected an HxWx3 image array, got shape {image.shape}")
        if image.dtype != np.uint8:
            raise PredictError(f"expected a uint8 image array, got {image.dtype}")
        image = image[:, :, :3]
        return image[:, :, ::-1] if bgr else image

    @property
    def input_hw(self) -> tuple[int, int]:
        """Network input ``(H, W)`` the images are letterboxed to (``imgsz²``)."""
        return (self.imgsz, self.imgsz)

    def preprocess(self, images: Sequence[np.ndarray]) -> tuple[torch.Tensor, list[tuple]]:
        """Letterbox RGB images to :attr:`input_hw`: float batch ``[B, 3, H, W]`` and ratio_pads."""
        batch, ratio_pads = [], []
        for img in images:
            boxed, _, _, ratio_pad = letterbox(np.ascontiguousarray(img), self.input_hw)
            batch.append(torch.from_numpy(np.ascontiguousarray(boxed.transpose(2, 0, 1))))
            ratio_pads.append(ratio_pad)
        x = torch.stack(batch).to(self.device).float().div_(255)
        return x, ratio_pads

    @torch.inference_mode()
    def predict_batch(self, images: Sequence[ImageInput], bgr: bool = True) -> list[Detections]:
        """Detect objects in several images (one forward pass).

        Args:
            images: Paths or uint8 ``HxWx3`` arrays (any sizes).
            bgr: Channel order of array inputs: ``True`` (default) for BGR as OpenCV's
                ``cv2.imread`` returns, ``False`` for RGB (PIL, matplotlib). Paths are always read
                correctly.

        Returns:
            One :class:`~fruitnet.engine.results.Detections` per image, boxes ``x1, y1, x2, y2``
            in that image's original pixels.
        """
        rgb = [self._to_rgb(im, bgr) for im in images]
        if not rgb:
            return []
        x, ratio_pads = self.preprocess(rgb)
        pred = self.model(x)
        dets = non_max_suppression(
            pred.float(), self.output_format, self.conf, self.iou, self.max_det
        )
        return self.to_detections(rgb, dets, ratio_pads)

    def to_detections(
        self, images: Sequence[np.ndarray], dets: Sequence[torch.Tensor], ratio_pads: list[tuple]
    ) -> list[Detections]:
        """Network-space ``[N, 6]`` rows (box, score, class) → per-image :class:`Detections` in
        each original image's pixels."""
        out = []
        for img, det, rp in zip(images, dets, ratio_pads):
            det = det.cpu()
            boxes = scale_boxes(det[:, :4], img.shape[:2], ratio_pad=rp)
            classes = det[:, 5].numpy().astype(np.int64)
            out.append(Detections(boxes.numpy(), det[:, 4].numpy(), classes, dict(self.names),
                                  image_shape=tuple(img.shape[:2])))  # fmt: skip
        return out

    def predict(self, image: ImageInput, bgr: bool = True) -> Detections:
        """Detect objects in one image (path, or uint8 array: BGR by default, see ``bgr``)."""
        return self.predict_batch([image], bgr=bgr)[0]

    __call__ = predict


def load(
    weights: str | os.PathLike,
    device: str = "cpu",
    conf: float = 0.25,
    iou: float = 0.7,
    imgsz: int | None = None,
    max_det: int = 300,
) -> Predictor:
    """Load a fruitnet checkpoint (EMA weights, fused) as a :class:`Predictor`.

    Args:
        weights: A ``.pt`` written by fruitnet's trainer.
        device: ``cpu``, ``cuda``, ``0``, ...
        conf: Minimum score.
        iou: NMS IoU threshold.
        imgsz: Network input size; default: the size it was trained at.
        max_det: Detections kept per image.

    Raises:
        CheckpointError: The file is not a fruitnet checkpoint.
    """
    from fruitnet.engine.checkpoint import load_checkpoint, model_from_checkpoint

    ckpt = load_checkpoint(weights)
    model = model_from_checkpoint(ckpt).fuse()
    size = imgsz or int(ckpt.get("imgsz") or 640)
    return Predictor(model, size, device, conf, iou, max_det)
