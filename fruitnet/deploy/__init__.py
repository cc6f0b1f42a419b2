"""Deployment runtimes for exported fruitnet detectors.

Example:
    >>> from fruitnet.deploy import OnnxDetector
    >>> detector = OnnxDetector("best.onnx")  # doctest: +SKIP
    >>> detections = detector.predict("orchard.jpg")  # doctest: +SKIP
"""

from fruitnet.deploy.onnx_detector import OnnxDetector

__all__ = ["OnnxDetector"]
