"""Export: ONNX graphs with metadata, the in-graph NMS, FP16 conversion and INT8 quantisation.

Example:
    >>> from fruitnet.export import export
    >>> path = export("yolov8n.yaml", out="/tmp/yolov8n.onnx", imgsz=320)  # doctest: +SKIP
"""

from fruitnet.export.onnx_export import ExportError, export, export_onnx

__all__ = ["ExportError", "export", "export_onnx"]
