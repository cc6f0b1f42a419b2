"""OnnxDetector: run an exported fruitnet model with ONNX Runtime, like the torch predictor.

Pre- and post-processing are the shared ones: the letterbox of :mod:`fruitnet.data.letterbox`
(grey 114, centred), RGB float ``[0, 1]`` input, NMS and ``scale_boxes`` of
:mod:`fruitnet.engine.postprocess`; everything the model needs (class names, input size, head
output layout, whether NMS is in the graph) is read from the ONNX metadata written by
:func:`fruitnet.engine.export.export_onnx`.

Models with in-graph NMS output ``[B, max_det, 6]`` and use the ``conf``/``iou`` they were
exported with; ``conf`` given here only filters their rows further.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from fruitnet.data.letterbox import letterbox
from fruitnet.engine.export import parse_metadata
from fruitnet.engine.postprocess import non_max_suppression, scale_boxes
from fruitnet.engine.results import Detections


def session_options(threads: int | None = None) -> Any:
    """ORT session options: full graph optimisation, ``threads`` intra-op threads (None: ORT's)."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    if threads:
        options.intra_op_num_threads = int(threads)
        options.inter_op_num_threads = 1
    return options


def load_image(image: str | os.PathLike | np.ndarray) -> np.ndarray:
    """An ``[H, W, 3]`` uint8 RGB image from a path (read with OpenCV) or an RGB array."""
    if isinstance(image, np.ndarray):
        if image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(f"expected an [H, W, 3] image, got shape {image.shape}")
        return image
    import cv2

    bgr = cv2.imread(str(image), cv2.IMREAD_COLOR)
    if bgr is None:
        raise FileNotFoundError(f"{image}: cannot read image")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def prepare_input(image: np.ndarray, imgsz: tuple[int, int]) -> tuple[torch.Tensor, dict]:
    """Letterbox an RGB uint8 image to ``imgsz`` → float ``[1, 3, H, W]`` in ``[0, 1]``."""
    boxed, _, _, ratio_pad = letterbox(image, imgsz)
    tensor = torch.from_numpy(np.ascontiguousarray(boxed.transpose(2, 0, 1)))
    return tensor.unsqueeze(0).float().div_(255), {"shape": image.shape[:2], "ratio_pad": ratio_pad}


class OnnxDetector:
    """An exported detector behind the same ``predict(image) -> Detections`` call as the torch one.

    Args:
        path: The ``.onnx`` file (written by ``tools/export.py``).
        providers: ONNX Runtime execution providers (default: CPU).
        conf: Minimum score of a detection.
        iou: NMS IoU threshold (models without in-graph NMS).
        max_det: Detections kept per image.
        threads: Intra-op threads (default: ONNX Runtime's choice, all cores).

    Attributes:
        names: Class id → name from the metadata.
        imgsz: Network input ``(H, W)`` the image is letterboxed to.
        has_nms: True if the graph ends in NMS.
        metadata: All decoded metadata.

    Example:
        >>> det = OnnxDetector("best.onnx", conf=0.3)  # doctest: +SKIP
        >>> det.predict("orchard.jpg").to_records()[:1]  # doctest: +SKIP
        [{'box': [...], 'score': 0.91, 'class_id': 0, 'class_name': 'apple'}]
    """

    def __init__(
        self,
        path: str | os.PathLike,
        providers: list[str] | None = None,
        conf: float = 0.25,
        iou: float = 0.7,
        max_det: int = 300,
        threads: int | None = None,
    ) -> None:
        import onnxruntime as ort

        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"{self.path}: ONNX model not found")
        self.session = ort.InferenceSession(
            str(self.path),
            sess_options=session_options(threads),
            providers=providers or ["CPUExecutionProvider"],
        )
        props = self.session.get_modelmeta().custom_metadata_map
        self.metadata = parse_metadata(dict(props), str(self.path))
        self.names: dict[int, str] = self.metadata["names"]
        imgsz = self.metadata["imgsz"]
        self.imgsz = (int(imgsz[0]), int(imgsz[-1]))
        self.has_nms = bool(self.metadata["nms"])
        self.output_format = str(self.metadata.get("head_output_format", "xywh_cls"))
        model_input = self.session.get_inputs()[0]
        self.input_name = model_input.name
        self.input_dtype = np.float16 if "float16" in model_input.type else np.float32
        self.conf, self.iou, self.max_det = float(conf), float(iou), int(max_det)

    def preprocess(self, image: str | os.PathLike | np.ndarray) -> tuple[np.ndarray, dict]:
        """Letterboxed ``[1, 3, H, W]`` input and the info that maps boxes back to the image."""
        tensor, info = prepare_input(load_image(image), self.imgsz)
        return tensor.numpy().astype(self.input_dtype, copy=False), info

    def infer(self, blob: np.ndarray) -> np.ndarray:
        """Run the session on a preprocessed batch; returns ``output0``."""
        return self.session.run(None, {self.input_name: blob})[0]

    def postprocess(self, output: np.ndarray, info: dict) -> list[Detections]:
        """Per-image :class:`Detections` in original pixels from ``output0`` of a batch."""
        pred = torch.from_numpy(np.asarray(output, dtype=np.float32))
        if self.has_nms:
            rows = [p[p[:, 4] > self.conf][: self.max_det] for p in pred]
        else:
            rows = non_max_suppression(
                pred, self.output_format, conf=self.conf, iou=self.iou, max_det=self.max_det
            )
        out = []
        for det in rows:
            boxes = scale_boxes(det[:, :4], info["shape"], ratio_pad=info["ratio_pad"])
            out.append(
                Detections(
                    boxes.numpy(),
                    det[:, 4].numpy(),
                    det[:, 5].numpy().astype(np.int64),
                    dict(self.names),
                    image_shape=tuple(info["shape"]),
                )
            )
        return out

    def predict(self, image: str | os.PathLike | np.ndarray) -> Detections:
        """Detect objects in one image (a path, or an ``[H, W, 3]`` uint8 array)."""
        blob, info = self.preprocess(image)
        return self.postprocess(self.infer(blob), info)[0]

    __call__ = predict

    def __repr__(self) -> str:
        kind = "NMS in graph" if self.has_nms else self.output_format
        return f"OnnxDetector({self.path.name}, imgsz={self.imgsz}, nc={len(self.names)}, {kind})"
