"""Configs: YAML loading, ``base:`` merge, dotted overrides, name resolution and the defaults.

Three kinds of config ship with fruitnet in ``configs/`` (a top-level folder of the repository,
installed inside the package as ``fruitnet/configs``): ``models/`` (Ultralytics layer-list
graphs, :mod:`fruitnet.models.builder`), ``experiments/`` (model + data + train + augment,
:mod:`fruitnet.engine.experiment`) and ``ablations/`` (:mod:`fruitnet.ablation.spec`), beside
``defaults.yaml``, the one home of every default value (:func:`defaults`).

:func:`resolve_config` is the one function that turns a config *name* into a file: a path, a
bare name in the shipped folder, or a model name with its scale letter (``yolov8n.yaml`` is
``models/yolov8.yaml`` at scale ``n``). Only ``yaml.safe_load`` is used.
"""

from __future__ import annotations

import copy
import difflib
import functools
import os
import re
import sys
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, Union

import yaml

from fruitnet.errors import AblationError, ConfigError, ModelConfigError

PACKAGE_ROOT = Path(__file__).resolve().parent
#: ``<name><digits><scale letter><suffix>``: ``yolov8n``, ``yolo11s-seg``.
SCALE_IN_NAME = re.compile(r"^(.*?\d+)([nslmx])((?:[-_].*)?)$")
KINDS = {"models": "model config", "experiments": "experiment config",
         "ablations": "ablation config"}  # fmt: skip
_KIND_ERRORS = {"models": ModelConfigError, "ablations": AblationError}
#: An override: ``"train.epochs=50"`` (the value parsed as YAML) or ``("train.epochs", 50)``.
Override = Union[str, tuple[str, Any]]  # noqa: UP007 (a runtime alias)


def config_root() -> Path:
    """The folder of shipped configs: ``fruitnet/configs`` in an installed package, else the
    repository's top-level ``configs/`` (a source checkout or an editable install).

    Raises:
        ConfigError: Neither holds ``defaults.yaml`` (a broken installation).
    """
    for candidate in (PACKAGE_ROOT / "configs", PACKAGE_ROOT.parent / "configs"):
        if (candidate / "defaults.yaml").is_file():
            return candidate
    raise ConfigError(
        f"fruitnet's configs not found (looked in {PACKAGE_ROOT / 'configs'} and "
        f"{PACKAGE_ROOT.parent / 'configs'}); reinstall fruitnet"
    )


@functools.lru_cache(maxsize=1)
def _defaults() -> dict[str, Any]:
    return load_yaml(config_root() / "defaults.yaml")


def defaults(section: str | None = None) -> Any:
    """A copy of ``configs/defaults.yaml``, or of one section (``train``, ``predict``, ...)."""
    data = _defaults()
    return copy.deepcopy(data if section is None else data[section])


def fill_defaults(section: str, **values: Any) -> tuple[Any, ...]:
    """``values`` in the order given, each ``None`` replaced by ``defaults()[section][key]``.

    Example:
        >>> fill_defaults("predict", conf=None, iou=0.5)
        (0.25, 0.5)
    """
    table = _defaults()[section]
    return tuple(table[key] if value is None else value for key, value in values.items())


def scale_from_name(name: str | os.PathLike) -> tuple[str, str | None]:
    """``yolov8n.yaml`` → (``yolov8.yaml``, ``"n"``); a name without a scale letter is kept."""
    path = Path(name)
    match = SCALE_IN_NAME.match(path.stem)
    if not match:
        return path.name, None
    return f"{match.group(1)}{match.group(3)}{path.suffix}", match.group(2)


def resolve_config(
    name: str | os.PathLike, kind: str | None, base_dir: str | os.PathLike | None = None
) -> tuple[Path, str | None]:
    """The file a config name means, and the model scale its name carries.

    Args:
        name: A path, or a bare file name (``yolov8.yaml``, ``default.yaml``).
        kind: The shipped folder to search (``models``, ``experiments``, ``ablations``), or
            ``None`` for a file that is only a path (a data YAML).
        base_dir: The folder of the config file that names ``name``. Inside a config file, a bare
            name means a shipped config first (so an experiment named like its model never
            resolves to itself); given directly (command line, API), a file in the working
            directory comes first.

    Returns:
        ``(absolute path, scale letter or None)``. For models a scale letter in the name
        (``yolov8n.yaml``) is returned; if no file has the full name, the name without it
        (``yolov8.yaml``) is looked up.

    Raises:
        ConfigError: Nothing found (:class:`ModelConfigError` for models,
            :class:`AblationError` for ablations); the message lists where it looked and close
            matches from the shipped folder.
    """
    text = os.fspath(name)
    path = Path(text).expanduser()
    shipped = config_root() / kind if kind else None
    names = [path.name]
    scale = scale_from_name(path)[1] if kind == "models" else None
    if scale is not None:
        names.append(scale_from_name(path)[0])  # yolov8n.yaml → yolov8.yaml
    if path.is_absolute():
        candidates = [path.with_name(n) for n in names]
    elif os.sep in text or "/" in text or shipped is None:  # a path, not a bare name
        roots = [Path(base_dir)] if base_dir else []
        candidates = [r / path.with_name(n) for r in [*roots, Path.cwd()] for n in names]
    elif base_dir:  # a bare name inside a config file: the shipped configs first
        candidates = [shipped / n for n in names]
        candidates += [r / n for r in (Path(base_dir), Path.cwd()) for n in names]
    else:  # a bare name given directly: the working directory first, per name
        candidates = [c for n in names for c in (Path.cwd() / n, shipped / n)]
    for candidate in candidates:
        if candidate.is_file():
            return candidate.resolve(), scale
    tried = candidates
    what = KINDS.get(kind or "", "file")
    hint = ""
    if shipped is not None and shipped.is_dir():
        known = sorted(p.name for p in shipped.glob("*.yaml"))
        close = difflib.get_close_matches(path.name, known, n=3, cutoff=0.5)
        hint = f"; did you mean {', '.join(close)}?" if close else ""
    where = ", ".join(str(p.parent) for p in dict.fromkeys(tried))
    error = _KIND_ERRORS.get(kind or "", ConfigError)
    raise error(f"{text}: {what} not found (looked in {where}){hint}")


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
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file (cannot decode it as UTF-8 YAML)") from None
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


def parse_override(item: Override) -> tuple[list[str], Any]:
    """``"train.epochs=50"`` or ``("train.epochs", 50)`` → (``["train", "epochs"]``, ``50``).

    A string's value is parsed as YAML (``50`` is an int); a pair's value is used as given, so a
    typed command-line flag keeps its type (``--name 001`` stays the string ``"001"``).
    """
    if isinstance(item, tuple):
        key, value = item
        keys = [k for k in str(key).split(".") if k]
        if not keys:
            raise ConfigError(f"override {item!r}: empty key")
        return keys, value
    text = item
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


def apply_overrides(cfg: Mapping[str, Any], overrides: Iterable[Override]) -> dict[str, Any]:
    """Apply dotted overrides (:data:`Override`) to a copy of ``cfg``.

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


#: The largest network input side fruitnet accepts (an 8K frame's long side).
MAX_IMGSZ = 8192


def check_thresholds(where: str = "", **values: float | int | None) -> None:
    """Refuse detection thresholds a run cannot use: ``conf`` and ``iou`` must be finite numbers
    in ``[0, 1]``, ``max_det`` a positive integer (``None`` values are skipped).

    Raises:
        ConfigError: Naming ``where`` (e.g. ``"--conf"`` or ``"predict"``), the key and the value.
    """
    prefix = f"{where}: " if where else ""
    for key, value in values.items():
        if value is None:
            continue
        if key == "max_det":
            ok = isinstance(value, int) and not isinstance(value, bool) and value >= 1
            if not ok:
                raise ConfigError(f"{prefix}max_det must be a positive integer, got {value!r}")
            continue
        try:
            number = float(value)
        except (TypeError, ValueError):
            number = float("nan")
        if not (0.0 <= number <= 1.0):  # also refuses NaN
            raise ConfigError(f"{prefix}{key} must be a number in [0, 1], got {value!r}")


def check_imgsz(imgsz: int, stride: int, what: str = "imgsz") -> int:
    """A network input size rounded up to a multiple of ``stride`` (a one-line notice on stderr
    when it changes), after refusing sizes that are not a positive integer up to
    :data:`MAX_IMGSZ`.

    Raises:
        ConfigError: For a size that is not an integer in ``[1, MAX_IMGSZ]``.
    """
    if isinstance(imgsz, bool) or not isinstance(imgsz, int) or not 1 <= imgsz <= MAX_IMGSZ:
        raise ConfigError(f"{what} must be an integer in [1, {MAX_IMGSZ}], got {imgsz!r}")
    rounded = -(-imgsz // stride) * stride
    if rounded != imgsz:
        print(f"note: {what} {imgsz} is not a multiple of the model stride {stride}; using "
              f"{rounded}", file=sys.stderr)  # fmt: skip
    return rounded
