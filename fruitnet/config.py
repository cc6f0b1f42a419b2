"""YAML loading for model and experiment configs: safe parsing, ``base:`` merge, dotted overrides.

Model graphs use the Ultralytics layer-list format (see :mod:`fruitnet.builder`). Experiment configs
are plain mappings (``model``, ``data``, ``train``, ``augment``, ...) that may name one ``base:``
file to inherit from; the base chain is resolved relative to each file, deep-merged, and then
command-line overrides such as ``train.epochs=50`` are applied. Only ``yaml.safe_load`` is used.
"""

from __future__ import annotations

import copy
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml

PACKAGE_ROOT = Path(__file__).resolve().parent
REPO_ROOT = PACKAGE_ROOT.parent
CONFIG_ROOT = REPO_ROOT / "configs"


class ConfigError(ValueError):
    """A config file or override that cannot be used; the message names the file and the fix."""


def load_yaml(path: str | Path) -> dict[str, Any]:
    """Read a YAML file that must contain a mapping.

    Raises:
        ConfigError: If the file is missing, is not valid YAML, or is not a mapping.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: file not found")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark else ""
        raise ConfigError(f"{path}: invalid YAML{where}: {getattr(err, 'problem', err)}") from None
    if data is None:
        raise ConfigError(f"{path}: file is empty; expected a YAML mapping")
    if not isinstance(data, Mapping):
        raise ConfigError(
            f"{path}: expected a YAML mapping at the top level, got {type(data).__name__}"
        )
    return dict(data)


def deep_merge(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """Recursively merge ``override`` into a copy of ``base`` (mappings merge, others replace)."""
    out = copy.deepcopy(dict(base))
    for key, value in override.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def load_with_base(path: str | Path, _seen: tuple[Path, ...] = ()) -> dict[str, Any]:
    """Load a YAML mapping and merge it over the file its ``base:`` key names (if any).

    ``base`` is resolved relative to the file that names it. Cycles raise :class:`ConfigError`.
    """
    path = Path(path).resolve()
    if path in _seen:
        chain = " -> ".join(str(p) for p in (*_seen, path))
        raise ConfigError(f"{path}: base cycle: {chain}")
    data = load_yaml(path)
    base = data.pop("base", None)
    if base is None:
        return data
    if not isinstance(base, str):
        raise ConfigError(f"{path}: 'base' must be one file path, got {base!r}")
    base_path = (path.parent / base).resolve()
    if not base_path.is_file():
        raise ConfigError(f"{path}: base file {base!r} not found (looked at {base_path})")
    return deep_merge(load_with_base(base_path, (*_seen, path)), data)


def parse_override(text: str) -> tuple[list[str], Any]:
    """Split ``"train.epochs=50"`` into (``["train", "epochs"]``, ``50``); the value is YAML."""
    if "=" not in text:
        raise ConfigError(f"override {text!r}: expected key=value (e.g. train.epochs=50)")
    key, raw = text.split("=", 1)
    keys = [k for k in key.strip().split(".") if k]
    if not keys:
        raise ConfigError(f"override {text!r}: empty key")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    return keys, value


def apply_overrides(cfg: Mapping[str, Any], overrides: Iterable[str]) -> dict[str, Any]:
    """Apply dotted ``key=value`` overrides to a copy of ``cfg``.

    Intermediate mappings are created when missing; overriding into a non-mapping raises.
    """
    out = copy.deepcopy(dict(cfg))
    for text in overrides:
        keys, value = parse_override(text)
        node = out
        for i, key in enumerate(keys[:-1]):
            child = node.setdefault(key, {})
            if not isinstance(child, dict):
                dotted = ".".join(keys[: i + 1])
                raise ConfigError(f"override {text!r}: {dotted} is {child!r}, not a mapping")
            node = child
        node[keys[-1]] = value
    return out


def find_config(name: str | Path, folder: str = "models") -> Path:
    """Resolve a config path: an existing path as given, else a file in ``configs/<folder>/``.

    ``yolov8n.yaml`` resolves to ``configs/models/yolov8.yaml`` with the scale taken from the name
    by the builder; this function only finds the file.
    """
    path = Path(name)
    if path.is_file():
        return path
    candidate = CONFIG_ROOT / folder / path.name
    if candidate.is_file():
        return candidate
    return path
