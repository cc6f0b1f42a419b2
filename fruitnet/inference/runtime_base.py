"""What every runner of an exported model shares, whatever runtime executes the graph.

An exported fruitnet model (ONNX, OpenVINO IR) carries its metadata (class names, input size,
head output layout, in-graph NMS, masks: :mod:`fruitnet.export.metadata`). Two small bases turn
it into the objects the rest of fruitnet already runs:

* :class:`RuntimeModule` wraps a runtime's session behind the ``nn.Module`` call the predictor and
  :class:`~fruitnet.evaluation.validator.Validator` use: ``forward(x)`` takes the float
  ``[B, 3, H, W]`` batch and returns ``output0`` as a tensor, or for a graph with several outputs
  (a mask head) the tuple of all outputs in graph order. ``names``, ``stride``, ``head`` and
  ``mask_count`` come from the metadata. A graph traced with a static batch runs any number of
  images (in chunks of its batch, the last one zero-padded). A runtime subclass implements only
  :meth:`RuntimeModule.run` (numpy in, numpy out).
* :class:`ExportedDetector` is a :class:`~fruitnet.inference.predictor.Predictor` around such a
  module: letterbox, NMS, ``scale_boxes`` and mask assembly are the predictor's own code; a graph
  that ends in NMS (``[B, max_det, 6 (+ K)]`` rows) skips the predictor's NMS.

:func:`exported_format` tells from a path which runtime an exported model needs.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn as nn

from fruitnet.config import check_thresholds, fill_defaults
from fruitnet.errors import ConfigError
from fruitnet.export.openvino_export import FOLDER_SUFFIX
from fruitnet.heads.base import Head
from fruitnet.heads.detect import Detect
from fruitnet.inference.predictor import ImageInput, Predictor
from fruitnet.structures.detections import Detections


def exported_format(path: str | os.PathLike) -> str | None:
    """``"onnx"`` for a ``.onnx`` file, ``"openvino"`` for an IR ``.xml`` or a
    ``*_openvino_model`` folder, else ``None`` (a checkpoint or a config). Decided by the name
    only: whether the file exists is the runner's check."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".onnx":
        return "onnx"
    if suffix == ".xml" or path.name.endswith(FOLDER_SUFFIX):
        return "openvino"
    return None


class RuntimeModule(nn.Module):
    """An exported model's runtime session behind ``nn.Module.__call__`` (module docstring).

    Args:
        metadata: Decoded metadata (:func:`fruitnet.export.metadata.parse_metadata`).
        input_shape: The graph input's ``[B, 3, H, W]``; an entry that is not an int (or is
            negative) is dynamic.
        where: The model's path, for error messages.

    Attributes:
        names: Class id → name.
        head: The head class that reads the graph's decoded output
            (:meth:`fruitnet.heads.base.Head.for_output_format`), ``None`` for a graph that ends
            in NMS.
        mask_count: Masks per instance (0 boxes only).
        static_batch: The traced batch size, ``None`` when the batch axis is dynamic.
        static_hw: The traced ``(H, W)``, ``None`` when they are dynamic.
    """

    input_dtype: Any = np.float32

    def __init__(
        self, metadata: dict[str, Any], input_shape: Sequence[Any], where: str = "model"
    ) -> None:
        super().__init__()
        self.metadata = metadata
        self.where = where
        self.names = dict(metadata["names"])
        layout = str(metadata.get("head_output_format", Detect.output_format))
        self.head = None if metadata["nms"] else Head.for_output_format(layout)
        self.mask_count = int(metadata.get("mask_count", 0))
        self.register_buffer(
            "stride", torch.tensor(metadata.get("strides", [8, 16, 32]), dtype=torch.float32)
        )
        self._probe = nn.Parameter(torch.zeros(1), requires_grad=False)  # validator reads a param
        dims = [d if isinstance(d, int) and d >= 0 else None for d in list(input_shape)[:4]]
        dims += [None] * (4 - len(dims))
        self.static_batch = dims[0]
        self.static_hw = (dims[2], dims[3]) if None not in dims[2:] else None

    def run(self, blob: np.ndarray) -> list[np.ndarray]:
        """Run the graph on one contiguous batch the graph accepts; its outputs in graph order."""
        raise NotImplementedError

    def _check_size(self, shape: tuple[int, ...]) -> None:
        if self.static_hw is not None and tuple(shape[2:]) != self.static_hw:
            h, w = self.static_hw
            raise ConfigError(
                f"{self.where}: exported for {h}x{w} inputs, got {shape[2]}x{shape[3]}; use "
                f"imgsz {max(h, w)} or export again (--imgsz, or --dynamic)"
            )

    def _run_batched(self, blob: np.ndarray) -> list[np.ndarray]:
        """:meth:`run` in chunks of the static batch (the last one zero-padded and trimmed)."""
        size, n = self.static_batch, blob.shape[0]
        if size is None or n == size:
            return self.run(blob)
        chunks = []
        for start in range(0, n, size):
            part = blob[start : start + size]
            k = len(part)
            if k < size:
                pad = np.zeros((size - k, *part.shape[1:]), part.dtype)
                part = np.ascontiguousarray(np.concatenate((part, pad)))
            chunks.append([out[:k] for out in self.run(part)])
        return [np.concatenate(outs) for outs in zip(*chunks)]

    def forward(self, x: torch.Tensor) -> torch.Tensor | tuple[torch.Tensor, ...]:
        self._check_size(tuple(x.shape))
        blob = np.ascontiguousarray(x.detach().cpu().numpy().astype(self.input_dtype, copy=False))
        outs = tuple(torch.from_numpy(np.asarray(o, dtype=np.float32)) for o in
                     self._run_batched(blob))  # fmt: skip
        return outs[0] if len(outs) == 1 else outs


class ExportedDetector(Predictor):
    """A :class:`RuntimeModule` behind the torch predictor's ``predict(image) -> Detections``.

    Subclasses check the thresholds first (:meth:`_set_thresholds`, before any file is read),
    open their runtime and hand the module to :meth:`_attach`.

    Attributes:
        path: The model file.
        names: Class id → name from the metadata.
        input_hw: Network input ``(H, W)`` the image is letterboxed to.
        has_nms: True if the graph ends in NMS.
        mask_count: Masks per instance (0 boxes only, 1 visible, 2 visible and amodal).
        metadata: All decoded metadata.
    """

    path: Path
    model: RuntimeModule

    def _set_thresholds(self, conf: float | None, iou: float | None, max_det: int | None) -> None:
        self.conf, self.iou, self.max_det = fill_defaults(
            "predict", conf=conf, iou=iou, max_det=max_det
        )
        check_thresholds("predict", conf=self.conf, iou=self.iou, max_det=self.max_det)

    def _attach(self, module: RuntimeModule) -> None:
        self.model = module
        self.metadata = module.metadata
        self.device = torch.device("cpu")
        self.names = dict(self.metadata["names"])
        h, w = self.metadata["imgsz"][0], self.metadata["imgsz"][-1]
        self._input_hw = (int(h), int(w))
        self.imgsz = max(self._input_hw)
        self.has_nms = bool(self.metadata["nms"])
        self.head = module.head
        self.mask_count = module.mask_count

    @property
    def input_hw(self) -> tuple[int, int]:
        """The exported input ``(H, W)`` (may be non-square)."""
        return self._input_hw

    def predict_batch(self, images: Sequence[ImageInput], bgr: bool = True) -> list[Detections]:
        """Detect objects in several images; see :meth:`Predictor.predict_batch`."""
        if not self.has_nms:
            return super().predict_batch(images, bgr=bgr)
        rgb = [self._to_rgb(im, bgr) for im in images]
        if not rgb:
            return []
        x, ratio_pads = self.preprocess(rgb)
        rows, protos = self.model(x), None
        if self.mask_count:
            rows, protos = rows
        dets = [det[det[:, 4] > self.conf][: self.max_det] for det in rows]
        return self.to_detections(rgb, dets, ratio_pads, protos)

    def _describe(self) -> str:
        """Runtime-specific text appended inside :meth:`__repr__` (e.g. the precision)."""
        return ""

    def __repr__(self) -> str:
        kind = "NMS in graph" if self.has_nms else self.head.output_format
        if self.mask_count:
            kind += f", {self.mask_count} mask(s)"
        return (f"{type(self).__name__}({self.path.name}, imgsz={self.input_hw}, "
                f"nc={len(self.names)}, {kind}{self._describe()})")  # fmt: skip
