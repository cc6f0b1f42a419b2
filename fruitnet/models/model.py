"""DetectionModel: the layer graph a model YAML describes, with strides, names and fusion.

Built by :func:`fruitnet.models.builder.build_model`; layers live in ``self.model`` (an
``nn.Sequential`` used as an indexed list) so state-dict keys read ``model.<i>.<...>`` as in
Ultralytics checkpoints. Each layer carries ``i`` (index), ``f`` (from) and ``type`` (registry
name). The last layer is the head: in training mode ``forward`` returns its raw per-level outputs
(what its loss consumes); in eval mode the decoded predictions (``[B, 4 + nc, A]`` xywh pixels +
class scores for anchor-free heads, ``[B, A, 5 + nc]`` for the YOLOv5 anchor head).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from typing import Any

import torch
import torch.nn as nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from fruitnet.errors import ModelConfigError
from fruitnet.heads.base import Head

STRIDE_PROBE = 256
#: What a layer raises on the stride probe when its config cannot work (anything else is a bug).
_PROBE_ERRORS = (RuntimeError, ValueError, TypeError, IndexError, ArithmeticError, MemoryError)


def _tensors(value: Any) -> list[torch.Tensor]:
    items = value if isinstance(value, (list, tuple)) else [value]
    return [t for t in items if isinstance(t, torch.Tensor)]


def _names_dict(names: Sequence[str] | Mapping[int, str] | None, nc: int) -> dict[int, str]:
    if names is None:
        return {i: str(i) for i in range(nc)}
    out = dict(names) if isinstance(names, Mapping) else dict(enumerate(names))
    if len(out) != nc:
        raise ValueError(f"{len(out)} class names given for nc={nc}")
    return {int(k): str(v) for k, v in out.items()}


class DetectionModel(nn.Module):
    """A detector assembled from registered modules.

    Args:
        layers: Modules in YAML order, each with ``i``, ``f`` and ``type`` attributes.
        save: Indices of layers whose outputs later layers read.
        yaml: The resolved model config (``nc`` and ``scale`` filled in).
        names: Class names; default from ``yaml["names"]`` or ``"0".."nc-1"``.
        table: Per-layer ``(index, from, repeats, module, args)`` rows for :meth:`info`.
    """

    def __init__(
        self,
        layers: Sequence[nn.Module],
        save: Sequence[int],
        yaml: dict[str, Any],
        names: Sequence[str] | Mapping[int, str] | None = None,
        table: Sequence[tuple] = (),
    ) -> None:
        super().__init__()
        self.model = nn.Sequential(*layers)
        self.save = set(save)
        self.yaml = yaml
        self.nc = int(yaml["nc"])
        self.names = _names_dict(names if names is not None else yaml.get("names"), self.nc)
        self.yaml["names"] = dict(self.names)
        self._table = list(table)
        for m in self.modules():
            if isinstance(m, nn.BatchNorm2d):
                m.eps, m.momentum = 1e-3, 0.03
        if not isinstance(self.head, Head):
            raise ModelConfigError(
                f"{yaml.get('yaml_file', '<dict>')}: the last layer must be a detection "
                f"head (Detect, AnchorDetect, ...), got {type(self.head).__name__}"
            )
        self.register_buffer("stride", self._probe_strides(), persistent=False)
        self.head.set_strides(self.stride.clone())
        self.head.bias_init()

    @property
    def head(self) -> Head:
        """The last layer: the detection head (:class:`~fruitnet.heads.base.Head`)."""
        return self.model[-1]

    @property
    def scale(self) -> str | None:
        return self.yaml.get("scale")

    def forward(self, x: torch.Tensor) -> Any:
        """Run the graph on a float image batch ``[B, C, H, W]`` in ``[0, 1]``."""
        outputs: list[Any] = []
        for m in self.model:
            if m.f != -1:
                x = (
                    outputs[m.f]
                    if isinstance(m.f, int)
                    else [x if j == -1 else outputs[j] for j in m.f]
                )
            x = m(x)
            outputs.append(x if m.i in self.save else None)
        return x

    def _probe_strides(self) -> torch.Tensor:
        """Strides of the head's input levels from a 256×256 forward (→ 8, 16, 32).

        Raises:
            ModelConfigError: A layer fails on the probe (mismatched Concat inputs, a feature map
                that vanishes, ...); the message names the file, the layer and its input shapes.
        """
        seen: list[torch.Size] = []
        current: list[Any] = [None, []]  # the running layer and its input shapes

        def grab(_module: nn.Module, inputs: tuple) -> None:
            feats = inputs[0]
            seen.extend(t.shape for t in (feats if isinstance(feats, (list, tuple)) else [feats]))

        def enter(module: nn.Module, inputs: tuple) -> None:
            feats = inputs[0]
            current[:] = [module, [list(t.shape) for t in _tensors(feats)]]

        hooks = [m.register_forward_pre_hook(enter) for m in self.model]
        hooks.append(self.head.register_forward_pre_hook(grab))
        was_training = self.training
        try:
            self.train()
            with torch.no_grad():
                self.forward(torch.zeros(1, self.yaml.get("ch", 3), STRIDE_PROBE, STRIDE_PROBE))
        except _PROBE_ERRORS as err:
            raise self._probe_error(current[0], current[1], str(err)) from err
        finally:
            for hook in hooks:
                hook.remove()
            self.train(was_training)
        if any(s[-2] == 0 or s[-1] == 0 for s in seen):
            raise self._probe_error(self.head, [list(s) for s in seen], "an input is empty")
        return torch.tensor([STRIDE_PROBE / s[-2] for s in seen], dtype=torch.float32)

    def _probe_error(self, layer: nn.Module | None, shapes: list, reason: str) -> ModelConfigError:
        source = self.yaml.get("yaml_file", "<dict>")
        text = reason.strip().splitlines()[0] if reason.strip() else "failed"
        if layer is None:
            return ModelConfigError(
                f"{source}: the {STRIDE_PROBE}x{STRIDE_PROBE} probe failed: {text}"
            )
        inputs = ", ".join(map(str, shapes))
        return ModelConfigError(
            f"{source}: layer {layer.i} ({layer.type}): {text.rstrip('.')}; its inputs (from "
            f"{layer.f}) have shapes {inputs} in the {STRIDE_PROBE}x{STRIDE_PROBE} stride probe"
        )

    def fuse(self) -> DetectionModel:
        """Fold every BatchNorm that follows a convolution into it (inference only), in place.

        Covers :class:`~fruitnet.backbones.conv.Conv` layers (their ``bn`` is removed and the
        fused forward used) and ``Conv2d → BatchNorm2d`` pairs inside ``nn.Sequential``. Blocks
        with a ``reparameterize()`` method (RepVGG-style parallel branches, e.g.
        :class:`~fruitnet.backbones.v10.RepVGGDW`) first fold their branches into one conv.
        """
        self.eval()
        for module in list(self.modules()):
            if callable(getattr(module, "reparameterize", None)):
                module.reparameterize()
        for module in self.modules():
            conv, bn = getattr(module, "conv", None), getattr(module, "bn", None)
            if isinstance(conv, nn.Conv2d) and isinstance(bn, nn.BatchNorm2d):
                if hasattr(module, "forward_fused"):
                    module.conv = fuse_conv_bn_eval(conv, bn)
                    delattr(module, "bn")
                    module.forward = module.forward_fused
            if isinstance(module, nn.Sequential):
                children = list(module)
                for j in range(len(children) - 1):
                    a, b = children[j], children[j + 1]
                    if isinstance(a, nn.Conv2d) and isinstance(b, nn.BatchNorm2d):
                        module[j] = fuse_conv_bn_eval(a, b)
                        module[j + 1] = nn.Identity()
        return self

    def info(self) -> str:
        """A per-layer table (index, from, repeats, params, module, args) plus totals."""
        lines = [f"{'':>3}{'from':>20}{'n':>4}{'params':>11}  {'module':<22}arguments"]
        for (i, f, n, name, args), layer in zip(self._table, self.model):
            n_params = sum(p.numel() for p in layer.parameters())
            lines.append(f"{i:>3}{str(f):>20}{n:>4}{n_params:>11,}  {name:<22}{args}")
        n_params = sum(p.numel() for p in self.parameters())
        n_grad = sum(p.numel() for p in self.parameters() if p.requires_grad)
        title = self.yaml.get("yaml_file", "model")
        lines.append(
            f"{title} (scale {self.scale}): {len(self._table)} layers, {n_params:,} parameters, "
            f"{n_grad:,} gradients, strides {self.stride.int().tolist()}, nc {self.nc}"
        )
        return "\n".join(lines)

    def config(self) -> dict[str, Any]:
        """A deep copy of the resolved model config (what a checkpoint stores to rebuild)."""
        return copy.deepcopy(self.yaml)
