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

    Returns:
        The decorator; it returns the class unchanged.

    Raises:
        ValueError: On an unknown role or a name/alias that is already registered.
    """
    if role not in ROLES:
        raise ValueError(f"register: role must be one of {ROLES}, got {role!r}")

    def decorator(cls: type[nn.Module]) -> type[nn.Module]:
        spec = ModuleSpec(
            name=name or cls.__name__,
            cls=cls,
            role=role,
            repeat_aware=repeat_aware,
            scale_kwargs=dict(scale_kwargs or {}),
            context=dict(context or {}),
            context_kwargs=tuple(context_kwargs),
            aliases=tuple(aliases),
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


register("Upsample", role="passthrough")(nn.Upsample)
register("Identity", role="passthrough")(nn.Identity)
