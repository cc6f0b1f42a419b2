"""OpenVinoDetector: run an OpenVINO IR of a fruitnet model, exactly like the torch predictor.

The IR (:func:`fruitnet.export.openvino_export.export_openvino`: ``<stem>.xml`` + ``.bin``, by
default in a ``<stem>_openvino_model/`` folder) is the ONNX export converted by OpenVINO, with the
same metadata in its ``rt_info``. :class:`OpenVinoDetector` shares everything else with
:class:`~fruitnet.inference.onnx_runtime.OnnxDetector` (:mod:`fruitnet.inference.runtime_base`):
the predictor's letterbox, NMS, ``scale_boxes`` and mask assembly, the in-graph-NMS path, the
``nn.Module`` the :class:`~fruitnet.evaluation.validator.Validator` runs.

The model is compiled for the CPU with ``PERFORMANCE_HINT: LATENCY``, ``INFERENCE_NUM_THREADS``
and ``INFERENCE_PRECISION_HINT`` ``f32`` or ``bf16`` (the export's ``precision``, or the one asked
for); one infer request is reused for every call. An INT8 IR runs its float parts in the hint's
precision. On a CPU without native bf16 OpenVINO runs a bf16 hint in f32: a one-line warning says
so, and :attr:`OpenVinoDetector.inference_precision` is what OpenVINO resolved. ``openvino`` is
imported when a detector is made, not with :mod:`fruitnet.inference`.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import Any

import numpy as np

from fruitnet.errors import ConfigError
from fruitnet.export.openvino_export import (
    FOLDER_SUFFIX,
    check_precision,
    ir_metadata,
    openvino_module,
    warn_bf16,
)
from fruitnet.inference.runtime_base import ExportedDetector, RuntimeModule


@functools.lru_cache(maxsize=1)
def ov_core() -> Any:
    """One ``ov.Core`` per process (it holds the loaded device plugins)."""
    return openvino_module().Core()


def resolve_ir(path: str | os.PathLike) -> Path:
    """The ``.xml`` of an OpenVINO export: ``path`` itself, or the one in a folder
    (``<name>_openvino_model/<name>.xml``, else the folder's only ``.xml``).

    Raises:
        FileNotFoundError: No such IR, or its ``.bin`` is missing.
    """
    path = Path(path)
    xml = path
    if path.is_dir():
        named = path / (path.name.removesuffix(FOLDER_SUFFIX) + ".xml")
        found = sorted(path.glob("*.xml"))
        xml = named if named.is_file() else (found[0] if len(found) == 1 else named)
        if not xml.is_file():
            raise FileNotFoundError(f"{path}: no OpenVINO model (.xml) in this folder")
    if not xml.is_file():
        raise FileNotFoundError(f"{xml}: OpenVINO model not found")
    if not xml.with_suffix(".bin").is_file():
        raise FileNotFoundError(f"{xml}: OpenVINO weights {xml.with_suffix('.bin').name} missing")
    return xml


def compile_options(threads: int | None, hint: str) -> dict[str, Any]:
    """``compile_model`` properties: latency mode, ``threads`` (None: OpenVINO's choice, all
    cores) and the inference precision ``hint`` (``f32`` or ``bf16``)."""
    options: dict[str, Any] = {"PERFORMANCE_HINT": "LATENCY", "INFERENCE_PRECISION_HINT": hint}
    if threads:
        options["INFERENCE_NUM_THREADS"] = int(threads)
    return options


def _precision(metadata: dict[str, Any], asked: str | None, where: str) -> str:
    """The precision to run: ``asked`` (checked), else the export's own."""
    exported = str(metadata.get("precision", "int8" if metadata["int8"] else "f32"))
    if asked is None:
        return exported
    precision = check_precision(asked)
    if precision == "int8" and not metadata["int8"]:
        raise ConfigError(f"{where}: a {exported} IR cannot run as int8; export it with "
                          "--format openvino --precision int8 --calib DIR")  # fmt: skip
    return precision


class OvModule(RuntimeModule):
    """A compiled OpenVINO model behind the ``nn.Module`` call the predictor and validator use
    (:class:`~fruitnet.inference.runtime_base.RuntimeModule`); one infer request, reused.

    Attributes:
        compiled: The ``ov.CompiledModel``.
        runtime_precision: ``f32``, ``bf16`` or ``int8``: what it runs as.
        inference_precision: The float precision OpenVINO compiled for (``f32`` where bf16 is
            not native).
    """

    def __init__(self, compiled: Any, metadata: dict[str, Any], precision: str,
                 where: str = "model") -> None:  # fmt: skip
        shape = compiled.input(0).get_partial_shape()
        super().__init__(metadata, [d.get_length() if d.is_static else None for d in shape], where)
        self.compiled = compiled
        self.request = compiled.create_infer_request()
        self.outputs = list(compiled.outputs)
        self.runtime_precision = precision
        self.inference_precision = compiled.get_property("INFERENCE_PRECISION_HINT").get_type_name()

    @classmethod
    def from_path(
        cls, path: str | os.PathLike, threads: int | None = None, precision: str | None = None
    ) -> OvModule:
        """Read and compile an IR (``.xml`` or its folder) with :func:`compile_options`.

        Raises:
            FileNotFoundError: No IR at ``path`` (:func:`resolve_ir`).
            ConfigError: An unknown ``precision``, or ``int8`` for a float IR.
            ExportError: The IR has no fruitnet metadata, or OpenVINO is not installed.
        """
        xml = resolve_ir(path)
        model = ov_core().read_model(str(xml))
        metadata = ir_metadata(model, str(xml))
        precision = _precision(metadata, precision, str(xml))
        hint = "bf16" if precision == "bf16" else "f32"
        if hint == "bf16":
            warn_bf16()
        compiled = ov_core().compile_model(model, "CPU", compile_options(threads, hint))
        return cls(compiled, metadata, precision, str(xml))

    def run(self, blob: np.ndarray) -> list[np.ndarray]:
        result = self.request.infer({0: blob}, share_inputs=True)  # outputs are copies
        return [result[out] for out in self.outputs]


class OpenVinoDetector(ExportedDetector):
    """An OpenVINO IR export behind the torch predictor's ``predict(image) -> Detections``.

    Args:
        path: The ``.xml`` or its ``<stem>_openvino_model`` folder.
        conf: Minimum score of a detection.
        iou: NMS IoU threshold (models without in-graph NMS).
        max_det: Detections kept per image.
        threads: ``INFERENCE_NUM_THREADS`` (default: OpenVINO's choice, all cores).
        precision: ``f32`` or ``bf16`` inference precision hint (``int8`` for an INT8 IR);
            default: the export's ``precision``.

    Raises:
        ConfigError: ``conf`` or ``iou`` not in ``[0, 1]``, ``max_det`` below 1, an unknown
            ``precision`` or ``int8`` for a float IR.
        FileNotFoundError: No IR at ``path``.
        ExportError: The IR has no fruitnet metadata, or OpenVINO is not installed.

    Attributes:
        names: Class id → name from the metadata.
        input_hw: Network input ``(H, W)`` the image is letterboxed to.
        has_nms: True if the graph ends in NMS.
        mask_count: Masks per instance (0 boxes only, 1 visible, 2 visible and amodal).
        runtime_precision: What it runs as (``f32``, ``bf16``, ``int8``).
        inference_precision: The float precision OpenVINO compiled for.
        metadata: All decoded metadata.

    Example:
        >>> det = OpenVinoDetector("best_openvino_model", conf=0.3, threads=2)  # doctest: +SKIP
        >>> det.predict("orchard.jpg").to_records()[:1]  # doctest: +SKIP
        [{'box': [...], 'score': 0.91, 'class_id': 0, 'class_name': 'apple'}]
    """

    def __init__(
        self,
        path: str | os.PathLike,
        conf: float | None = None,
        iou: float | None = None,
        max_det: int | None = None,
        threads: int | None = None,
        precision: str | None = None,
    ) -> None:
        self._set_thresholds(conf, iou, max_det)
        if precision is not None:
            check_precision(precision)
        self.path = resolve_ir(path)
        self._attach(OvModule.from_path(self.path, threads, precision))

    @property
    def runtime_precision(self) -> str:
        """``f32``, ``bf16`` or ``int8``: what the IR runs as (:attr:`Predictor.precision` is the
        torch autocast of the inherited predictor, unused here)."""
        return self.model.runtime_precision

    @property
    def inference_precision(self) -> str:
        """The float precision OpenVINO compiled for (``f32`` where bf16 is not native)."""
        return self.model.inference_precision

    def _describe(self) -> str:
        runs = self.inference_precision
        precision = self.runtime_precision
        if precision != "int8" and runs != precision:
            return f", {precision} (runs {runs})"
        return f", {precision}"
