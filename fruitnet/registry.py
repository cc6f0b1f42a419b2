"""The module registry: the only way a name written in a YAML file becomes a ``torch.nn.Module``.

Contract
--------
Every block usable from a model YAML is a class decorated with :func:`register`. The decorator
records, next to the class, the few facts the builder needs to turn a YAML row
``[from, repeats, module, args]`` into constructor arguments without knowing the class:

``role``
    How input/output channels are derived:

    * ``"block"``: the constructor is ``cls(in_channels, out_channels, *args)``. ``args[0]`` of the
      YAML row is the output channel count and is scaled by the model width (as Ultralytics'
      ``parse_model``; see ``docs/reference.md``).
    * ``"attention"``: the constructor is ``cls(channels, *args)``; the channel count comes from the
      input, the YAML args are the module's own hyper-parameters (reduction, kernel size ...).
      Output channels equal input channels.
    * ``"concat"``: takes several inputs; output channels are the sum of the inputs' channels.
    * ``"head"``: the constructor is ``cls(*args, in_channels=[c, ...])`` with one channel count per
      input level (e.g. ``Detect(nc, in_channels=[64, 128, 256])``).
    * ``"passthrough"``: the constructor takes the YAML args unchanged; output channels equal input
      channels (``nn.Upsample``, ``nn.Identity``).

``repeat_aware``
    The block loops internally: the (depth-scaled) ``repeats`` is passed as the third positional
    argument (``cls(c1, c2, n, *args)``) instead of stacking ``n`` copies sequentially.

``scale_kwargs``
    Keyword arguments forced at given model scales, e.g. C3k2 uses ``c3k=True`` at scales m/l/x.

``context`` / ``context_kwargs``
    ``context`` is what building this module implies for modules built after it (C3k2 marks a
    YOLO11-family graph); a later module whose ``context_kwargs`` names such a key receives it as a
    keyword argument unless the YAML sets it. This is how the ``Detect`` head picks its YOLO11
    class branch from the graph it sits on, without the builder knowing either class.

``scaled_args``
    Names of further constructor arguments that are channel counts and are width-scaled like a
    block's output channels (``make_divisible(min(c, max_channels) * width, 8)``) when the YAML
    row gives them, e.g. the prototype channels ``npr`` of ``Segment`` (yolov8n: 256 → 64). A
    default the row leaves out is used as is.

``check``
    Optional ``check(arguments) -> str | None``, called with the bound constructor arguments
    (name → value) before the module is built: it returns what is wrong (one clause naming the
    argument and its value, e.g. ``"scale_factor must be in (0, 64], got 0"``) or ``None``. For
    values torch accepts at construction and fails on (or allocates absurdly for) in forward.

Names are matched exactly; aliases cover common spellings (``C2f_Faster``, ``CA``). Duplicate names
raise at import time. :func:`get` raises :class:`UnknownModuleError` with up to three close matches.

Example:
    >>> import fruitnet
    >>> fruitnet.registry.get("C2f").role
    'block'
"""

from __future__ import annotations

import difflib
import inspect
import math
import numbers
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import torch.nn as nn

ROLES = ("block", "attention", "concat", "head", "passthrough")


@dataclass(frozen=True)
class ModuleSpec:
    """What the builder needs to know about a registered module class."""

    name: str
    cls: type[nn.Module]
    role: str = "block"
    repeat_aware: bool = False
    scale_kwargs: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    context: Mapping[str, Any] = field(default_factory=dict)
    context_kwargs: tuple[str, ...] = ()
    aliases: tuple[str, ...] = ()
    scaled_args: tuple[str, ...] = ()
    check: Callable[[Mapping[str, Any]], str | None] | None = None

    @property
    def parameters(self) -> dict[str, inspect.Parameter]:
        """Constructor parameters of the class, by name (``self`` excluded)."""
        return dict(inspect.signature(self.cls.__init__).parameters)  # type: ignore[misc]


class UnknownModuleError(KeyError):
    """A module name that is not registered; the message lists close matches."""

    def __str__(self) -> str:  # KeyError quotes its message; show it plain.
        return str(self.args[0])


_REGISTRY: dict[str, ModuleSpec] = {}


def register(
    name: str | None = None,
    *,
    role: str = "block",
    repeat_aware: bool = False,
    aliases: Iterable[str] = (),
    scale_kwargs: Mapping[str, Mapping[str, Any]] | None = None,
    context: Mapping[str, Any] | None = None,
    context_kwargs: Iterable[str] = (),
    scaled_args: Iterable[str] = (),
    check: Callable[[Mapping[str, Any]], str | None] | None = None,
) -> Callable[[type[nn.Module]], type[nn.Module]]:
    """Class decorator that makes a module available to model YAMLs.

    Args:
        name: Registry name, as the field writes it (defaults to the class name).
        role: One of ``block``, ``attention``, ``concat``, ``head``, ``passthrough`` (module doc).
        repeat_aware: Whether the class takes ``repeats`` as its third positional argument.
        aliases: Other accepted spellings.
        scale_kwargs: ``{"m": {"c3k": True}, "l": {...}}``: keyword arguments forced per scale.
        context: Facts this module contributes to modules built after it.
        context_kwargs: Keyword arguments this module accepts from the build context.
        scaled_args: Constructor arguments width-scaled like output channels (module doc).
        check: Validates the bound constructor arguments before building (module docstring).

    Returns:
        The decorator; it returns the class unchanged.

    Raises:
        ValueError: On an unknown role, a name/alias that is already registered or a
            ``scaled_args`` name the constructor does not take.
    """
    if role not in ROLES:
        raise ValueError(f"register: role must be one of {ROLES}, got {role!r}")
    scaled_args = tuple(scaled_args)

    def decorator(cls: type[nn.Module]) -> type[nn.Module]:
        params = inspect.signature(cls.__init__).parameters
        unknown = [a for a in scaled_args if a not in params]
        if unknown:
            raise ValueError(f"register: {cls.__qualname__} has no argument(s) {unknown} to scale")
        spec = ModuleSpec(
            name=name or cls.__name__,
            cls=cls,
            role=role,
            repeat_aware=repeat_aware,
            scale_kwargs=dict(scale_kwargs or {}),
            context=dict(context or {}),
            context_kwargs=tuple(context_kwargs),
            aliases=tuple(aliases),
            scaled_args=scaled_args,
            check=check,
        )
        for key in (spec.name, *spec.aliases):
            if key in _REGISTRY:
                other = _REGISTRY[key].cls
                raise ValueError(
                    f"register: name {key!r} for {cls.__module__}.{cls.__qualname__} is already "
                    f"registered by {other.__module__}.{other.__qualname__}"
                )
        for key in (spec.name, *spec.aliases):
            _REGISTRY[key] = spec
        return cls

    return decorator


def _strip_namespace(name: str) -> str:
    """``nn.Upsample`` and ``torch.nn.Upsample`` are written by Ultralytics YAMLs; keep the tail."""
    for prefix in ("torch.nn.", "nn."):
        if name.startswith(prefix):
            return name[len(prefix) :]
    return name


def close_matches(name: str, n: int = 3) -> list[str]:
    """Registered names closest to ``name`` (case-insensitive), best first."""
    lowered = {key.lower(): key for key in _REGISTRY}
    hits = difflib.get_close_matches(_strip_namespace(name).lower(), lowered, n=n, cutoff=0.5)
    return [lowered[h] for h in hits]


def get(name: str) -> ModuleSpec:
    """Look up a registered module by name or alias.

    Raises:
        UnknownModuleError: With up to three close matches in the message.
    """
    if not isinstance(name, str):
        raise UnknownModuleError(f"module name must be a string, got {name!r}")
    spec = _REGISTRY.get(name) or _REGISTRY.get(_strip_namespace(name))
    if spec is None:
        hint = close_matches(name)
        did_you_mean = f"; did you mean {', '.join(hint)}?" if hint else ""
        raise UnknownModuleError(f"unknown module {name!r}{did_you_mean}")
    return spec


def list_modules(role: str | None = None) -> list[str]:
    """Sorted canonical names of registered modules (aliases excluded), optionally by role."""
    names = {spec.name for spec in _REGISTRY.values() if role is None or spec.role == role}
    return sorted(names)


def specs() -> list[ModuleSpec]:
    """One :class:`ModuleSpec` per registered class, sorted by name."""
    return [get(name) for name in list_modules()]


#: Largest ``nn.Upsample`` scale factor a model YAML may use: the field uses 2 (FPN necks) and at
#: most 32 (stride-32 features back to full resolution); 1e6 would ask for petabytes.
MAX_UPSAMPLE = 64
#: Largest ``nn.Upsample`` output side (``fruitnet.config.MAX_IMGSZ``).
MAX_UPSAMPLE_SIZE = 8192


def _numbers(value: Any) -> list[Any]:
    return list(value) if isinstance(value, (list, tuple)) else [value]


def _real(v: Any) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)


def _check_upsample(arguments: Mapping[str, Any]) -> str | None:
    """``nn.Upsample`` needs a size or a scale factor; torch takes 0 or 1e6 and fails in forward."""
    size, factor = arguments.get("size"), arguments.get("scale_factor")
    if factor is not None:
        if not all(_real(v) and 0 < v <= MAX_UPSAMPLE for v in _numbers(factor)):
            return f"scale_factor must be in (0, {MAX_UPSAMPLE}], got {factor!r}"
    elif size is not None:
        ok = (isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= MAX_UPSAMPLE_SIZE
              for v in _numbers(size))  # fmt: skip
        if not all(ok):
            return f"size must be integers in [1, {MAX_UPSAMPLE_SIZE}], got {size!r}"
    else:
        return "needs a size or a scale_factor (e.g. [None, 2, nearest]), got neither"
    return None


register("Upsample", role="passthrough", check=_check_upsample)(nn.Upsample)
register("Identity", role="passthrough")(nn.Identity)
