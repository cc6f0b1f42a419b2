"""OnnxDetector: run an exported fruitnet model with ONNX Runtime, exactly like the torch predictor.

:class:`OnnxDetector` is a :class:`~fruitnet.inference.predictor.Predictor` whose model is an ONNX
Runtime session: image reading (paths, BGR or RGB arrays), the letterbox
(:func:`fruitnet.data.letterbox.letterbox`), NMS and ``scale_boxes``
(:mod:`fruitnet.ops.nms`) are the predictor's own code. What the model needs (class
names, input size, head output layout, whether NMS is in the graph) is read from the ONNX
metadata written by :func:`fruitnet.export.onnx_export.export_onnx`.

Models with in-graph NMS output ``[B, max_det, 6]`` and use the ``conf``/``iou`` they were
exported with; ``conf`` given here only filters their rows further.

Mask models (metadata ``mask_count`` > 0) have the outputs ``output0``, ``coeffs``, ``protos``
(with in-graph NMS: rows ``[B, max_det, 6 + K]`` and ``protos``); the masks are assembled here at
each image's original size by the predictor's own code (``Predictor.assemble_masks``), so they
equal the torch predictor's. What does not depend on ONNX Runtime (metadata, the NMS-in-graph
path, chunking a static-batch graph) is :mod:`fruitnet.inference.runtime_base`'s.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from fruitnet.export.metadata import parse_metadata
from fruitnet.inference.runtime_base import ExportedDetector, RuntimeModule


def session_options(threads: int | None = None, spinning: bool = True) -> Any:
    """ORT session options: full graph optimisation, ``threads`` intra-op threads (None: ORT's).

    ``spinning=False`` stops idle worker threads from busy-waiting after a run: needed when
    several sessions alternate (a benchmark), or the previous session's spinning threads steal
    the cores of the next.
    """
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    if threads:
        options.intra_op_num_threads = int(threads)
        options.inter_op_num_threads = 1
    if not spinning:
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return options


def ort_session(
    path: str | os.PathLike, threads: int | None = None, providers: list[str] | None = None
) -> Any:
    """An ONNX Runtime ``InferenceSession`` of ``path`` with :func:`session_options`
    (default provider: CPU)."""
    import onnxruntime as ort

    return ort.InferenceSession(str(path), sess_options=session_options(threads),
                                providers=providers or ["CPUExecutionProvider"])  # fmt: skip


class OrtModule(RuntimeModule):
    """An ONNX Runtime session behind the ``nn.Module`` call the predictor and validator use.

    ``forward(x)`` takes the float ``[B, 3, H, W]`` batch and returns ``output0`` as a tensor, or
    for a graph with several outputs (a mask head) the tuple of all outputs in graph order.
    ``names``, ``stride`` and ``head`` come from the metadata: ``head`` is the head class that
    reads the graph's decoded output (:meth:`fruitnet.heads.base.Head.for_output_format`), or
    ``None`` for a graph that ends in NMS. So the predictor and
    :class:`~fruitnet.evaluation.validator.Validator` run an exported model unchanged
    (:class:`~fruitnet.inference.runtime_base.RuntimeModule`).
    """

    def __init__(self, session: Any, metadata: dict[str, Any], where: str = "model") -> None:
        model_input = session.get_inputs()[0]
        super().__init__(metadata, model_input.shape, where)
        self.session = session
        self.input_name = model_input.name
        self.input_dtype = np.float16 if "float16" in model_input.type else np.float32

    @classmethod
    def from_path(cls, path: str | os.PathLike, threads: int | None = None) -> OrtModule:
        """The module of an exported file (its metadata read from the file)."""
        session = ort_session(path, threads)
        return cls(session, session_metadata(session, path), str(path))

    def run(self, blob: np.ndarray) -> list[np.ndarray]:
        return self.session.run(None, {self.input_name: blob})


def session_metadata(session: Any, path: str | os.PathLike) -> dict[str, Any]:
    """The decoded fruitnet metadata of an ONNX Runtime session (:func:`parse_metadata`)."""
    return parse_metadata(dict(session.get_modelmeta().custom_metadata_map), str(path))


class OnnxDetector(ExportedDetector):
    """An exported detector behind the torch predictor's ``predict(image) -> Detections``.

    Args:
        path: The ``.onnx`` file (written by ``tools/export.py``).
        providers: ONNX Runtime execution providers (default: CPU).
        conf: Minimum score of a detection.
        iou: NMS IoU threshold (models without in-graph NMS).
        max_det: Detections kept per image.
        threads: Intra-op threads (default: ONNX Runtime's choice, all cores).

    Raises:
        ConfigError: ``conf`` or ``iou`` not a number in ``[0, 1]``, ``max_det`` below 1.
        FileNotFoundError: No file at ``path``.

    Attributes:
        names: Class id → name from the metadata.
        input_hw: Network input ``(H, W)`` the image is letterboxed to.
        has_nms: True if the graph ends in NMS.
        mask_count: Masks per instance (0 boxes only, 1 visible, 2 visible and amodal).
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
        conf: float | None = None,
        iou: float | None = None,
        max_det: int | None = None,
        threads: int | None = None,
    ) -> None:
        self._set_thresholds(conf, iou, max_det)
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"{self.path}: ONNX model not found")
        session = ort_session(self.path, threads, providers)
        self._attach(OrtModule(session, session_metadata(session, path), str(path)))

    @property
    def session(self) -> Any:
        """The ONNX Runtime ``InferenceSession``."""
        return self.model.session
