"""Metadata of exported models: what a runtime needs to use the graph without fruitnet's config.

``metadata_props`` of an exported ONNX file (all strings; JSON where structured): ``names``,
``nc``, ``stride``, ``strides``, ``imgsz`` (``[h, w]``), ``task`` (``detect``, or ``segment`` for a
mask head), ``mask_count`` (masks per instance: 0, 1 visible, 2 visible + amodal), ``nm`` (mask
coefficients per mask; 0 without masks), ``output_format`` (the graph's
output layout) and ``head_output_format`` (the head's decoded layout, also with in-graph NMS),
``nms`` (+ ``conf``, ``iou``, ``max_det``), ``dynamic``, ``batch``, ``half``, ``int8``,
``fruitnet_version``, ``source``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import onnx
import torch.nn as nn

from fruitnet import __version__
from fruitnet.errors import ExportError


def build_metadata(model: nn.Module, imgsz: tuple[int, int], **extra: Any) -> dict[str, str]:
    """The ``metadata_props`` strings written into an exported model."""
    strides = [int(s) for s in model.stride.tolist()]
    mask_count = int(getattr(model.head, "mask_count", 0))
    meta = {
        "task": "segment" if mask_count else "detect",
        "mask_count": str(mask_count),
        "nm": str(int(getattr(model.head, "nm", 0)) if mask_count else 0),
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
    for key in ("mask_count", "nm"):  # absent in files exported before masks existed
        out[key] = int(out.get(key, 0))
    return out
