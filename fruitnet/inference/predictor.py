"""Inference on images: load a checkpoint, letterbox, detect, map boxes back to original pixels.

Example:
    >>> import fruitnet
    >>> predictor = fruitnet.load("runs/train/exp/weights/best.pt")  # doctest: +SKIP
    >>> det = predictor.predict("orchard.jpg")  # doctest: +SKIP
    >>> det.boxes, det.scores, [predictor.names[c] for c in det.classes]  # doctest: +SKIP
"""

from __future__ import annotations

import numbers
import os
from collections.abc import Sequence
from typing import Union

import numpy as np
import torch
import torch.nn as nn

from fruitnet.config import check_imgsz, check_thresholds, fill_defaults
from fruitnet.data.images import read_image
from fruitnet.data.letterbox import letterbox, scale_boxes
from fruitnet.device import resolve_device
from fruitnet.errors import ImageError, PredictError
from fruitnet.models.checkpoint import load_checkpoint, model_from_checkpoint
from fruitnet.ops.boxes import amodal_region
from fruitnet.ops.masks import process_masks
from fruitnet.ops.nms import non_max_suppression
from fruitnet.precision import Precision, as_float, half_precision, resolve_precision
from fruitnet.structures.detections import Detections

ImageInput = Union[str, os.PathLike, np.ndarray]  # noqa: UP007 (a runtime alias)


class Predictor:
    """A loaded detector with its pre- and post-processing.

    Args:
        model: A :class:`~fruitnet.models.model.DetectionModel` (put in eval mode and fused here).
        imgsz: Square network input size (the letterbox target).
        device: Where to run.
        conf: Minimum score of kept detections.
        iou: NMS IoU threshold.
        max_det: Detections kept per image.
        half: Reduced precision: bf16 autocast on a CPU (fast only where the CPU has native
            bf16, :func:`fruitnet.precision.native_bf16`; a one-line notice otherwise), fp16
            autocast on CUDA. Boxes and scores are decoded in fp32 either way.
        channels_last: Run the network in channels-last memory format (faster on some CPUs;
            ``benchmarks/torch_speed.py`` measures it).
        compile: Wrap the network in ``torch.compile`` (the first image pays the compile
            time, tens of seconds on a small CPU).

    Attributes:
        names: Class id → name.
        precision: The resolved :class:`~fruitnet.precision.Precision` of the forward pass.
        mask_count: Masks per instance of the model's head (0 boxes only, 1 visible, 2 visible
            and amodal); with masks, :class:`Detections` carry them at the original size.

    Raises:
        ConfigError: ``conf`` or ``iou`` not a number in ``[0, 1]``, ``max_det`` below 1, or
            ``imgsz`` not an integer in ``[1, 8192]`` (one that is not a multiple of the stride
            is rounded up, with a notice on stderr).
    """

    #: Defaults for runtimes that subclass the predictor without its constructor (ONNX, ...).
    precision: Precision = Precision("fp32", "cpu")
    channels_last: bool = False
    _compiled: nn.Module | None = None

    def __init__(
        self,
        model: nn.Module,
        imgsz: int = 640,
        device: str | torch.device = "cpu",
        conf: float | None = None,
        iou: float | None = None,
        max_det: int | None = None,
        *,
        half: bool = False,
        channels_last: bool = False,
        compile: bool = False,
    ) -> None:
        self.conf, self.iou, self.max_det = fill_defaults(
            "predict", conf=conf, iou=iou, max_det=max_det
        )
        check_thresholds("predict", conf=self.conf, iou=self.iou, max_det=self.max_det)
        self.imgsz = check_imgsz(_integer(imgsz), int(model.stride.max()), "imgsz")
        self.device = resolve_device(device)
        self.precision = half_precision(self.device) if half else resolve_precision(False, "cpu")
        self.channels_last = bool(channels_last)
        fmt = torch.channels_last if self.channels_last else torch.contiguous_format
        self.model = model.eval().to(self.device, memory_format=fmt)
        self._compiled = torch.compile(self.model) if compile else None
        self.names = dict(model.names)
        self.head = model.head
        self.mask_count = int(getattr(model.head, "mask_count", 0))

    def _to_rgb(self, image: ImageInput, bgr: bool) -> np.ndarray:
        if isinstance(image, (str, os.PathLike)):
            try:
                return read_image(image, rgb=True)
            except ImageError as err:
                raise PredictError(str(err)) from None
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
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        return x, ratio_pads

    def run_model(self, x: torch.Tensor) -> torch.Tensor | tuple:
        """The network's forward pass on a preprocessed batch, in :attr:`precision` (the
        compiled module when ``compile=True``)."""
        with self.precision.autocast():
            model = self._compiled if self._compiled is not None else self.model
            return model(x)

    @torch.inference_mode()
    def predict_batch(self, images: Sequence[ImageInput], bgr: bool = True) -> list[Detections]:
        """Detect objects in several images (one forward pass).

        Args:
            images: Paths or uint8 ``HxWx3`` arrays (any sizes).
            bgr: Channel order of array inputs: ``True`` (default) for BGR as OpenCV's
                ``cv2.imread`` returns, ``False`` for RGB (PIL, matplotlib). Paths are always read
                correctly.

        Returns:
            One :class:`~fruitnet.structures.detections.Detections` per image, boxes
            ``x1, y1, x2, y2`` in that image's original pixels; for a mask model also
            ``masks`` (and ``amodal_masks`` for an amodal head) at that image's size.
        """
        rgb = [self._to_rgb(im, bgr) for im in images]
        if not rgb:
            return []
        x, ratio_pads = self.preprocess(rgb)
        pred = as_float(self.run_model(x))
        dets = self.postprocess(pred)
        return self.to_detections(rgb, dets, ratio_pads, self.protos(pred))

    def postprocess(self, pred: torch.Tensor | tuple) -> list[torch.Tensor]:
        """Decoded predictions → per image ``[n, 6]`` (box, score, class) after NMS (for an
        NMS-free head, :attr:`~fruitnet.heads.base.Head.nms_free`, its rows above ``conf``).

        For a mask head (:attr:`mask_count` > 0) each kept row also carries its anchor's mask
        coefficients: ``[n, 6 + K]``, ``K = mask_count · nm`` (visible first, then amodal).
        """
        pred = as_float(pred)
        if self.head.nms_free:  # the head's rows are the detections already (Head.nms_free)
            return [det[det[:, 4] > self.conf][: self.max_det] for det in pred]
        boxes, scores = self.head.split_decoded(pred)
        if not self.mask_count:
            return non_max_suppression(boxes, scores, self.conf, self.iou, self.max_det)
        coeffs, _ = self.head.split_masks(pred)
        dets, anchors = non_max_suppression(
            boxes, scores, self.conf, self.iou, self.max_det, return_indices=True
        )
        return [torch.cat((det, coeffs[b, i]), 1) for b, (det, i) in enumerate(zip(dets, anchors))]

    def protos(self, pred: torch.Tensor | tuple) -> torch.Tensor | None:
        """The mask prototypes ``[B, nm, Hp, Wp]`` of a mask head's output (else ``None``)."""
        if not self.mask_count:
            return None
        return self.head.split_masks(as_float(pred))[1]

    def assemble_masks(
        self, det: torch.Tensor, protos: torch.Tensor, image_shape: tuple[int, int], ratio_pad
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Instance masks of one image at its original size, from NMS rows with coefficients.

        Args:
            det: ``[n, 6 + K]`` rows of :meth:`postprocess` (network-input pixels).
            protos: ``[nm, Hp, Wp]`` prototypes of that image.
            image_shape: Original ``(h, w)``.
            ratio_pad: The letterbox's ``ratio_pad`` of that image.

        Returns:
            Visible masks bool ``[n, h, w]`` cropped to the detection box and, for
            ``mask_count == 2``, amodal masks (else ``None``) cropped to the window around it
            where the hidden part may lie (:func:`fruitnet.ops.boxes.amodal_region`, the crop
            the amodal loss trains on); see :func:`fruitnet.ops.masks.process_masks`.
        """
        nm = protos.shape[0]
        boxes, coeffs = det[:, :4], det[:, 6:]
        args = (tuple(self.input_hw), tuple(image_shape), ratio_pad)
        visible = process_masks(protos, coeffs[:, :nm], boxes, *args)
        amodal = None
        if self.mask_count > 1:
            window = amodal_region(boxes)
            amodal = process_masks(protos, coeffs[:, nm : 2 * nm], window, *args)
            amodal = np.asarray(amodal, dtype=bool)
        return np.asarray(visible, dtype=bool), amodal

    def to_detections(
        self,
        images: Sequence[np.ndarray],
        dets: Sequence[torch.Tensor],
        ratio_pads: list[tuple],
        protos: torch.Tensor | None = None,
    ) -> list[Detections]:
        """Network-space rows (box, score, class[, mask coefficients]) → per-image
        :class:`Detections` in each original image's pixels; with ``protos`` (``[B, nm, Hp,
        Wp]``) also the instance masks (:meth:`assemble_masks`)."""
        out = []
        for b, (img, det, rp) in enumerate(zip(images, dets, ratio_pads)):
            det = det.cpu()
            shape = tuple(img.shape[:2])
            boxes = scale_boxes(det[:, :4], shape, ratio_pad=rp)
            classes = det[:, 5].numpy().astype(np.int64)
            masks = amodal = None
            if protos is not None:
                masks, amodal = self.assemble_masks(det, protos[b].cpu(), shape, rp)
            out.append(Detections(boxes.numpy(), det[:, 4].numpy(), classes, dict(self.names),
                                  masks, shape, amodal))  # fmt: skip
        return out

    def predict(self, image: ImageInput, bgr: bool = True) -> Detections:
        """Detect objects in one image (path, or uint8 array: BGR by default, see ``bgr``)."""
        return self.predict_batch([image], bgr=bgr)[0]

    __call__ = predict


def _integer(value: object) -> object:
    """``value`` as an ``int`` when it is an integer of another type (numpy), else unchanged."""
    if isinstance(value, numbers.Integral) and not isinstance(value, bool):
        return int(value)
    return value


def load(
    weights: str | os.PathLike,
    device: str = "cpu",
    conf: float | None = None,
    iou: float | None = None,
    imgsz: int | None = None,
    max_det: int | None = None,
    **options: bool,
) -> Predictor:
    """Load a fruitnet checkpoint (EMA weights, fused) as a :class:`Predictor`.

    Args:
        weights: A ``.pt`` written by fruitnet's trainer.
        device: ``cpu``, ``cuda``, ``0``, ...
        conf: Minimum score.
        iou: NMS IoU threshold.
        imgsz: Network input size; default: the size it was trained at.
        max_det: Detections kept per image.
        **options: The predictor's keyword options ``half``, ``channels_last``, ``compile``.

    Raises:
        CheckpointError: The file is not a fruitnet checkpoint.
        ConfigError: A threshold or size :class:`Predictor` refuses (checked before loading).
    """
    check_thresholds("predict", conf=conf, iou=iou, max_det=max_det)
    if imgsz is not None:
        check_imgsz(_integer(imgsz), 1, "imgsz")  # range only; the stride is the model's
    ckpt = load_checkpoint(weights)
    model = model_from_checkpoint(ckpt).fuse()
    size = int(ckpt.get("imgsz") or 640) if imgsz is None else imgsz
    return Predictor(model, size, device, conf, iou, max_det, **options)
