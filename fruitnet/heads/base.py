"""The head interface: what the model, the trainer, the predictor, the validator and the exporter
may ask of a detection head, so none of them switches on a head's type or layout string.

A head is the last layer of a :class:`~fruitnet.models.model.DetectionModel`:

* **building** — registered with ``role="head"``; the builder calls ``cls(*yaml_args,
  in_channels=[c, ...])`` with one channel count per input level.
* **strides** — after its stride probe the model calls :meth:`Head.set_strides` once, then
  :meth:`Head.bias_init`.
* **training** — in train mode ``forward`` returns the raw per-level outputs that the criterion
  from :meth:`Head.build_loss` consumes: ``criterion(raw, targets) -> (loss, loss_items)``, the
  items named by :attr:`Head.loss_names`.
* **inference** — in eval mode ``forward`` returns the decoded predictions (layout
  :attr:`Head.output_format`); :meth:`Head.split_decoded` turns them into ``xyxy`` boxes and
  per-class scores for NMS. It is a class method: an exported graph (ONNX Runtime) carries only
  the layout name in its metadata, and :meth:`Head.for_output_format` finds the head class that
  reads it.
* **NMS-free heads** — :attr:`Head.nms_free` (default ``False``) marks a head whose eval output
  is already one row per object, ``[B, K, 6]`` = ``x1, y1, x2, y2, score, class`` best first
  (YOLOv10's one-to-one branch): the predictor and the validator keep the rows whose score is
  above ``conf`` (at most ``max_det``) instead of running NMS, and the exporter adds no NMS.
* **export** — :meth:`Head.prepare_export` swaps training-time parts for export-friendly
  equivalents (same numbers), :attr:`Head.anchor_axis` is the dynamic anchor axis of the decoded
  output, and :attr:`Head.quant_branches` names the convolution branches INT8 may quantise (the
  decode after them stays float).
* **masks** — :attr:`Head.mask_count` is the number of masks a head predicts per instance (0 for
  box heads; 1 visible; 2 visible then amodal). A mask head's eval output is a tuple whose first
  element :meth:`Head.split_decoded` reads; :meth:`Head.split_masks` returns the per-anchor mask
  coefficients ``[B, A, mask_count·nm]`` and the prototypes ``[B, nm, Hp, Wp]``. Its criterion is
  called ``criterion(raw, targets, masks=..., amodal_masks=...)``.
"""

from __future__ import annotations

import abc
from collections.abc import Sequence
from typing import Any, ClassVar

import torch
import torch.nn as nn

from fruitnet.precision import as_float, tensors_of


def is_exporting() -> bool:
    """True while tracing / exporting / compiling: shape caches must then be rebuilt in-graph."""
    return torch.jit.is_tracing() or torch.onnx.is_in_onnx_export() or torch.compiler.is_compiling()


class Head(nn.Module, abc.ABC):
    """Base class of detection heads (module docstring: the contract)."""

    #: Name of the decoded output layout, written into exported models' metadata.
    output_format: ClassVar[str]
    #: Names of the loss items the criterion returns (results.csv columns).
    loss_names: ClassVar[tuple[str, ...]]
    #: Axis of the anchors in the decoded output (dynamic in an export with dynamic shapes).
    anchor_axis: ClassVar[int]
    #: Sub-module name prefixes of the head's convolution branches (quantised by INT8).
    quant_branches: ClassVar[tuple[str, ...]] = ()
    #: Masks predicted per instance: 0 (boxes only), 1 (visible), 2 (visible, then amodal).
    mask_count: int = 0
    #: The eval output is final ``[B, K, 6]`` detections; no NMS (module docstring).
    nms_free: ClassVar[bool] = False

    _layouts: ClassVar[dict[str, type[Head]]] = {}

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        fmt = cls.__dict__.get("output_format")
        if fmt is None:
            return
        other = Head._layouts.get(fmt)
        if other is not None and other.__qualname__ != cls.__qualname__:
            raise TypeError(f"{cls.__name__}: output_format {fmt!r} is already {other.__name__}'s")
        Head._layouts[fmt] = cls

    @classmethod
    def for_output_format(cls, output_format: str) -> type[Head]:
        """The head class whose decoded layout is ``output_format``.

        Raises:
            ValueError: For a layout no head produces (the known ones are listed).
        """
        if output_format not in Head._layouts:
            known = ", ".join(sorted(Head._layouts))
            raise ValueError(f"unknown head output format {output_format!r}; known: {known}")
        return Head._layouts[output_format]

    @abc.abstractmethod
    def set_strides(self, strides: Sequence[float] | torch.Tensor) -> None:
        """Record the per-level strides (input pixels per cell) the model's probe measured."""

    @abc.abstractmethod
    def bias_init(self) -> None:
        """Set the prior biases of the output convolutions (needs the strides)."""

    @abc.abstractmethod
    def decode(self, raw: list[torch.Tensor]) -> torch.Tensor:
        """Train-mode outputs → decoded predictions (what eval mode returns)."""

    def decode_fp32(self, outputs: Any) -> Any:
        """:meth:`decode` in fp32: a reduced-precision forward's (bf16/fp16 autocast) raw maps
        are upcast and autocast is off while boxes are decoded (bf16's 8 mantissa bits would
        cost 2-4 px at 640 px). A no-op wrapper for fp32 outputs."""
        tensors = tensors_of(outputs)
        if is_exporting() or all(t.dtype == torch.float32 for t in tensors):
            return self.decode(outputs)
        with torch.autocast(tensors[0].device.type, enabled=False):
            return self.decode(as_float(outputs))

    @abc.abstractmethod
    def build_loss(self, hyp: dict[str, Any] | None = None) -> nn.Module:
        """The training criterion of this head; unknown ``hyp`` keys are ignored."""

    @classmethod
    @abc.abstractmethod
    def split_decoded(cls, pred: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Decoded predictions → ``boxes [B, A, 4]`` (xyxy pixels) and ``scores [B, A, nc]``."""

    @classmethod
    def split_masks(cls, pred: object) -> tuple[torch.Tensor, torch.Tensor] | None:
        """Decoded predictions → mask ``coefficients [B, A, K]`` and ``protos [B, nm, Hp, Wp]``,
        or ``None`` for a head without masks (the default)."""
        return None

    def prepare_export(self) -> None:  # noqa: B027  (optional hook: nothing to swap by default)
        """Swap training-time parts for export-friendly ones that compute the same numbers."""
