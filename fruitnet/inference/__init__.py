"""Inference: the torch predictor, image/folder/video sources and the ONNX Runtime runner.

Both runners return :class:`~fruitnet.structures.detections.Detections` in original-image pixels.

Example:
    >>> from fruitnet.inference import OnnxDetector, load
    >>> detections = load("best.pt").predict("orchard.jpg")  # doctest: +SKIP
    >>> detections = OnnxDetector("best.onnx").predict("orchard.jpg")  # doctest: +SKIP
"""

from fruitnet.inference.onnx_runtime import OnnxDetector
from fruitnet.inference.predictor import PredictError, Predictor, load

__all__ = ["OnnxDetector", "PredictError", "Predictor", "load"]
