"""ONNX export of fruitnet detectors (REFERENCE §7).

The exported graph is the fused (Conv+BN folded) model in eval mode, traced with the TorchScript
exporter (``torch.onnx.export(..., dynamo=False)``):

* input ``images`` ``[B, 3, H, W]``, float32 in ``[0, 1]`` (RGB, letterboxed);
* output ``output0``: the head's decoded predictions (``[B, 4 + nc, A]`` for anchor-free heads,
  ``[B, A, 5 + nc]`` for the YOLOv5 anchor head), or with ``nms=True`` the final detections
  ``[B, max_det, 6]`` = ``x1, y1, x2, y2, score, class`` (:mod:`fruitnet.engine.export_nms`);
* ``dynamic=True`` makes batch, height and width dynamic (``H``, ``W`` multiples of the stride);
* ``metadata_props``: ``names`` (JSON), ``stride``, ``strides``, ``imgsz`` (JSON ``[h, w]``),
  ``task``, ``output_format``, ``head_output_format``, ``nms`` (+ ``conf``, ``iou``, ``max_det``),
  ``dynamic``, ``batch``, ``half``, ``int8``, ``fruitnet_version``, ``source``.

``onnx.checker`` validates every file written. FP16 conversion and INT8 static quantisation of
the exported float32 graph live in :mod:`fruitnet.deploy.quantize`.

Example:
    >>> from fruitnet.engine.export import export
    >>> path = export("yolov8n.yaml", out="/tmp/yolov8n.onnx", imgsz=320)  # doctest: +SKIP
"""

from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import onnx
import torch
import torch.nn as nn

from fruitnet.engine.export_nms import NMS_OUTPUT_FORMAT, NMSWrapper

DEFAULT_OPSET = 17
INPUT_NAME = "images"
OUTPUT_NAME = "output0"


class ExportError(ValueError):
    """Export input that cannot be used (missing weights, bad sizes, failed checks)."""


@dataclass
class LoadedModel:
    """A model ready for export or benchmarking and where it came from.

    Attributes:
        model: The detection model (float32, eval).
        source: The weights path or config name it was made from.
        is_checkpoint: True for trained weights, False for a randomly initialised config.
        imgsz: Training image size stored in the checkpoint (None for a config).
    """

    model: nn.Module
    source: str
    is_checkpoint: bool
    imgsz: int | None = None


def is_model_config(source: str | Path) -> bool:
    """True if ``source`` names a model YAML (``yolov8n.yaml`` or a path ending in .yaml/.yml)."""
    return str(source).lower().endswith((".yaml", ".yml"))


def load_model(source: str | Path, nc: int | None = None) -> LoadedModel:
    """Load a fruitnet checkpoint, or build a model config (random init) for parity checks.

    Args:
        source: A fruitnet ``.pt`` checkpoint, or a model YAML name/path (``yolov8n.yaml``).
        nc: Number of classes for a config (ignored for checkpoints).

    Raises:
        ExportError: Missing file or a file that is not a fruitnet checkpoint.
    """
    from fruitnet.builder import build_model
    from fruitnet.engine.checkpoint import CheckpointError, load_checkpoint, model_from_checkpoint

    if is_model_config(source):
        return LoadedModel(build_model(str(source), nc=nc).eval(), str(source), False)
    try:
        data = load_checkpoint(source)
        model = model_from_checkpoint(data)
    except CheckpointError as err:
        raise ExportError(str(err)) from None
    imgsz = data.get("imgsz")
    return LoadedModel(model, str(source), True, int(imgsz) if imgsz else None)


def _imgsz_pair(imgsz: int | tuple[int, int] | list[int], stride: int) -> tuple[int, int]:
    h, w = (imgsz, imgsz) if isinstance(imgsz, int) else (int(imgsz[0]), int(imgsz[-1]))
    if h % stride or w % stride or h <= 0 or w <= 0:
        raise ExportError(f"imgsz {h}x{w} must be positive multiples of the model stride {stride}")
    return h, w


def build_metadata(model: nn.Module, imgsz: tuple[int, int], **extra: Any) -> dict[str, str]:
    """The ``metadata_props`` strings written into an exported model."""
    from fruitnet import __version__

    strides = [int(s) for s in model.stride.tolist()]
    meta = {
        "task": "detect",
        "names": json.dumps({int(k): v for k, v in model.names.items()}),
        "nc": str(len(model.names)),
        "stride": str(max(strides)),
        "strides": json.dumps(strides),
        "imgsz": json.dumps(list(imgsz)),
        "head_output_format": model.head.output_format,
        "output_format": model.head.output_format,
        "fruitnet_version": __version__,
    }
    for key, value in extra.items():
        meta[key] = json.dumps(value) if isinstance(value, (bool, list, dict)) else str(value)
    return meta


def write_metadata(path: str | Path, metadata: dict[str, str]) -> None:
    """Replace an ONNX file's ``metadata_props`` with ``metadata`` (keeps other model fields)."""
    proto = onnx.load(str(path))
    del proto.metadata_props[:]
    for key, value in metadata.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.save(proto, str(path))


def read_metadata(path: str | Path) -> dict[str, Any]:
    """An exported model's metadata with JSON values decoded (``names`` keys as ints).

    Raises:
        ExportError: The file has no fruitnet metadata (``names``/``imgsz`` missing).
    """
    proto = onnx.load(str(path), load_external_data=False)
    return parse_metadata({p.key: p.value for p in proto.metadata_props}, str(path))


def parse_metadata(props: dict[str, str], where: str = "model") -> dict[str, Any]:
    """Decode ``metadata_props`` strings (as returned by onnx or onnxruntime)."""
    if "names" not in props or "imgsz" not in props:
        raise ExportError(
            f"{where}: no fruitnet metadata (names, imgsz); export it with tools/export.py"
        )
    out: dict[str, Any] = {}
    for key, value in props.items():
        try:
            out[key] = json.loads(value)
        except (json.JSONDecodeError, TypeError):
            out[key] = value
    out["names"] = {int(k): str(v) for k, v in out["names"].items()}
    for key in ("nms", "dynamic", "half", "int8"):
        out[key] = bool(out.get(key, False))
    return out


class ExportDFL(nn.Module):
    """:class:`~fruitnet.heads.dfl.DFL` with its softmax on the last axis (same result).

    The training DFL takes the softmax over the bins on axis 1 of ``[B, bins, 4, A]``; ONNX
    Runtime runs a softmax that is not on the last axis as transpose → softmax → transpose, about
    15 % of a yolov8n inference on CPU. Here the bins are moved last once and the expectation is a
    matmul with the same frozen bin values.
    """

    def __init__(self, dfl: nn.Module) -> None:
        super().__init__()
        self.reg_max = int(dfl.reg_max)
        self.register_buffer("bins", dfl.conv.weight.detach().reshape(self.reg_max, 1).clone())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, _, a = x.shape
        probs = x.view(b, 4, self.reg_max, a).transpose(2, 3).softmax(3)  # [B, 4, A, bins]
        return (probs @ self.bins).view(b, 4, a)


def prepare_for_export(model: nn.Module) -> nn.Module:
    """``model`` fused in place, float32, eval, no gradients; its DFL as :class:`ExportDFL`."""
    from fruitnet.heads.dfl import DFL

    model = model.float().eval()
    if hasattr(model, "fuse"):
        model.fuse()
    for module in model.modules():
        if isinstance(getattr(module, "dfl", None), DFL):
            module.dfl = ExportDFL(module.dfl)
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
    conf: float = 0.25,
    iou: float = 0.7,
    max_det: int = 300,
    source: str = "",
) -> Path:
    """Export a detection model to ONNX, check it and write its metadata.

    Args:
        model: A :class:`~fruitnet.model.DetectionModel` (fused in place).
        out: Output ``.onnx`` path.
        imgsz: Input size ``H`` (= ``W``) or ``(H, W)`` used for tracing and stored in metadata.
        batch: Batch size traced (static unless ``dynamic``).
        dynamic: Dynamic batch/height/width axes.
        nms: Append in-graph NMS (output ``[B, max_det, 6]``).
        opset: ONNX opset (17–18 recommended).
        conf: NMS score threshold (``nms`` only).
        iou: NMS IoU threshold (``nms`` only).
        max_det: Detections per image (``nms`` only).
        source: Where the weights came from (stored in metadata).

    Returns:
        The written path.
    """
    stride = int(max(model.stride.tolist()))
    h, w = _imgsz_pair(imgsz, stride)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    model = prepare_for_export(model)
    output_format = model.head.output_format
    graph: nn.Module = NMSWrapper(model, output_format, conf, iou, max_det) if nms else model
    # A dynamic graph does not depend on the traced size: trace small (much faster on CPU).
    trace_hw = (2 * stride, 2 * stride) if dynamic else (h, w)
    dummy = torch.zeros(batch, 3, *trace_hw)
    dynamic_axes = None
    if dynamic:
        dynamic_axes = {INPUT_NAME: {0: "batch", 2: "height", 3: "width"}}
        if nms:
            dynamic_axes[OUTPUT_NAME] = {0: "batch"}
        elif output_format == "xywh_cls":
            dynamic_axes[OUTPUT_NAME] = {0: "batch", 2: "anchors"}
        else:
            dynamic_axes[OUTPUT_NAME] = {0: "batch", 1: "anchors"}
    # Written under a temporary name and renamed once checked: a failed export never leaves a
    # half-written model where a robot would load it.
    tmp = out.with_name(f".{out.name}.tmp")
    extra: dict[str, Any] = {"batch": batch, "dynamic": dynamic, "half": False, "int8": False,
                             "nms": nms, "opset": opset, "source": source}  # fmt: skip
    if nms:
        extra.update(output_format=NMS_OUTPUT_FORMAT, conf=conf, iou=iou, max_det=max_det)
    try:
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # tracer warnings about shape-derived Python values
            torch.onnx.export(graph, dummy, str(tmp), input_names=[INPUT_NAME],
                              output_names=[OUTPUT_NAME], opset_version=opset,
                              dynamic_axes=dynamic_axes, do_constant_folding=True,
                              dynamo=False)  # fmt: skip
        write_metadata(tmp, build_metadata(model, (h, w), **extra))
        onnx.checker.check_model(str(tmp))
    except BaseException as err:
        tmp.unlink(missing_ok=True)
        if isinstance(err, onnx.checker.ValidationError):
            raise ExportError(f"{out}: exported model fails onnx.checker: {err}") from None
        raise
    os.replace(tmp, out)
    return out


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
    conf: float = 0.25,
    iou: float = 0.7,
    max_det: int = 300,
    nc: int | None = None,
) -> Path:
    """Export weights (or a model config, random init) to ONNX; see :func:`export_onnx`.

    With ``half`` or ``int8`` the float32 graph is exported first (``<stem>.fp32.onnx`` beside
    the output) and converted (:func:`fruitnet.deploy.quantize.convert_fp16`) or statically
    quantised from the images in ``calib`` (:func:`fruitnet.deploy.quantize.quantize_int8`).

    Args:
        source: Checkpoint path or model YAML.
        out: Output path (default :func:`default_output`).
        imgsz: Input size (default: the checkpoint's training size, else 640).
        batch: Traced batch size.
        dynamic: Dynamic batch/height/width.
        nms: In-graph NMS.
        half: Float16 weights and compute (input/output stay float32; decode in float32).
        int8: INT8 static quantisation (needs ``calib``).
        calib: Folder of calibration images (searched recursively).
        calib_images: Number of calibration images used.
        opset: ONNX opset.
        conf: NMS score threshold.
        iou: NMS IoU threshold.
        max_det: Detections per image with NMS.
        nc: Classes for a config source.

    Returns:
        Path of the written ``.onnx``.
    """
    if int8 and half:
        raise ExportError("choose one of --half and --int8")
    if int8 and not calib:
        raise ExportError("--int8 needs --calib DIR (a folder of calibration images)")
    loaded = load_model(source, nc=nc)
    size = imgsz or loaded.imgsz or 640
    suffix = "_int8" if int8 else ("_fp16" if half else "")
    out = Path(out) if out else default_output(source, suffix)
    fp32 = out.with_name(out.stem + ".fp32.onnx") if (int8 or half) else out
    export_onnx(
        loaded.model, fp32, imgsz=size, batch=batch, dynamic=dynamic, nms=nms, opset=opset,
        conf=conf, iou=iou, max_det=max_det, source=str(source),
    )  # fmt: skip
    if not (int8 or half):
        return out
    from fruitnet.deploy.quantize import convert_fp16, quantize_int8

    if half:
        return convert_fp16(fp32, out)
    return quantize_int8(fp32, out, calib, n_images=calib_images)
