"""Inference: the torch predictor, image/folder/video sources and the exported-model runners.

Every runner returns :class:`~fruitnet.structures.detections.Detections` in original-image
pixels: :class:`Predictor` (torch), :class:`OnnxDetector` (ONNX Runtime) and
:class:`OpenVinoDetector` (OpenVINO IR; ``openvino`` itself is imported when one is made, not
with this package). :func:`load_exported` picks the runner from the path.

Example:
    >>> from fruitnet.inference import OnnxDetector, OpenVinoDetector, load
    >>> detections = load("best.pt").predict("orchard.jpg")  # doctest: +SKIP
    >>> detections = OnnxDetector("best.onnx").predict("orchard.jpg")  # doctest: +SKIP
    >>> detections = OpenVinoDetector("best_openvino_model").predict("a.jpg")  # doctest: +SKIP
"""

from __future__ import annotations

import os

from fruitnet.config import check_imgsz
from fruitnet.errors import ConfigError
from fruitnet.inference.onnx_runtime import OnnxDetector
from fruitnet.inference.openvino_runtime import OpenVinoDetector
from fruitnet.inference.predictor import PredictError, Predictor, load
from fruitnet.inference.runtime_base import ExportedDetector, exported_format

__all__ = [
    "ExportedDetector",
    "OnnxDetector",
    "OpenVinoDetector",
    "PredictError",
    "Predictor",
    "exported_format",
    "load",
    "load_exported",
]


def load_exported(
    path: str | os.PathLike,
    conf: float | None = None,
    iou: float | None = None,
    max_det: int | None = None,
    threads: int | None = None,
    imgsz: int | None = None,
) -> ExportedDetector:
    """The runner of an exported model by its path (:func:`exported_format`): an
    :class:`OnnxDetector` for ``.onnx``, an :class:`OpenVinoDetector` for an IR ``.xml`` or a
    ``*_openvino_model`` folder.

    Args:
        path: The exported model.
        conf: Minimum score.
        iou: NMS IoU threshold.
        max_det: Detections kept per image.
        threads: Compute threads (default: the runtime's choice).
        imgsz: Only checked: an exported model runs at its exported size.

    Raises:
        ValueError: ``path`` names no exported model (a checkpoint: use :func:`load`).
        ConfigError: Bad thresholds, or an ``imgsz`` other than the exported size.
        FileNotFoundError: No model at ``path``.
    """
    kind = exported_format(path)
    if kind is None:
        raise ValueError(f"{path}: not an exported model (.onnx, .xml, *_openvino_model)")
    kwargs = dict(conf=conf, iou=iou, max_det=max_det, threads=threads)
    runner = OnnxDetector if kind == "onnx" else OpenVinoDetector
    detector: ExportedDetector = runner(path, **kwargs)
    if imgsz is not None and check_imgsz(imgsz, 1, "imgsz") != detector.imgsz:
        h, w = detector.input_hw
        raise ConfigError(f"{path}: exported for {h}x{w} inputs, not imgsz {imgsz}; export "
                          "again with --imgsz")  # fmt: skip
    return detector
