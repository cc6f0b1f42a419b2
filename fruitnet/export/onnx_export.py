"""ONNX export of fruitnet detectors (Ultralytics-compatible names; see ``docs/reference.md``).

The exported graph is the fused (Conv+BN folded) model in eval mode, traced with the TorchScript
exporter (``torch.onnx.export(..., dynamo=False)``):

* input ``images`` ``[B, 3, H, W]``, float32 in ``[0, 1]`` (RGB, letterboxed);
* output ``output0``: the head's decoded predictions (``[B, 4 + nc, A]`` for anchor-free heads,
  ``[B, A, 5 + nc]`` for the YOLOv5 anchor head), or with ``nms=True`` the final detections
  ``[B, max_det, 6]`` = ``x1, y1, x2, y2, score, class`` (:mod:`fruitnet.export.nms_graph`);
* an NMS-free head (``head.nms_free``, e.g. ``v10Detect``) outputs its own ``[B, max_det, 6]``
  rows (``x1, y1, x2, y2, score, class``, top-k in the graph, no NonMaxSuppression); ``nms=True``
  is ignored with a warning;
* a mask head (``head.mask_count`` > 0, e.g. ``Segment``) adds two outputs: ``coeffs``
  ``[B, K, A]`` (``K = mask_count · nm`` mask coefficients per anchor, visible then amodal) and
  ``protos`` ``[B, nm, Hp, Wp]`` (the prototypes, stride 4); with ``nms=True`` the coefficients
  of each kept detection are appended to its row (``[B, max_det, 6 + K]``) and the outputs are
  ``output0``, ``protos``. Masks are assembled outside the graph (they depend on each image's
  original size): :class:`fruitnet.inference.onnx_runtime.OnnxDetector` does it;
* ``dynamic=True`` makes batch, height and width dynamic (``H``, ``W`` multiples of the stride);
* ``metadata_props``: ``names`` (JSON), ``stride``, ``strides``, ``imgsz`` (JSON ``[h, w]``),
  ``task`` (``detect`` or ``segment``), ``mask_count``, ``nm``, ``output_format``,
  ``head_output_format``, ``nms`` (+ ``conf``, ``iou``, ``max_det``),
  ``dynamic``, ``batch``, ``half``, ``int8``, ``fruitnet_version``, ``source``.

``onnx.checker`` validates every file written. FP16 conversion and INT8 static quantisation of
the exported float32 graph live in :mod:`fruitnet.export.quantize`.

Example:
    >>> from fruitnet.export.onnx_export import export
    >>> path = export("yolov8n.yaml", out="/tmp/yolov8n.onnx", imgsz=320)  # doctest: +SKIP
"""

from __future__ import annotations

import contextlib
import numbers
import os
import warnings
from pathlib import Path
from typing import Any

import onnx
import torch
import torch.nn as nn

from fruitnet.config import check_imgsz, check_thresholds, fill_defaults
from fruitnet.errors import CheckpointError, ConfigError, ExportError
from fruitnet.export.metadata import build_metadata, write_metadata
from fruitnet.export.nms_graph import NMS_OUTPUT_FORMAT, NMSWrapper
from fruitnet.export.quantize import convert_fp16, quantize_int8
from fruitnet.heads.base import Head
from fruitnet.models.checkpoint import is_model_config, load_model
from fruitnet.models.model import DetectionModel

DEFAULT_OPSET = 17
#: Opsets the TorchScript exporter (``dynamo=False``) writes and ONNX Runtime runs for every
#: shipped model: 11 is the first whose NonMaxSuppression ONNX Runtime runs (at 10 it crashes the
#: process), 20 the TorchScript exporter's last (``torch.onnx._constants``).
MIN_OPSET, MAX_OPSET = 11, 20
#: INT8 needs per-channel ``DequantizeLinear`` (its ``axis`` attribute), which opset 13 added.
MIN_INT8_OPSET = 13
INPUT_NAME = "images"
OUTPUT_NAME = "output0"
COEFFS_NAME, PROTOS_NAME = "coeffs", "protos"


def output_names(head: nn.Module, nms: bool) -> list[str]:
    """The graph's output names: ``output0``, plus ``coeffs`` (not with NMS: they are in the
    rows) and ``protos`` for a mask head."""
    if not getattr(head, "mask_count", 0):
        return [OUTPUT_NAME]
    return [OUTPUT_NAME, PROTOS_NAME] if nms else [OUTPUT_NAME, COEFFS_NAME, PROTOS_NAME]


def _dynamic_axes(head: nn.Module, nms: bool) -> dict[str, dict[int, str]]:
    """Dynamic batch/height/width of the input and the matching axes of every output."""
    axes = {INPUT_NAME: {0: "batch", 2: "height", 3: "width"},
            OUTPUT_NAME: ({0: "batch"} if nms or head.nms_free
                          else {0: "batch", head.anchor_axis: "anchors"}),
            COEFFS_NAME: {0: "batch", 2: "anchors"},
            PROTOS_NAME: {0: "batch", 2: "proto_height", 3: "proto_width"}}  # fmt: skip
    return {name: axes[name] for name in (INPUT_NAME, *output_names(head, nms))}


def _sides(imgsz: Any) -> tuple[Any, Any]:
    """``(H, W)`` of ``imgsz`` (``H`` or ``(H, W)``), each checked by :func:`check_imgsz`."""
    if isinstance(imgsz, (tuple, list)):
        if len(imgsz) not in (1, 2):
            raise ConfigError(f"imgsz takes H or (H, W), got {imgsz!r}")
        pair = (imgsz[0], imgsz[-1])
    else:
        pair = (imgsz, imgsz)
    ints = [int(s) if isinstance(s, numbers.Integral) and not isinstance(s, bool) else s
            for s in pair]  # fmt: skip
    return check_imgsz(ints[0], 1, "imgsz"), check_imgsz(ints[1], 1, "imgsz")


def _imgsz_pair(imgsz: int | tuple[int, int] | list[int], stride: int) -> tuple[int, int]:
    h, w = _sides(imgsz)
    if h % stride or w % stride:
        raise ExportError(f"imgsz {h}x{w} must be multiples of the model stride {stride}")
    return h, w


def _positive(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ExportError(f"{name} must be a positive integer, got {value!r}")


def check_options(
    *,
    opset: int = DEFAULT_OPSET,
    batch: int = 1,
    imgsz: Any = None,
    conf: float | None = None,
    iou: float | None = None,
    max_det: int | None = None,
    int8: bool = False,
    calib_images: int | None = None,
) -> None:
    """Refuse export settings that cannot give a working model, before any work is done.

    Raises:
        ExportError: An opset outside :data:`MIN_OPSET`–:data:`MAX_OPSET` (for ``int8`` from
            :data:`MIN_INT8_OPSET`), or a ``batch`` / ``calib_images`` below 1.
        ConfigError: ``conf`` / ``iou`` not in ``[0, 1]``, ``max_det`` below 1, or an ``imgsz``
            side not an integer in ``[1, 8192]``.
    """
    if isinstance(opset, bool) or not isinstance(opset, int) or not MIN_OPSET <= opset <= MAX_OPSET:
        raise ExportError(f"opset {opset!r} is not supported; use {MIN_OPSET} to {MAX_OPSET} "
                          f"(default {DEFAULT_OPSET})")  # fmt: skip
    if int8 and opset < MIN_INT8_OPSET:
        raise ExportError(f"--int8 needs opset {MIN_INT8_OPSET} or later (per-channel "
                          f"quantisation), got {opset}")  # fmt: skip
    _positive("batch", batch)
    if calib_images is not None:
        _positive("calib_images", calib_images)
    check_thresholds("export", conf=conf, iou=iou, max_det=max_det)
    if imgsz is not None:
        _sides(imgsz)


def check_output(out: str | Path, create: bool = False) -> Path:
    """``out`` as a path a new file can be written to (with ``create``, its folder is made and
    a file is written there and removed, to be sure).

    Raises:
        ExportError: ``out`` is a folder, lies under a regular file, or cannot be written.
    """
    out = Path(out)
    if out.is_dir():
        raise ExportError(f"{out}: is a folder; give the .onnx file to write")
    existing = next((p for p in out.parents if p.exists()), Path("."))
    if not existing.is_dir():
        raise ExportError(f"{out}: cannot write the exported model: {existing} is a file, not a "
                          "folder")  # fmt: skip
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ExportError(f"{out}: cannot write the exported model: {existing} is read-only")
    if create:
        probe = out.with_name(f".{out.name}.probe")
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            probe.touch()
            probe.unlink()
        except OSError as err:
            raise ExportError(
                f"{out}: cannot write the exported model ({err.strerror or type(err).__name__})"
            ) from None
    return out


def prepare_for_export(model: nn.Module) -> nn.Module:
    """``model`` float32, eval, no gradients, fused in place (a :class:`DetectionModel`), and
    its head's export hook applied (:meth:`fruitnet.heads.base.Head.prepare_export`)."""
    model = model.float().eval()
    if isinstance(model, DetectionModel):
        model.fuse()
    for module in model.modules():
        if isinstance(module, Head):
            module.prepare_export()
    for p in model.parameters():
        p.requires_grad_(False)
    return model


def export_onnx(
    model: nn.Module,
    out: str | Path,
    *,
    imgsz: int | tuple[int, int] = 640,
    batch: int = 1,
    dynamic: bool = False,
    nms: bool = False,
    opset: int = DEFAULT_OPSET,
    conf: float | None = None,
    iou: float | None = None,
    max_det: int | None = None,
    source: str = "",
) -> Path:
    """Export a detection model to ONNX, check it and write its metadata.

    Args:
        model: A :class:`~fruitnet.models.model.DetectionModel` (fused in place).
        out: Output ``.onnx`` path.
        imgsz: Input size ``H`` (= ``W``) or ``(H, W)`` used for tracing and stored in metadata.
        batch: Batch size traced (static unless ``dynamic``).
        dynamic: Dynamic batch/height/width axes.
        nms: Append in-graph NMS (output ``[B, max_det, 6]``; ``6 + K`` with the mask
            coefficients of a mask head, whose prototypes are a second output).
        opset: ONNX opset, :data:`MIN_OPSET` to :data:`MAX_OPSET` (default 17).
        conf: NMS score threshold (``nms`` only; default ``predict.conf`` of the defaults).
        iou: NMS IoU threshold (``nms`` only; default ``predict.iou``).
        max_det: Detections per image (``nms`` only; default ``predict.max_det``).
        source: Where the weights came from (stored in metadata).

    Returns:
        The written path.

    Raises:
        ExportError: A setting :func:`check_options` refuses, an ``imgsz`` that is not a multiple
            of the stride, an output :func:`check_output` refuses, or a graph that fails
            ``onnx.checker`` (a previous file at ``out`` is kept).
        ConfigError: A threshold or size :func:`check_options` refuses.
    """
    conf, iou, max_det = fill_defaults("predict", conf=conf, iou=iou, max_det=max_det)
    check_options(opset=opset, batch=batch, conf=conf, iou=iou, max_det=max_det)
    if nms and model.head.nms_free:  # its graph already ends in the detections (top-k, no NMS)
        warnings.warn(
            f"{type(model.head).__name__} is NMS-free: nms=True is ignored (the graph "
            "outputs its [B, max_det, 6] detections without an NMS)",
            stacklevel=2,
        )
        nms = False
    stride = int(max(model.stride.tolist()))
    h, w = _imgsz_pair(imgsz, stride)
    out = check_output(out, create=True)
    model = prepare_for_export(model)
    graph: nn.Module = NMSWrapper(model, conf, iou, max_det) if nms else model
    # A dynamic graph does not depend on the traced size: trace small (much faster on CPU).
    trace_hw = (2 * stride, 2 * stride) if dynamic else (h, w)
    dummy = torch.zeros(batch, 3, *trace_hw)
    dynamic_axes = _dynamic_axes(model.head, nms) if dynamic else None
    extra: dict[str, Any] = {"batch": batch, "dynamic": dynamic, "half": False, "int8": False,
                             "nms": nms, "opset": opset, "source": source}  # fmt: skip
    if nms:
        extra.update(output_format=NMS_OUTPUT_FORMAT, conf=conf, iou=iou, max_det=max_det)
    elif model.head.nms_free:
        extra.update(max_det=int(model.head.max_det))
    return trace_to_onnx(
        graph, dummy, out, output_names=output_names(model.head, nms), opset=opset,
        dynamic_axes=dynamic_axes, metadata=build_metadata(model, (h, w), **extra),
    )  # fmt: skip


def trace_to_onnx(
    graph: nn.Module,
    dummy: torch.Tensor,
    out: Path,
    *,
    output_names: list[str],
    opset: int,
    dynamic_axes: dict[str, dict[int, str]] | None,
    metadata: dict[str, Any],
) -> Path:
    """Trace ``graph`` on ``dummy`` to ``out`` with ``metadata``, checked by ``onnx.checker``.

    Written under a temporary name and renamed once checked: a failed export never leaves a
    half-written model where a robot would load it (and keeps the previous one).
    """
    tmp = out.with_name(f".{out.name}.tmp")
    try:
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # tracer warnings about shape-derived Python values
            torch.onnx.export(graph, dummy, str(tmp), input_names=[INPUT_NAME],
                              output_names=output_names, opset_version=opset,
                              dynamic_axes=dynamic_axes, do_constant_folding=True,
                              dynamo=False)  # fmt: skip
        write_metadata(tmp, metadata)
        onnx.checker.check_model(str(tmp))
    except BaseException as err:
        tmp.unlink(missing_ok=True)
        if isinstance(err, onnx.checker.ValidationError):
            raise ExportError(f"{out}: exported model fails onnx.checker: {err}") from None
        raise
    os.replace(tmp, out)
    return out


def _checkpoint_task(source: str | Path) -> str | None:
    """The ``task`` entry of a checkpoint file (read safely), or ``None``."""
    try:
        data = torch.load(source, map_location="cpu", weights_only=True)
    except Exception:  # noqa: BLE001 (only asked after load_model refused the file)
        return None
    return data.get("task") if isinstance(data, dict) else None


def default_output(source: str | Path, suffix: str = "") -> Path:
    """``W.onnx`` next to the weights (same stem); for a config, ``<stem>.onnx`` in the cwd."""
    path = Path(source)
    stem = path.stem + suffix
    return Path(stem + ".onnx") if is_model_config(source) else path.with_name(stem + ".onnx")


def export(
    source: str | Path,
    *,
    out: str | Path | None = None,
    imgsz: int | tuple[int, int] | None = None,
    batch: int = 1,
    dynamic: bool = False,
    nms: bool = False,
    half: bool = False,
    int8: bool = False,
    calib: str | Path | None = None,
    calib_images: int = 64,
    opset: int = DEFAULT_OPSET,
    conf: float | None = None,
    iou: float | None = None,
    max_det: int | None = None,
    nc: int | None = None,
) -> Path:
    """Export weights (or a model config, random init) to ONNX; see :func:`export_onnx`.

    With ``half`` or ``int8`` the float32 graph is exported first (``<stem>.fp32.onnx`` beside
    the output) and converted (:func:`fruitnet.export.quantize.convert_fp16`) or statically
    quantised from the images in ``calib`` (:func:`fruitnet.export.quantize.quantize_int8`).
    Both are written under temporary names and moved into place once the conversion succeeded: a
    failed conversion leaves neither behind and keeps the files of a previous export.

    Args:
        source: Checkpoint path or model YAML.
        out: Output path (default :func:`default_output`).
        imgsz: Input size (default: the checkpoint's training size, else 640).
        batch: Traced batch size.
        dynamic: Dynamic batch/height/width.
        nms: In-graph NMS.
        half: Float16 weights and compute (input/output stay float32; decode in float32).
        int8: INT8 static quantisation (needs ``calib``).
        calib: Folder of calibration images (searched recursively; unreadable ones are skipped
            with a warning).
        calib_images: Number of calibration images used (readable ones).
        opset: ONNX opset.
        conf: NMS score threshold.
        iou: NMS IoU threshold.
        max_det: Detections per image with NMS.
        nc: Classes for a config source.

    Returns:
        Path of the written ``.onnx``.

    Raises:
        ExportError: Bad settings or output (:func:`export_onnx`), unusable calibration images.
        ConfigError: A threshold or size :func:`check_options` refuses.
    """
    if int8 and half:
        raise ExportError("choose one of --half and --int8")
    if int8 and not calib:
        raise ExportError("--int8 needs --calib DIR (a folder of calibration images)")
    check_options(opset=opset, batch=batch, imgsz=imgsz, conf=conf, iou=iou, max_det=max_det,
                  int8=int8, calib_images=calib_images if int8 else None)  # fmt: skip
    suffix = "_int8" if int8 else ("_fp16" if half else "")
    out = check_output(out if out else default_output(source, suffix))
    try:
        loaded = load_model(source, nc=nc)
    except CheckpointError:
        if _checkpoint_task(source) == "direction":  # its model_yaml is not a detector's
            raise ExportError(
                f"{source}: a direction-model checkpoint; export it with `fruitnet "
                "export --weights` or fruitnet.active.direction_export"
            ) from None
        raise
    size = imgsz if imgsz is not None else (loaded.imgsz or 640)
    options = dict(imgsz=size, batch=batch, dynamic=dynamic, nms=nms, opset=opset, conf=conf,
                   iou=iou, max_det=max_det, source=str(source))  # fmt: skip
    new_folders = [p for p in out.parents if not p.exists()]  # deepest first
    fp32 = out.with_name(out.stem + ".fp32.onnx")
    partial = out.with_name(f".{out.stem}.fp32.partial.onnx")
    try:
        if not (int8 or half):
            return export_onnx(loaded.model, out, **options)
        export_onnx(loaded.model, partial, **options)
        if half:
            convert_fp16(partial, out)
        else:
            quantize_int8(partial, out, calib, n_images=calib_images)
        os.replace(partial, fp32)
        return out
    except BaseException:
        partial.unlink(missing_ok=True)
        for folder in new_folders:  # the folders made for this export, if it left them empty
            with contextlib.suppress(OSError):
                folder.rmdir()
        raise
