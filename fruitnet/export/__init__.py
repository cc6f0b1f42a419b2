"""Export: ONNX graphs with metadata, the in-graph NMS, FP16 / INT8, and OpenVINO IR.

``openvino`` / ``nncf`` are imported only when an OpenVINO export runs.

Example:
    >>> from fruitnet.export import export, export_openvino
    >>> path = export("yolov8n.yaml", out="/tmp/yolov8n.onnx", imgsz=320)  # doctest: +SKIP
    >>> xml = export_openvino("yolov8n.yaml", out="/tmp/yolov8n_openvino_model")  # doctest: +SKIP
"""

from fruitnet.export.onnx_export import ExportError, export, export_onnx
from fruitnet.export.openvino_export import export_openvino, onnx_to_openvino

__all__ = ["ExportError", "export", "export_onnx", "export_openvino", "onnx_to_openvino"]
