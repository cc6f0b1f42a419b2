"""Reduced precision for an exported detector: INT8 static quantisation and FP16 conversion.

INT8 uses ONNX Runtime's ``quantize_static`` (QDQ format, per-channel weights).

Calibration images are letterboxed exactly as at inference (the predictor's letterbox) and fed to
``onnxruntime.quantization.quantize_static``. The head's decode (DFL softmax/projection, anchor
offsets, stride scaling, sigmoid, the final concat of pixel boxes with [0, 1] scores) and any
in-graph NMS stay float: one int8 scale cannot hold 640-pixel boxes and 0.01 score steps in the
same tensor, so quantising them costs most of the accuracy for little speed. The head's conv
branches (``cv2``/``cv3`` of Detect, ``m`` of the YOLOv5 head) and the layers before it are
quantised, except the two stem convolutions (``FLOAT_LAYERS``).
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import onnx

from fruitnet.data.images import find_images, read_image
from fruitnet.data.letterbox import letterbox
from fruitnet.errors import ExportError, ImageError
from fruitnet.export.metadata import read_metadata, write_metadata
from fruitnet.heads.base import Head

FLOAT_LAYERS = (0, 1)  # the stem (see quantize_int8)
_LAYER = re.compile(r"(?:^|/)model\.(\d+)/(.*)$")


def _layers(model: onnx.ModelProto) -> list[tuple[int, str] | None]:
    """(layer index, rest of the name) of each node named ``…/model.<i>/…``, else None."""
    return [(int(m.group(1)), m.group(2)) if (m := _LAYER.search(n.name)) else None
            for n in model.graph.node]  # fmt: skip


def head_branches(metadata: dict) -> tuple[str, ...]:
    """The quantisable conv-branch prefixes of the exported head (``Head.quant_branches``)."""
    return Head.for_output_format(metadata["head_output_format"]).quant_branches


def decode_nodes(model: onnx.ModelProto, branches: tuple[str, ...]) -> list[str]:
    """Names of the nodes after the head's conv ``branches`` (decode and NMS), kept in float."""
    layers = _layers(model)
    head = max((x[0] for x in layers if x), default=-1)
    keep_float = []
    for node, layer in zip(model.graph.node, layers):
        in_head = layer is not None and layer[0] == head
        if layer is None or (in_head and not layer[1].startswith(branches)):
            keep_float.append(node.name)
    return keep_float


def layer_nodes(model: onnx.ModelProto, indices: tuple[int, ...]) -> list[str]:
    """Names of the nodes of the given model layers (``model.<i>``)."""
    return [n.name for n, layer in zip(model.graph.node, _layers(model))
            if layer is not None and layer[0] in indices]  # fmt: skip


class _CalibrationReader:
    """Feeds letterboxed calibration images one at a time (``CalibrationDataReader`` API)."""

    def __init__(self, images: list[Path], imgsz: tuple[int, int], input_name: str) -> None:
        self.images, self.imgsz, self.input_name = images, imgsz, input_name
        self._iter: Iterator[Path] = iter(images)

    def get_next(self) -> dict[str, np.ndarray] | None:
        path = next(self._iter, None)
        if path is None:
            return None
        rgb = read_image(path, rgb=True)
        boxed, _, _, _ = letterbox(rgb, self.imgsz)  # as OnnxDetector.preprocess
        blob = boxed.transpose(2, 0, 1)[None].astype(np.float32) / 255
        return {self.input_name: np.ascontiguousarray(blob)}

    def rewind(self) -> None:
        self._iter = iter(self.images)


def _toposort(graph: onnx.GraphProto) -> None:
    """Reorder ``graph.node`` so that every input is produced before it is read (Kahn)."""
    ready = {i.name for i in graph.input} | {t.name for t in graph.initializer} | {""}
    pending, ordered = list(graph.node), []
    while pending:
        rest = []
        for node in pending:
            (ordered if all(i in ready for i in node.input) else rest).append(node)
            if ordered and ordered[-1] is node:
                ready.update(node.output)
        if len(rest) == len(pending):
            raise ExportError(f"graph has a cycle or a missing input near node {rest[0].name!r}")
        pending = rest
    del graph.node[:]
    graph.node.extend(ordered)


@contextlib.contextmanager
def _replacing(out: str | Path) -> Iterator[Path]:
    """A temporary path beside ``out``, moved onto ``out`` when the block succeeds and removed
    when it fails: a failed conversion never leaves a half-written model or destroys the last
    good one."""
    out = Path(out)
    tmp = out.with_name(f".{out.stem}.partial{out.suffix or '.onnx'}")
    try:
        yield tmp
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)


def calibration_images(calib: str | Path, n_images: int) -> list[Path]:
    """The first ``n_images`` readable images of ``calib`` (recursive, sorted by path).

    Each unreadable one is skipped with a ``warning:`` line on stderr naming it.

    Raises:
        ExportError: ``calib`` is missing, holds no image, or none of its images can be read.
    """
    try:
        files = find_images(calib, recursive=True)
    except FileNotFoundError as err:
        raise ExportError(f"calibration images: {err}") from None
    good: list[Path] = []
    bad: list[str] = []
    for path in files:
        if len(good) == n_images:
            break
        try:
            read_image(path)
        except ImageError as err:
            bad.append(str(err))
            continue
        good.append(path)
    if not good:
        raise ExportError(f"{calib}: no readable calibration image ({len(bad)} unreadable; "
                          f"first: {bad[0]})")  # fmt: skip
    for reason in bad:
        print(f"warning: skipped calibration image {reason}", file=sys.stderr)
    return good


def convert_fp16(fp32: str | Path, out: str | Path) -> Path:
    """Float16 weights and compute, float32 input/output; the head decode stays float32.

    (ONNX Runtime's CPU provider runs few float16 kernels, so on CPU this is mostly a smaller
    file; it is meant for GPU providers.)
    """
    from onnxruntime.transformers.float16 import convert_float_to_float16

    proto = onnx.load(str(fp32))
    keep_float = decode_nodes(proto, head_branches(read_metadata(fp32)))
    half = convert_float_to_float16(proto, keep_io_types=True, node_block_list=keep_float)
    _toposort(half.graph)  # the converter appends its Cast nodes at the end
    props = {p.key: p.value for p in proto.metadata_props}
    props.update(half="true")
    with _replacing(out) as tmp:
        onnx.save(half, str(tmp))
        write_metadata(tmp, props)
        onnx.checker.check_model(str(tmp))
    return Path(out)


def quantize_int8(
    fp32: str | Path,
    out: str | Path,
    calib: str | Path,
    n_images: int = 64,
    per_channel: bool = True,
    keep_decode_float: bool = True,
    float_layers: tuple[int, ...] = FLOAT_LAYERS,
    method: str = "minmax",
) -> Path:
    """Quantise an exported float32 model to INT8 (QDQ) with calibration images.

    Args:
        fp32: Float32 ``.onnx`` written by :func:`fruitnet.export.onnx_export.export_onnx`.
        out: INT8 ``.onnx`` to write.
        calib: Folder of calibration images (:func:`calibration_images`).
        n_images: Calibration images used (the first ``n_images`` readable ones, sorted by path).
        per_channel: Per-output-channel weight scales.
        keep_decode_float: Leave the head's decode and NMS in float (module docstring).
        float_layers: Model layers kept in float: by default the two stem convolutions, whose
            full-resolution maps with 3–32 channels run slower in int8 than in float (and
            quantising the raw image costs accuracy); every other layer is int8.
        method: Calibration: ``minmax``, ``entropy`` or ``percentile``.

    Returns:
        ``out``, with the float model's metadata plus ``int8: true``; written under a temporary
        name and moved into place once checked (a failure keeps a previous ``out``).

    Raises:
        ExportError: Unusable calibration images (:func:`calibration_images`), an unknown
            ``method``, or ``n_images`` below 1.
    """
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    methods = {
        "minmax": CalibrationMethod.MinMax,
        "entropy": CalibrationMethod.Entropy,
        "percentile": CalibrationMethod.Percentile,
    }
    if method not in methods:
        raise ExportError(f"unknown calibration method {method!r}; use {', '.join(methods)}")
    if isinstance(n_images, bool) or not isinstance(n_images, int) or n_images < 1:
        raise ExportError(f"calib_images must be a positive integer, got {n_images!r}")
    meta = read_metadata(fp32)
    images = calibration_images(calib, n_images)
    imgsz = (int(meta["imgsz"][0]), int(meta["imgsz"][-1]))
    out = Path(out)
    with tempfile.TemporaryDirectory() as tmp, _replacing(out) as partial:
        prepared = Path(tmp) / "prepared.onnx"
        quant_pre_process(str(fp32), str(prepared), skip_symbolic_shape=True)
        proto = onnx.load(str(prepared))
        input_name = proto.graph.input[0].name
        exclude = (
            decode_nodes(proto, head_branches(meta)) if keep_decode_float else []
        ) + layer_nodes(proto, tuple(float_layers))
        quantize_static(
            str(prepared),
            str(partial),
            _CalibrationReader(images, imgsz, input_name),
            quant_format=QuantFormat.QDQ,
            per_channel=per_channel,
            activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            nodes_to_exclude=exclude,
            calibrate_method=methods[method],
        )
        props = {p.key: p.value for p in onnx.load(str(fp32)).metadata_props}
        props.update(int8="true", calib_images=str(len(images)), calib_method=method)
        write_metadata(partial, props)
        onnx.checker.check_model(str(partial))
    return out
