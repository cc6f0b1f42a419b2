"""OpenVINO IR export: fruitnet's ONNX export converted by OpenVINO, in f32, bf16 or INT8.

The IR is converted from the ONNX graph :func:`fruitnet.export.onnx_export.export_onnx` writes
(``ov.convert_model``), so both runtimes run the same graph: input ``images`` ``[B, 3, H, W]``,
outputs ``output0`` (+ ``coeffs``, ``protos`` for a mask head), optional in-graph NMS. It is saved
with float32 weights (``compress_to_fp16=False``) as ``<stem>.xml`` + ``<stem>.bin``, by default in
a ``<stem>_openvino_model/`` folder beside the weights (Ultralytics' layout).

Metadata: every ONNX ``metadata_props`` entry is written, as the same string, into the IR's
``rt_info`` section ``fruitnet`` (:data:`RT_INFO_SECTION`), plus ``precision`` (``f32``,
``bf16``, ``int8``) and ``openvino_version``; :func:`read_ir_metadata` decodes it with
:func:`fruitnet.export.metadata.parse_metadata`, so a reader gets the same dict as for the ONNX
file.

Precisions (:data:`PRECISIONS`):

* ``f32``: the converted graph as it is.
* ``bf16``: the same float32 IR; ``precision: bf16`` is an inference-precision hint that
  :class:`~fruitnet.inference.openvino_runtime.OpenVinoDetector` applies when it compiles the
  model (``INFERENCE_PRECISION_HINT``). A CPU without native bf16 (no ``BF16`` in OpenVINO's
  ``OPTIMIZATION_CAPABILITIES``, e.g. AVX2-only) runs it in f32; the export and the detector say
  so in a one-line warning (:func:`bf16_warning`).
* ``int8``: post-training quantisation by NNCF (``nncf.quantize``) on calibration images
  letterboxed as the predictor does. As for ONNX INT8 (:mod:`fruitnet.export.quantize`) the
  head's decode (DFL, anchor offsets, stride scaling, sigmoid, the final concat), any in-graph
  NMS and the two stem convolutions stay in float: the same ONNX nodes
  (:func:`~fruitnet.export.quantize.decode_nodes`,
  :func:`~fruitnet.export.quantize.layer_nodes`) are NNCF's ignored scope.

``openvino`` and ``nncf`` are imported only when an export runs (``pip install
'fruitnet[openvino]'``). A failed export leaves nothing behind: the IR is written in a temporary
folder beside the output and moved into place once saved; a previous export at the same path is
kept until then.

Example:
    >>> from fruitnet.export.openvino_export import export_openvino
    >>> xml = export_openvino("yolov8n.yaml", nc=1, imgsz=320)  # doctest: +SKIP
    >>> xml  # doctest: +SKIP
    PosixPath('yolov8n_openvino_model/yolov8n.xml')
"""

from __future__ import annotations

import contextlib
import functools
import logging
import os
import shutil
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import onnx

from fruitnet.data.images import read_image
from fruitnet.data.letterbox import letterbox
from fruitnet.errors import ConfigError, ExportError
from fruitnet.export.metadata import parse_metadata
from fruitnet.export.onnx_export import DEFAULT_OPSET, check_options, check_output, export
from fruitnet.export.quantize import (
    FLOAT_LAYERS,
    calibration_images,
    decode_nodes,
    head_branches,
    layer_nodes,
)
from fruitnet.models.checkpoint import is_model_config

PRECISIONS = ("f32", "bf16", "int8")
_ALIASES = {"fp32": "f32", "float32": "f32", "bfloat16": "bf16"}
#: NNCF presets: ``mixed`` = symmetric int8 weights, asymmetric (uint8-like) activations, as the
#: ONNX INT8 export's QInt8 weights / QUInt8 activations; ``performance`` = symmetric both.
PRESETS = ("mixed", "performance")
RT_INFO_SECTION = "fruitnet"
#: Where OpenVINO's ONNX frontend itself copies ``metadata_props`` (an IR converted outside
#: fruitnet, e.g. ``ovc best.onnx``, still has its metadata there).
FRONTEND_SECTION = "framework"
FOLDER_SUFFIX = "_openvino_model"


def openvino_module() -> Any:
    """``import openvino``, or an error saying how to install it."""
    try:
        import openvino
    except ImportError:
        raise ExportError(
            "OpenVINO is not installed; pip install 'fruitnet[openvino]' (openvino, nncf)"
        ) from None
    return openvino


def check_precision(precision: str) -> str:
    """``precision`` as one of :data:`PRECISIONS` (OpenVINO's names; any case, and torch's
    spellings ``fp32`` / ``float32`` / ``bfloat16`` accepted).

    Raises:
        ConfigError: Any other value (``fp16`` included: OpenVINO's CPU has no fp16 compute).
    """
    value = str(precision).strip().lower()
    value = _ALIASES.get(value, value)
    if value not in PRECISIONS:
        raise ConfigError(f"precision {precision!r} is not supported; use {', '.join(PRECISIONS)}")
    return value


def cpu_capabilities() -> list[str]:
    """OpenVINO's ``OPTIMIZATION_CAPABILITIES`` of the CPU device (``FP32``, ``INT8``, ``BF16``,
    ...)."""
    core = openvino_module().Core()
    return [str(c) for c in core.get_property("CPU", "OPTIMIZATION_CAPABILITIES")]


def bf16_warning() -> str | None:
    """A one-line warning when this CPU has no native bf16 (``None`` when it has)."""
    caps = cpu_capabilities()
    if "BF16" in caps:
        return None
    return (f"warning: this CPU has no native bf16 (OpenVINO OPTIMIZATION_CAPABILITIES: "
            f"{', '.join(caps)}); the bf16 hint runs in f32 here")  # fmt: skip


@functools.cache
def warn_bf16() -> None:
    """Print :func:`bf16_warning` on stderr, once per process (export and detector alike)."""
    if note := bf16_warning():
        print(note, file=sys.stderr)


def ir_path(out: str | Path) -> Path:
    """The ``.xml`` an output names: ``out`` itself, or ``<name>.xml`` inside a
    ``<name>_openvino_model`` folder.

    Raises:
        ExportError: ``out`` is neither (e.g. ``best.onnx``, or a plain folder).
    """
    out = Path(out)
    if out.suffix.lower() == ".xml":
        return out
    if out.name.endswith(FOLDER_SUFFIX) and len(out.name) > len(FOLDER_SUFFIX):
        return out / (out.name[: -len(FOLDER_SUFFIX)] + ".xml")
    raise ExportError(f"{out}: an OpenVINO export is written to a .xml file or a "
                      f"<name>{FOLDER_SUFFIX} folder")  # fmt: skip


def default_openvino_output(source: str | Path, suffix: str = "") -> Path:
    """``<stem>_openvino_model/<stem>.xml`` beside the weights; for a config, in the cwd."""
    path = Path(source)
    stem = path.stem + suffix
    folder = Path(stem + FOLDER_SUFFIX)
    return ir_path(folder if is_model_config(source) else path.with_name(folder.name))


def write_ir_metadata(model: Any, props: dict[str, str]) -> None:
    """Write ``props`` (ONNX ``metadata_props`` strings) into ``model``'s ``rt_info``."""
    for key, value in props.items():
        model.set_rt_info(str(value), [RT_INFO_SECTION, key])


def ir_metadata(model: Any, where: str = "model") -> dict[str, Any]:
    """The decoded fruitnet metadata of an OpenVINO model (``rt_info`` section ``fruitnet``,
    else the ONNX frontend's ``framework`` copy); see :func:`parse_metadata`.

    Raises:
        ExportError: The model carries no fruitnet metadata.
    """
    for section in (RT_INFO_SECTION, FRONTEND_SECTION):
        if model.has_rt_info([section, "names"]):
            info = model.get_rt_info()[section]
            return parse_metadata({k: v.astype(str) for k, v in info.items()}, where)
    return parse_metadata({}, where)


def read_ir_metadata(path: str | Path) -> dict[str, Any]:
    """The decoded metadata of an IR ``.xml`` (:func:`ir_metadata`)."""
    ov = openvino_module()
    return ir_metadata(ov.Core().read_model(str(path)), str(path))


def _calibration_input(path: Path, imgsz: tuple[int, int]) -> np.ndarray:
    """One calibration image as the network input, letterboxed as the predictor does (and as
    :mod:`fruitnet.export.quantize` feeds ONNX Runtime)."""
    boxed, _, _, _ = letterbox(read_image(path, rgb=True), imgsz)
    return np.ascontiguousarray(boxed.transpose(2, 0, 1)[None].astype(np.float32) / 255)


def float_scope(model: Any, proto: onnx.ModelProto, metadata: dict[str, Any],
                keep_decode_float: bool = True,
                float_layers: tuple[int, ...] = FLOAT_LAYERS) -> list[str]:  # fmt: skip
    """Names of the OpenVINO ops that INT8 leaves in float: those converted from the ONNX nodes
    :mod:`fruitnet.export.quantize` keeps float (OpenVINO names an op after its ONNX node, or
    ``<node>/<part>`` when one node becomes several, e.g. ``Conv/WithoutBiases``)."""
    keep = set(layer_nodes(proto, tuple(float_layers)))
    if keep_decode_float:
        keep.update(decode_nodes(proto, head_branches(metadata)))
    names = (op.get_friendly_name() for op in model.get_ops())
    return [n for n in names if n in keep or n.rpartition("/")[0] in keep]


@contextlib.contextmanager
def _quiet_logger(name: str, level: int = logging.ERROR) -> Iterator[None]:
    """Messages of logger ``name`` below ``level`` dropped inside the block."""
    logger = logging.getLogger(name)
    previous = logger.level
    logger.setLevel(level)
    try:
        yield
    finally:
        logger.setLevel(previous)


@contextlib.contextmanager
def _quiet_nncf() -> Iterator[None]:
    """NNCF's INFO lines off, its progress bars on stderr (stdout is the CLI's result), and no
    "No CUDA runtime" warning from the torch extension NNCF loads to detect its backend."""
    with _quiet_logger("nncf", logging.WARNING), _quiet_logger("torch.utils.cpp_extension"):
        with contextlib.redirect_stdout(sys.stderr):
            yield


def quantize_openvino(
    model: Any,
    proto: onnx.ModelProto,
    metadata: dict[str, Any],
    images: list[Path],
    preset: str = "mixed",
    keep_decode_float: bool = True,
    float_layers: tuple[int, ...] = FLOAT_LAYERS,
) -> Any:
    """INT8 post-training quantisation of a converted model with NNCF (module docstring).

    Args:
        model: The ``ov.Model`` converted from ``proto``.
        proto: The float32 ONNX graph it came from (names the float nodes).
        metadata: Its decoded metadata (head layout, ``imgsz``).
        images: Calibration image files (:func:`fruitnet.export.quantize.calibration_images`).
        preset: One of :data:`PRESETS`.
        keep_decode_float: Leave the head's decode and NMS in float.
        float_layers: Model layers kept in float (default: the stem).

    Raises:
        ExportError: An unknown ``preset``, or NNCF is not installed.
    """
    if preset not in PRESETS:
        raise ExportError(f"unknown INT8 preset {preset!r}; use {', '.join(PRESETS)}")
    try:
        with _quiet_nncf():
            import nncf
    except ImportError:
        raise ExportError("INT8 OpenVINO needs nncf; pip install 'fruitnet[openvino]'") from None
    imgsz = (int(metadata["imgsz"][0]), int(metadata["imgsz"][-1]))
    ignored = float_scope(model, proto, metadata, keep_decode_float, float_layers)
    dataset = nncf.Dataset(images, functools.partial(_calibration_input, imgsz=imgsz))
    presets = {"mixed": nncf.QuantizationPreset.MIXED,
               "performance": nncf.QuantizationPreset.PERFORMANCE}  # fmt: skip
    scope = nncf.IgnoredScope(names=ignored, validate=False)
    with _quiet_nncf():
        return nncf.quantize(model, dataset, preset=presets[preset], subset_size=len(images),
                             ignored_scope=scope)  # fmt: skip


@contextlib.contextmanager
def _staged(xml: Path) -> Iterator[Path]:
    """A temporary ``.xml`` path in a hidden folder beside ``xml``; on success its ``.bin`` and
    ``.xml`` are moved onto ``xml`` (weights first, so the ``.xml`` never names missing weights),
    on failure nothing is left, and the folders made for it are removed."""
    new_folders = [p for p in xml.parents if not p.exists()]  # deepest first
    tmp: Path | None = None
    try:
        check_output(xml, create=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{xml.stem}.", suffix=".partial", dir=xml.parent))
        staged = tmp / xml.name
        yield staged
        os.replace(staged.with_suffix(".bin"), xml.with_suffix(".bin"))
        os.replace(staged, xml)
    except BaseException:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
        for folder in new_folders:
            with contextlib.suppress(OSError):
                folder.rmdir()
        raise
    shutil.rmtree(tmp, ignore_errors=True)


def onnx_to_openvino(
    onnx_path: str | Path,
    out: str | Path,
    *,
    precision: str = "f32",
    calib: str | Path | None = None,
    calib_images: int = 64,
    preset: str = "mixed",
) -> Path:
    """Convert a fruitnet ONNX export to an OpenVINO IR with its metadata (module docstring).

    Args:
        onnx_path: A float32 ``.onnx`` written by :func:`fruitnet.export.onnx_export.export_onnx`.
        out: The ``.xml`` to write, or a ``<name>_openvino_model`` folder (:func:`ir_path`).
        precision: ``f32``, ``bf16`` (a hint applied at compile time) or ``int8`` (NNCF).
        calib: Folder of calibration images (``int8`` only; searched recursively, unreadable
            ones skipped with a warning).
        calib_images: Calibration images used (the first readable ones, sorted by path).
        preset: NNCF preset for ``int8`` (:data:`PRESETS`).

    Returns:
        The written ``.xml`` (its ``.bin`` beside it).

    Raises:
        ConfigError: An unknown ``precision``.
        ExportError: ``int8`` without ``calib`` or with no readable image in it, a bad
            ``calib_images`` or ``preset``, an ONNX file without fruitnet metadata, an output
            that cannot be written, or OpenVINO not installed.
    """
    precision = check_precision(precision)
    xml = ir_path(out)
    if precision == "int8":
        if not calib:
            raise ExportError("--precision int8 needs --calib DIR (a folder of calibration images)")
        if preset not in PRESETS:
            raise ExportError(f"unknown INT8 preset {preset!r}; use {', '.join(PRESETS)}")
        check_options(calib_images=calib_images)
    ov = openvino_module()
    proto = onnx.load(str(onnx_path))
    props = {p.key: p.value for p in proto.metadata_props}
    metadata = parse_metadata(props, str(onnx_path))
    if metadata["half"] or metadata["int8"]:
        raise ExportError(f"{onnx_path}: convert the float32 export to OpenVINO, not a "
                          "float16 / INT8 one (use --precision for OpenVINO's)")  # fmt: skip
    images = calibration_images(calib, calib_images) if precision == "int8" else []
    model = ov.convert_model(str(onnx_path))
    if precision == "int8":
        model = quantize_openvino(model, proto, metadata, images, preset)
        props.update(int8="true", calib_images=str(len(images)), calib_preset=preset)
    elif precision == "bf16":
        warn_bf16()
    props.update(precision=precision, openvino_version=ov.__version__)
    write_ir_metadata(model, props)
    with _staged(xml) as staged:
        ov.save_model(model, str(staged), compress_to_fp16=False)
    return xml


def export_openvino(
    source: str | Path,
    *,
    out: str | Path | None = None,
    precision: str = "f32",
    calib: str | Path | None = None,
    calib_images: int = 64,
    preset: str = "mixed",
    imgsz: int | tuple[int, int] | None = None,
    batch: int = 1,
    dynamic: bool = False,
    nms: bool = False,
    opset: int = DEFAULT_OPSET,
    conf: float | None = None,
    iou: float | None = None,
    max_det: int | None = None,
    nc: int | None = None,
) -> Path:
    """Export weights (or a model config, random init) to an OpenVINO IR.

    The float32 ONNX graph is exported first (:func:`fruitnet.export.onnx_export.export`, in a
    temporary folder) and converted by :func:`onnx_to_openvino`; see both for the arguments.

    Args:
        source: Checkpoint path or model YAML.
        out: ``.xml`` or ``<name>_openvino_model`` folder (default
            :func:`default_openvino_output`: ``<stem>_openvino_model/<stem>.xml`` beside the
            weights; ``_int8`` / ``_bf16`` added to the stem for those precisions).

    Returns:
        The written ``.xml``.

    Raises:
        ConfigError: An unknown ``precision``, or a threshold / size the ONNX export refuses.
        ExportError: As :func:`onnx_to_openvino` and :func:`fruitnet.export.onnx_export.export`;
            nothing is left behind.
    """
    precision = check_precision(precision)
    if precision == "int8" and not calib:
        raise ExportError("--precision int8 needs --calib DIR (a folder of calibration images)")
    check_options(opset=opset, batch=batch, imgsz=imgsz, conf=conf, iou=iou, max_det=max_det,
                  calib_images=calib_images if precision == "int8" else None)  # fmt: skip
    suffix = "" if precision == "f32" else f"_{precision}"
    xml = ir_path(out) if out else default_openvino_output(source, suffix)
    check_output(xml)
    with tempfile.TemporaryDirectory(prefix="fruitnet-openvino-") as tmp:
        onnx_path = export(source, out=Path(tmp) / (xml.stem + ".onnx"), imgsz=imgsz,
                           batch=batch, dynamic=dynamic, nms=nms, opset=opset, conf=conf,
                           iou=iou, max_det=max_det, nc=nc)  # fmt: skip
        return onnx_to_openvino(onnx_path, xml, precision=precision, calib=calib,
                                calib_images=calib_images, preset=preset)  # fmt: skip
