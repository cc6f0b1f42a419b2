"""The direction model's config and layers: YAML rows through the registry to a DirectionModel.

A config (``configs/active/*.yaml``, found by :func:`fruitnet.config.resolve_config` in the
``active`` folder) holds ``imgsz`` (input side), ``crop_scale`` (crop side over the box's longer
side), ``label_scale_mm``, ``steps`` and ``backbone`` + ``head`` rows in the detectors'
``[from, repeats, module, args]`` format. Every name goes through :mod:`fruitnet.registry`: the
direction parts of :mod:`fruitnet.active.direction_modules` (they take ``in_channels`` and state
``out_channels``) and the detectors' blocks (``Conv``, ``SE``, ...; their channels inferred by the
detector builder's rules). Errors name the file, the layer and close matches, as the detector
builder's do. The detector builder's :class:`~fruitnet.models.model.DetectionModel` needs a
detection head, so the layers are assembled here, by the builder's own row machinery.

Example:
    >>> model = build_direction_model("direction-resnet18.yaml")  # doctest: +SKIP
    >>> model(torch.zeros(2, 3, model.imgsz, model.imgsz)).shape  # doctest: +SKIP
    torch.Size([2, 9])
"""

from __future__ import annotations

import copy
import inspect
import math
import numbers
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
import torch.nn as nn

from fruitnet import registry
from fruitnet.active import direction_modules  # noqa: F401  (registers the direction parts)
from fruitnet.config import Override, apply_overrides, load_yaml, resolve_config
from fruitnet.errors import ModelConfigError
from fruitnet.models.builder import _check_row, _RowBuilder

__all__ = ["DEFAULT_CONFIG", "TASK", "DirectionModel", "build_direction_model",
           "load_direction_config"]  # fmt: skip

TASK = "direction"
#: The config ``train_direction`` and ``fruitnet active train`` use when none is named.
DEFAULT_CONFIG = "direction-resnet18.yaml"
#: Folder of ``configs/`` holding the direction-model configs.
CONFIG_KIND = "active"
#: Bounds of the input side: 32 (one cell of a stride-32 backbone) to 1024.
MIN_IMGSZ, MAX_IMGSZ = 32, 1024
_PROBE_ERRORS = (RuntimeError, ValueError, TypeError, IndexError, ArithmeticError)
_TOP_DEFAULTS = {"crop_scale": 3.0, "label_scale_mm": 30.0, "steps": 3}


def load_direction_config(cfg: str | Path | Mapping[str, Any] | None) -> tuple[dict, str]:
    """A direction config as a mapping and the name to use in messages.

    Args:
        cfg: A path, a name in ``configs/active/`` (``direction-resnet18.yaml``), a mapping, or
            ``None`` for :data:`DEFAULT_CONFIG`.

    Raises:
        ConfigError: A name that is not found (close matches listed) or a file that is not YAML.
    """
    if isinstance(cfg, Mapping):
        data = copy.deepcopy(dict(cfg))
        return data, str(data.get("yaml_file", "<dict>"))
    path, _ = resolve_config(cfg if cfg is not None else DEFAULT_CONFIG, CONFIG_KIND)
    data = load_yaml(path)
    data["yaml_file"] = str(path)
    return data, str(path)


def _number(data: dict, key: str, source: str, low: float, integer: bool = False) -> float | int:
    value = data.get(key, _TOP_DEFAULTS.get(key))
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)
    if ok and integer:
        ok = float(value).is_integer()
    if not ok or value < low:
        kind = "an integer" if integer else "a finite number"
        raise ModelConfigError(f"{source}: {key} must be {kind} >= {low:g}, got {value!r}")
    return int(value) if integer else float(value)


def _split_args(args: Any) -> tuple[list, dict]:
    if isinstance(args, Mapping):
        return [], dict(args)
    return list(args), {}


def _none(value: Any) -> Any:
    """``"None"`` (how Ultralytics YAMLs write null) is ``None``; nothing else is evaluated."""
    if value == "None":
        return None
    if isinstance(value, list):
        return [_none(v) for v in value]
    if isinstance(value, Mapping):
        return {k: _none(v) for k, v in value.items()}
    return value


def _takes(spec: registry.ModuleSpec, name: str) -> bool:
    return name in inspect.signature(spec.cls).parameters


def _is_part(spec: registry.ModuleSpec) -> bool:
    """A direction part (contract in :mod:`fruitnet.active.direction_modules`)."""
    p = inspect.signature(spec.cls).parameters.get("in_channels")
    return spec.role == "passthrough" and p is not None and p.kind == p.KEYWORD_ONLY


def _set_pretrained(rows: list, source: str, pretrained: str | Path) -> None:
    """Give ``pretrained`` to the first layer that takes it (the backbone)."""
    for i, row in enumerate(rows):
        f, n, name, args = _check_row(source, i, row)
        try:
            spec = registry.get(name)
        except registry.UnknownModuleError:
            continue  # reported with its layer when the row is built
        if not _takes(spec, "pretrained"):
            continue
        positional, keywords = _split_args(_none(args))
        try:
            bound = inspect.signature(spec.cls).bind_partial(*positional, **keywords)
        except TypeError:
            continue  # the row's own error is reported when it is built
        rows[i] = [f, n, name, {**bound.arguments, "pretrained": str(pretrained)}]
        return
    raise ModelConfigError(
        f"{source}: pretrained={pretrained} given but no layer takes pretrained weights "
        "(TorchvisionBackbone, DetectorBackbone)"
    )


class DirectionModel(nn.Module):
    """Layers a direction config describes: crop ``[B, 3, S, S]`` in ``[0, 1]`` → ``[B, 3 ·
    steps]`` steps in grid units (``x1, y1, z1, x2, ...``; times ``label_scale_mm`` = mm).

    Built by :func:`build_direction_model`. Layers live in ``self.model`` with ``i``, ``f`` and
    ``type`` like a :class:`~fruitnet.models.model.DetectionModel`'s.

    Args:
        layers: Modules in YAML order.
        save: Indices of layers whose outputs later layers read.
        yaml: The config (``imgsz``, ``crop_scale``, ``label_scale_mm``, ``steps`` filled in).
        table: Per-layer ``(index, from, repeats, module, args)`` rows for :meth:`info`.

    Raises:
        ModelConfigError: A layer fails on an ``S × S`` probe, or the output is not
            ``[B, 3 · steps]`` (the message names the file and the layer).
    """

    def __init__(
        self, layers: Sequence[nn.Module], save: Iterable[int], yaml: dict, table: Sequence = ()
    ) -> None:
        super().__init__()
        self.model = nn.Sequential(*layers)
        self.save = set(save)
        self.yaml = yaml
        self.imgsz = int(yaml["imgsz"])
        self.crop_scale = float(yaml["crop_scale"])
        self.label_scale_mm = float(yaml["label_scale_mm"])
        self.steps = int(yaml["steps"])
        self._table = list(table)
        self._probe()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        outputs: list[Any] = []
        for m in self.model:
            if m.f != -1:
                f = m.f
                x = outputs[f] if isinstance(f, int) else [x if j == -1 else outputs[j] for j in f]
            x = m(x)
            outputs.append(x if m.i in self.save else None)
        return x

    def _probe(self) -> None:
        source = self.yaml.get("yaml_file", "<dict>")
        outputs: list[Any] = []
        x: Any = torch.zeros(1, 3, self.imgsz, self.imgsz)
        was_training = self.training
        self.eval()
        try:
            with torch.no_grad():
                for m in self.model:
                    if m.f != -1:
                        f = m.f
                        x = (
                            outputs[f]
                            if isinstance(f, int)
                            else [x if j == -1 else outputs[j] for j in f]
                        )
                    shapes = [list(t.shape) for t in (x if isinstance(x, list) else [x])]
                    try:
                        x = m(x)
                    except _PROBE_ERRORS as err:
                        text = str(err).strip().splitlines()[0] if str(err).strip() else "failed"
                        raise ModelConfigError(
                            f"{source}: layer {m.i} ({m.type}): {text.rstrip('.')}; its input "
                            f"has shape {', '.join(map(str, shapes))} on a {self.imgsz}x"
                            f"{self.imgsz} probe"
                        ) from None
                    outputs.append(x)
        finally:
            self.train(was_training)
        want = 3 * self.steps
        if not isinstance(x, torch.Tensor) or list(x.shape) != [1, want]:
            got = list(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__
            raise ModelConfigError(
                f"{source}: the last layer must output [B, {want}] (x, y, z of {self.steps} "
                f"steps), got {got}; end with GlobalAvgPool and DirectionHead "
                f"{{out_features: {want}}}"
            )

    def config(self) -> dict[str, Any]:
        """The resolved config: what a checkpoint stores to rebuild this model. The args of a
        layer that read a file (``pretrained``) are its ``resolved_args()``."""
        cfg = copy.deepcopy(self.yaml)
        n_backbone = len(cfg.get("backbone") or [])
        for layer in self.model:
            if hasattr(layer, "resolved_args"):
                i = layer.i
                section, j = ("backbone", i) if i < n_backbone else ("head", i - n_backbone)
                cfg[section][j] = [*list(cfg[section][j])[:3], layer.resolved_args()]
        return cfg

    def pretrained_from(self) -> dict[int, str]:
        """Layer index → the weights file it was initialised from (for the record)."""
        return {m.i: m.pretrained_from for m in self.model if getattr(m, "pretrained_from", None)}

    def info(self) -> str:
        """A per-layer table (index, from, repeats, params, module, args) plus totals."""
        lines = [f"{'':>3}{'from':>8}{'n':>4}{'params':>12}  {'module':<22}arguments"]
        for (i, f, n, name, args), layer in zip(self._table, self.model):
            n_params = sum(p.numel() for p in layer.parameters())
            shown = args if len(args) <= 60 else args[:57] + "..."
            lines.append(f"{i:>3}{str(f):>8}{n:>4}{n_params:>12,}  {name:<22}{shown}")
        total = sum(p.numel() for p in self.parameters())
        trainable = sum(p.numel() for p in self.parameters() if p.requires_grad)
        lines.append(
            f"{self.yaml.get('yaml_file', 'model')}: {len(self._table)} layers, {total:,} "
            f"parameters, {trainable:,} trainable, input {self.imgsz}, crop_scale "
            f"{self.crop_scale:g}, {self.steps} steps"
        )
        return "\n".join(lines)


def build_direction_model(
    cfg: str | Path | Mapping[str, Any] | None = None,
    *,
    pretrained: str | Path | None = None,
    overrides: Iterable[Override] = (),
    verbose: bool = False,
) -> DirectionModel:
    """Build a direction model from a config name, path or mapping (module docstring).

    Args:
        cfg: ``direction-resnet18.yaml`` (``configs/active/``), a path, a mapping, or ``None``
            for :data:`DEFAULT_CONFIG`.
        pretrained: A weights file for the first layer that takes one: ImageNet weights of a
            ``TorchvisionBackbone``, a detector checkpoint for a ``DetectorBackbone``.
        overrides: ``key=value`` strings or ``(key, value)`` pairs on the config's top-level
            keys (``imgsz=128``, ``crop_scale=2.5``).
        verbose: Print the per-layer table.

    Raises:
        ModelConfigError: Unknown modules or arguments, bad rows or values, a failing probe;
            the message names the file and the layer.
        ConfigError: A config that is not found or not YAML.
    """
    data, source = load_direction_config(cfg)
    data = apply_overrides(data, overrides)
    task = data.setdefault("task", TASK)
    if task != TASK:
        raise ModelConfigError(
            f"{source}: task must be {TASK!r} for a direction model, got {task!r}"
        )
    data["imgsz"] = _number(data, "imgsz", source, MIN_IMGSZ, integer=True)
    if data["imgsz"] > MAX_IMGSZ:
        raise ModelConfigError(f"{source}: imgsz must be <= {MAX_IMGSZ}, got {data['imgsz']}")
    data["crop_scale"] = _number(data, "crop_scale", source, 1e-3)
    data["label_scale_mm"] = _number(data, "label_scale_mm", source, 1e-3)
    data["steps"] = _number(data, "steps", source, 1, integer=True)
    for key in ("backbone", "head"):
        if not isinstance(data.get(key) or [], list):
            raise ModelConfigError(f"{source}: '{key}' must be a list of rows")
    rows = list(data.get("backbone") or []) + list(data.get("head") or [])
    if not rows:
        raise ModelConfigError(f"{source}: no layers; expected 'backbone' and 'head' lists")
    if pretrained is not None:
        n_backbone = len(data.get("backbone") or [])
        _set_pretrained(rows, source, pretrained)
        data["backbone"], data["head"] = rows[:n_backbone], rows[n_backbone:]
    builder = _RowBuilder(source, None, 1.0, math.inf)
    channels: list[Any] = []
    layers, save, table = [], set(), []
    for i, row in enumerate(rows):
        f, n, name, args = _check_row(source, i, row)
        try:
            spec = registry.get(name)
        except registry.UnknownModuleError as err:
            raise ModelConfigError(f"{source}: layer {i}: {err}") from None
        if spec.role == "head":
            raise builder.error(i, spec.name, "detection heads do not belong in a direction "
                                "model; end with GlobalAvgPool and DirectionHead")  # fmt: skip
        args = _none(args)

        def chs(x: int, i: int = i) -> Any:
            return 3 if (i == 0 and x == -1) else channels[x]

        if _is_part(spec):
            if n != 1:
                raise builder.error(i, spec.name, f"repeats must be 1, got {n}")
            positional, keywords = _split_args(args)
            if "in_channels" in keywords:
                raise builder.error(i, spec.name, "in_channels is inferred from the input; "
                                    "remove it")  # fmt: skip
            c_in = [chs(x) for x in f] if isinstance(f, list) else chs(f)
            keywords["in_channels"] = c_in
            module = builder._instantiate(i, spec, positional, keywords, 1)
            c_out, shown = module.out_channels, repr(args)
        else:
            module, c_out, shown = builder.build(i, spec, f, n, args, chs)
        module.i, module.f, module.type = i, f, spec.name
        layers.append(module)
        channels.append(c_out)
        save.update(i + x if x < 0 else x for x in (f if isinstance(f, list) else [f]) if x != -1)
        table.append((i, f, n, spec.name, shown))
    model = DirectionModel(layers, sorted(save), data, table)
    if verbose:
        print(model.info())
    return model
