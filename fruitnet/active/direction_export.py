"""ONNX export of a direction model, with the detectors' conventions where they apply.

The graph (TorchScript exporter, ``dynamo=False``, eval mode, checked by ``onnx.checker``):

* input ``images`` ``[B, 3, S, S]`` float32 RGB in ``[0, 1]``: the target crop of one fruit
  (:func:`fruitnet.active.crop.target_crop`, ``S`` = ``imgsz``; ImageNet normalisation is inside
  the graph when the backbone needs it);
* output ``output0`` ``[B, 3 · steps]``: the next steps in **millimetres** (``x1, y1, z1, x2,
  ...``, camera frame: x right, y down, z forward), the model's grid units times
  ``label_scale_mm``;
* the batch axis is always dynamic (several fruits of a frame in one run); ``dynamic=True`` makes
  height and width dynamic too (global pooling accepts any size, but the model was trained at
  ``S``);
* ``metadata_props``: ``task`` (``direction``), ``imgsz`` (JSON ``[S, S]``), ``crop_scale``,
  ``label_scale_mm``, ``steps``, ``output_format`` (``steps_xyz_mm``), ``names`` (JSON, the one
  target), ``opset``, ``dynamic``, ``fruitnet_version``, ``source``.

``fruitnet export --weights best.pt`` routes a direction checkpoint here.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
import torch.nn as nn

from fruitnet import __version__
from fruitnet.active.direction import NAMES, TASK, DirectionModel, direction_model_from_checkpoint
from fruitnet.errors import ExportError
from fruitnet.export.onnx_export import (
    DEFAULT_OPSET,
    INPUT_NAME,
    MAX_OPSET,
    MIN_OPSET,
    OUTPUT_NAME,
    check_output,
    default_output,
    trace_to_onnx,
)

__all__ = ["OUTPUT_FORMAT", "MillimetreSteps", "export_direction"]

OUTPUT_FORMAT = "steps_xyz_mm"


class MillimetreSteps(nn.Module):
    """A direction model whose output is in millimetres (grid units × ``label_scale_mm``)."""

    def __init__(self, model: DirectionModel) -> None:
        super().__init__()
        self.model, self.scale = model, float(model.label_scale_mm)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.model(x) * self.scale


def _metadata(model: DirectionModel, size: int, opset: int, dynamic: bool, source: str) -> dict:
    values = {
        "task": TASK, "imgsz": json.dumps([size, size]), "crop_scale": model.crop_scale,
        "label_scale_mm": model.label_scale_mm, "steps": model.steps,
        "output_format": OUTPUT_FORMAT, "names": json.dumps(NAMES), "opset": opset,
        "dynamic": dynamic, "fruitnet_version": __version__, "source": source,
    }  # fmt: skip
    return {k: str(v) for k, v in values.items()}


def export_direction(
    source: str | Path | DirectionModel,
    out: str | Path | None = None,
    *,
    opset: int = DEFAULT_OPSET,
    dynamic: bool = False,
    batch: int = 1,
) -> Path:
    """Export a direction checkpoint (or model) to ONNX (module docstring).

    Args:
        source: A direction checkpoint (``weights/best.pt``) or a :class:`DirectionModel`.
        out: Output ``.onnx`` (default: beside the checkpoint, same stem; required for a model).
        opset: ONNX opset, 11 to 20.
        dynamic: Dynamic height and width as well as batch.
        batch: Batch size traced (the batch axis is dynamic anyway).

    Returns:
        The written path. A failed export leaves no file behind (and keeps an older one).

    Raises:
        ExportError: A bad opset, batch or output path, or a graph ``onnx.checker`` refuses.
        CheckpointError: ``source`` is not a direction checkpoint.
    """
    if isinstance(opset, bool) or not isinstance(opset, int) or not MIN_OPSET <= opset <= MAX_OPSET:
        raise ExportError(f"opset {opset!r} is not supported; use {MIN_OPSET} to {MAX_OPSET}")
    if isinstance(batch, bool) or not isinstance(batch, int) or batch < 1:
        raise ExportError(f"batch must be a positive integer, got {batch!r}")
    if isinstance(source, DirectionModel):
        if out is None:
            raise ExportError("export_direction: give out=PATH.onnx when exporting a model")
        model, name = source, "DirectionModel"
    else:
        model, name = direction_model_from_checkpoint(source), str(source)
    out = check_output(out if out is not None else default_output(source), create=True)
    model = model.float().eval()
    size = model.imgsz
    graph = MillimetreSteps(model).eval()
    axes = {INPUT_NAME: {0: "batch"}, OUTPUT_NAME: {0: "batch"}}
    if dynamic:
        axes[INPUT_NAME].update({2: "height", 3: "width"})
    return trace_to_onnx(
        graph, torch.zeros(batch, 3, size, size), out, output_names=[OUTPUT_NAME], opset=opset,
        dynamic_axes=axes, metadata=_metadata(model, size, opset, dynamic, name),
    )  # fmt: skip
