"""The builder: the only place where rows of an Ultralytics layer-list YAML become modules.

A model YAML holds ``nc``, ``scales: {n: [depth, width, max_channels]}`` (or the original
YOLOv5 ``depth_multiple`` / ``width_multiple``), and ``backbone`` + ``head`` lists of rows
``[from, repeats, module, args]``. ``args`` is a list (positional, in the order the field writes)
or a mapping of keyword arguments. How a row's channels are inferred is decided by the
registry metadata of its module (:mod:`fruitnet.registry`), never by the builder knowing the class.

Rules (those of Ultralytics' ``parse_model`` in ``ultralytics/nn/tasks.py``; see
``docs/reference.md``): output channels of channel-scaled blocks are
``ceil(min(c, max_channels) * width / 8) * 8``; repeats are ``max(round(n * depth), 1)`` when
``n > 1``; repeat-aware blocks receive ``n`` as their third argument, other modules are stacked.
Arguments a module declares as ``scaled_args`` (e.g. ``Segment``'s ``npr``) are scaled like output
channels. Strings in ``args`` that name a top-level key (``nc``, ``anchors``) take its value;
``"None"`` is ``None``. Nothing is evaluated.

Bounds, checked before a module is constructed so that a typo fails at once instead of
allocating terabytes: ``depth``, ``width`` and ``max_channels`` must be positive, ``nc`` in
``[1, MAX_CLASSES]``, repeats after depth scaling at most :data:`MAX_REPEATS`, a layer's output
channels after width scaling at most :data:`MAX_CHANNELS`; a registered module may check its own
arguments (``check`` in :mod:`fruitnet.registry`). Convolutions and pools inside a built layer
need kernel sizes, strides and dilations of at least 1.
"""

from __future__ import annotations

import difflib
import inspect
import math
import numbers
import re
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch.nn as nn

from fruitnet import attention, backbones, heads, necks, registry  # noqa: F401  (registers them)
from fruitnet.backbones.conv import Conv
from fruitnet.config import load_yaml, resolve_config
from fruitnet.errors import ModelConfigError
from fruitnet.models.model import DetectionModel

#: Most repeats one row may have after depth scaling. The shipped models use at most 12
#: (YOLOv5x: 9 x 1.33); 1000 leaves room for experiments and refuses ``1e7`` before allocating.
MAX_REPEATS = 1000
#: Most output channels one layer may have after width scaling. The shipped models use at most
#: 1280 (YOLOv5x: 1024 x 1.25); a 3x3 convolution at this bound already holds 2.4 G parameters.
MAX_CHANNELS = 16384
#: Most classes a model may have (``nc``); LVIS has 1,203, the largest detection benchmark.
MAX_CLASSES = 65536

ACTIVATIONS = {
    "SiLU": nn.SiLU,
    "ReLU": nn.ReLU,
    "ReLU6": nn.ReLU6,
    "LeakyReLU": lambda: nn.LeakyReLU(0.1),
    "Hardswish": nn.Hardswish,
    "GELU": nn.GELU,
    "Mish": nn.Mish,
}


def make_divisible(value: float, divisor: int = 8) -> int:
    """Smallest multiple of ``divisor`` that is ``>= value``."""
    return int(math.ceil(value / divisor) * divisor)


def scale_repeats(n: int, depth: float) -> int:
    """``max(round(n * depth), 1)`` for ``n > 1`` (Python round, half to even), else ``n``."""
    return max(round(n * depth), 1) if n > 1 else n


def load_model_yaml(
    cfg: str | Path | Mapping[str, Any], base_dir: str | Path | None = None
) -> tuple[dict[str, Any], str, str | None]:
    """Load a model config (:func:`fruitnet.config.resolve_config` finds the file).

    Args:
        cfg: A path, a name in ``configs/models/`` (``yolov8n.yaml``: the scale in the name), or
            an already-loaded mapping.
        base_dir: The folder of the config file that names ``cfg`` (see ``resolve_config``).

    Returns:
        ``(mapping, source name for messages, scale from the file name or None)``.
    """
    if isinstance(cfg, Mapping):
        return dict(cfg), str(cfg.get("yaml_file", "<dict>")), None
    path, name_scale = resolve_config(cfg, "models", base_dir)
    data = load_yaml(path)
    data["yaml_file"] = str(path)
    return data, str(path), name_scale


def _resolve_arg(value: Any, top: Mapping[str, Any]) -> Any:
    if isinstance(value, str):
        if value == "None":
            return None
        if value in top and value not in ("backbone", "head", "scales"):
            return top[value]
    if isinstance(value, list):
        return [_resolve_arg(v, top) for v in value]
    if isinstance(value, Mapping):  # keyword form: [-1, 1, Segment, {nc: nc, amodal: true}]
        return {k: _resolve_arg(v, top) for k, v in value.items()}
    return value


def _describe_signature(cls: type) -> str:
    params = list(inspect.signature(cls.__init__).parameters.values())[1:]
    return ", ".join(p.name for p in params if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD))


class _RowBuilder:
    """Turns one validated row into a module, with errors that name file, layer and module."""

    def __init__(self, source: str, scale: str | None, width: float, max_ch: float) -> None:
        self.source, self.scale, self.width, self.max_ch = source, scale, width, max_ch
        self.context: dict[str, Any] = {}

    def error(self, index: int, module: str, message: str) -> ModelConfigError:
        return ModelConfigError(f"{self.source}: layer {index} ({module}): {message}")

    def build(
        self, index: int, spec: registry.ModuleSpec, f: int | list[int], n: int, args: Any, chs
    ) -> tuple[nn.Module, int, str]:
        name = spec.name
        positional = list(args) if isinstance(args, list) else []
        keywords = dict(args) if isinstance(args, Mapping) else {}
        c_in = [chs(x) for x in f] if isinstance(f, list) else chs(f)
        role = spec.role
        if role in ("block", "attention") and isinstance(c_in, list):
            raise self.error(index, name, f"takes one input, got 'from' {f}")
        if role == "block":
            if positional:
                c_out = positional.pop(0)
            elif "out_channels" in keywords:
                c_out = keywords.pop("out_channels")
            else:
                raise self.error(index, name, "first argument must be the output channel count")
            if not isinstance(c_out, int) or c_out <= 0:
                raise self.error(
                    index, name, f"output channels must be a positive int, got {c_out!r}"
                )
            c_out = self.scale_channels(index, name, c_out, "output channels")
            positional = [c_in, c_out, *([n] if spec.repeat_aware else []), *positional]
        elif role == "attention":
            positional, c_out = [c_in, *positional], c_in
        elif role == "concat":
            c_out = sum(c_in) if isinstance(c_in, list) else c_in
        elif role == "head":
            keywords["in_channels"] = c_in if isinstance(c_in, list) else [c_in]
            c_out = 0
        else:
            c_out = c_in
        module = self._instantiate(index, spec, positional, keywords, n)
        self.context.update(spec.context)
        return module, c_out, repr(positional)

    def scale_channels(self, index: int, name: str, c: int, what: str) -> int:
        """``make_divisible(min(c, max_channels) * width, 8)``, refused above MAX_CHANNELS."""
        scaled = make_divisible(min(c, self.max_ch) * self.width, 8)
        if scaled > MAX_CHANNELS:
            raise self.error(
                index,
                name,
                f"{scaled} {what} ({min(c, self.max_ch):g} x width {self.width:g}) is more than "
                f"{MAX_CHANNELS}; check the channel count and the scale's width",
            )
        return scaled

    def _instantiate(
        self, index: int, spec: registry.ModuleSpec, args: list, kwargs: dict, n: int
    ) -> nn.Module:
        signature = inspect.signature(spec.cls)
        try:
            bound = signature.bind(*args, **kwargs)
        except TypeError as err:
            raise self._argument_error(index, spec, signature, args, kwargs, err) from None
        for key in spec.scaled_args:  # channel counts the row gives, scaled like c_out
            value = bound.arguments.get(key)
            if value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise self.error(index, spec.name, f"{key} must be a positive int, got {value!r}")
            bound.arguments[key] = self.scale_channels(index, spec.name, value, key)
        for key, value in spec.scale_kwargs.get(self.scale, {}).items():
            bound.arguments[key] = value  # forced at this scale, as Ultralytics does
        for key in spec.context_kwargs:
            if key in self.context and key not in bound.arguments:
                bound.arguments[key] = self.context[key]  # an explicit YAML value wins
        problem = spec.check(dict(bound.arguments)) if spec.check else None
        if problem:
            raise self.error(index, spec.name, problem)
        try:
            with warnings.catch_warnings():
                # A zero-size kernel warns while initialising; the check below names the layer.
                warnings.filterwarnings("ignore", "Initializing zero-element tensors is a no-op")
                if n > 1 and not spec.repeat_aware:
                    copies = (spec.cls(*bound.args, **bound.kwargs) for _ in range(n))
                    module = nn.Sequential(*copies)
                else:
                    module = spec.cls(*bound.args, **bound.kwargs)
        except (TypeError, ValueError) as err:
            raise self.error(
                index, spec.name, f"{err} (arguments {list(bound.arguments)})"
            ) from None
        problem = _primitive_problem(module)
        if problem:
            raise self.error(index, spec.name, f"{problem} (arguments {args})")
        return module

    def _argument_error(self, index, spec, signature, args, kwargs, err) -> ModelConfigError:
        accepted = [p for p in signature.parameters if p not in ("self", "args", "kwargs")]
        unknown = [k for k in kwargs if k not in signature.parameters]
        if unknown:
            hints = []
            for key in unknown:
                close = difflib.get_close_matches(key, accepted, n=3, cutoff=0.5)
                hints.append(f"{key!r}" + (f" (did you mean {', '.join(close)}?)" if close else ""))
            message = f"unknown argument {', '.join(hints)}"
        else:
            message = f"{err}"
        return self.error(
            index, spec.name, f"{message}; {spec.name} takes ({_describe_signature(spec.cls)})"
        )


def _primitive_problem(module: nn.Module) -> str | None:
    """What is wrong with a convolution or pool inside ``module`` (a kernel, stride or dilation
    below 1, a negative padding), or ``None``; torch accepts these and fails only in forward."""
    for name, m in module.named_modules():
        if isinstance(m, nn.modules.conv._ConvNd):
            fields = {"kernel_size": 1, "stride": 1, "dilation": 1, "padding": 0}
        elif isinstance(m, (nn.modules.pooling._MaxPoolNd, nn.modules.pooling._AvgPoolNd)):
            fields = {"kernel_size": 1, "stride": 1, "padding": 0}
        else:
            continue
        for attr, least in fields.items():
            value = getattr(m, attr, None)
            values = value if isinstance(value, (tuple, list)) else [value]
            if any(isinstance(v, numbers.Real) and v < least for v in values):
                shown = values[0] if len(set(values)) == 1 else tuple(values)
                where = f"its {type(m).__name__} '{name}'" if name else type(m).__name__
                return f"{attr} {shown} of {where} must be >= {least}"
    return None


def _check_row(source: str, index: int, row: Any) -> tuple:
    where = f"{source}: layer {index}"
    if not isinstance(row, (list, tuple)) or len(row) not in (3, 4):
        raise ModelConfigError(f"{where}: expected [from, repeats, module, args], got {row!r}")
    f, n, module = row[0], row[1], row[2]
    args = row[3] if len(row) == 4 else []
    if args is None:
        args = []
    froms = f if isinstance(f, list) else [f]
    if not froms or not all(isinstance(x, int) and not isinstance(x, bool) for x in froms):
        raise ModelConfigError(f"{where}: 'from' must be an int or a list of ints, got {f!r}")
    for x in froms:
        absolute = index + x if x < 0 else x
        if not (0 <= absolute < index or (index == 0 and x == -1)):
            raise ModelConfigError(
                f"{where}: 'from' index {x} is out of range (layer {index} can take -1 or "
                f"earlier layers 0..{index - 1})"
            )
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise ModelConfigError(f"{where}: repeats must be a positive int, got {n!r}")
    if not isinstance(module, str):
        raise ModelConfigError(f"{where}: module name must be a string, got {module!r}")
    if not isinstance(args, (list, Mapping)):
        raise ModelConfigError(f"{where}: args must be a list or a mapping, got {args!r}")
    return f, n, module, args


def _positive(value: Any, allow_inf: bool = False) -> bool:
    """A real number > 0 (finite unless ``allow_inf``); bools and strings are not."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return False
    return value > 0 and (math.isfinite(value) or (allow_inf and value == math.inf))


def _select_scale(data: Mapping[str, Any], source: str, scale: str | None) -> tuple:
    scales = data.get("scales")
    if scales:
        if not isinstance(scales, Mapping):
            raise ModelConfigError(f"{source}: 'scales' must map a scale name to [d, w, max_ch]")
        scale = scale or data.get("scale") or next(iter(scales))
        if scale not in scales:
            raise ModelConfigError(
                f"{source}: unknown scale {scale!r}; available: {', '.join(map(str, scales))}"
            )
        entry = scales[scale]
        if not isinstance(entry, (list, tuple)) or len(entry) != 3:
            raise ModelConfigError(
                f"{source}: scales.{scale} must be [depth, width, max_channels], got {entry!r} "
                f"(e.g. {scale}: [0.33, 0.25, 1024])"
            )
        for what, value in zip(("depth", "width", "max_channels"), entry):
            if not _positive(value, allow_inf=what == "max_channels"):
                raise ModelConfigError(
                    f"{source}: scales.{scale}: {what} must be > 0, got {value!r}"
                )
        depth, width, max_ch = entry
        return scale, float(depth), float(width), float(max_ch)
    for key in ("depth_multiple", "width_multiple"):
        if not _positive(data.get(key, 1.0)):
            raise ModelConfigError(f"{source}: {key} must be > 0, got {data[key]!r}")
    depth = float(data.get("depth_multiple", 1.0))
    width = float(data.get("width_multiple", 1.0))
    return scale, depth, width, math.inf


def _apply_activation(model: nn.Module, spec: Any, source: str) -> None:
    """Replace the SiLU inside every Conv by the activation a YAML's ``activation:`` names."""
    name = re.sub(r"^(torch\.)?nn\.|\(\)$", "", str(spec)).strip()
    if name not in ACTIVATIONS:
        raise ModelConfigError(
            f"{source}: activation {spec!r} is not supported; use one of {', '.join(ACTIVATIONS)}"
        )
    for module in model.modules():
        if isinstance(module, Conv) and isinstance(module.act, nn.SiLU):
            module.act = ACTIVATIONS[name]()


def build_model(
    cfg: str | Path | Mapping[str, Any],
    nc: int | None = None,
    scale: str | None = None,
    *,
    names: Sequence[str] | Mapping[int, str] | None = None,
    in_channels: int = 3,
    verbose: bool = False,
) -> DetectionModel:
    """Build a detector from a model YAML path, a config name or an already-loaded mapping.

    Args:
        cfg: ``configs/models/yolov8.yaml``, a name such as ``yolov8n.yaml`` (the scale is read
            from the name), or a mapping in the same format.
        nc: Number of classes; overrides the YAML's ``nc``.
        scale: Scale key of ``scales`` (``n``, ``s``, ...); overrides name and YAML.
        names: Class names (list or id → name mapping); defaults to the YAML's or ``"0".."nc-1"``.
        in_channels: Image channels.
        verbose: Print the per-layer table.

    Returns:
        A :class:`~fruitnet.models.model.DetectionModel` (``stride``, ``names``, ``yaml`` set).

    Raises:
        ModelConfigError: For unknown modules/arguments, bad rows or ``from`` indices, values
            outside the bounds of the module docstring, or a graph whose stride probe fails
            (the message names the file, the layer and the value).
    """
    data, source, name_scale = load_model_yaml(cfg)
    for key in ("backbone", "head"):
        if not isinstance(data.get(key, []), list):
            raise ModelConfigError(f"{source}: '{key}' must be a list of rows")
    rows = list(data.get("backbone") or []) + list(data.get("head") or [])
    if not rows:
        raise ModelConfigError(f"{source}: no layers; expected 'backbone' and 'head' lists")
    if nc is not None:
        data["nc"] = nc
    data.setdefault("nc", 80)
    nc = data["nc"]
    if isinstance(nc, bool) or not isinstance(nc, numbers.Integral) or not 1 <= nc <= MAX_CLASSES:
        raise ModelConfigError(f"{source}: nc must be an integer in [1, {MAX_CLASSES}], got {nc!r}")
    data["nc"] = int(nc)
    data["ch"] = in_channels
    # An explicit scale wins, then the YAML's own ``scale:``, then the one in the file name.
    scale, depth, width, max_ch = _select_scale(
        data, source, scale or data.get("scale") or name_scale
    )
    data["scale"] = scale
    top = {k: v for k, v in data.items()}
    builder = _RowBuilder(source, scale, width, max_ch)
    out_channels: list[int] = []

    def channels_of(x: int, index: int) -> int:
        return in_channels if (index == 0 and x == -1) else out_channels[x]

    layers, save, table = [], set(), []
    for i, row in enumerate(rows):
        f, n, module_name, args = _check_row(source, i, row)
        try:
            spec = registry.get(module_name)
        except registry.UnknownModuleError as err:
            raise ModelConfigError(f"{source}: layer {i}: {err}") from None
        n_yaml, n = n, scale_repeats(n, depth)
        if n > MAX_REPEATS:
            raise builder.error(
                i,
                spec.name,
                f"{n} repeats ({n_yaml} x depth {depth:g}) is more than "
                f"{MAX_REPEATS}; check the repeats and the scale's depth",
            )
        args = _resolve_arg(args, top) if isinstance(args, (list, Mapping)) else dict(args)
        module, c_out, shown = builder.build(i, spec, f, n, args, lambda x, i=i: channels_of(x, i))
        module.i, module.f, module.type = i, f, spec.name
        layers.append(module)
        out_channels.append(c_out)
        save.update(i + x if x < 0 else x for x in (f if isinstance(f, list) else [f]) if x != -1)
        table.append((i, f, n, spec.name, shown))

    if data.get("activation"):
        _apply_activation(nn.ModuleList(layers), data["activation"], source)
    model = DetectionModel(layers, sorted(save), data, names=names, table=table)
    if verbose:
        print(model.info())
    return model


def list_modules(role: str | None = None) -> list[str]:
    """Every module a model YAML may name (built-ins registered), optionally of one ``role``."""
    return registry.list_modules(role)
