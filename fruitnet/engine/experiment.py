"""Experiment configs: model, data, training hyper-parameters and augmentation in one mapping.

An experiment YAML has up to four sections, states only what differs from
``configs/defaults.yaml`` (:func:`fruitnet.config.defaults`) and may inherit from one ``base:``
file::

    base: default.yaml          # optional, relative to this file
    model: yolov8s.yaml         # or {cfg: yolov8.yaml, scale: s}
    data: data.yaml             # null = the embedded synthetic orchard; or synthetic-seg, ...
    train: {epochs: 30, imgsz: 640}
    augment: {close_mosaic: 5}

A *model* YAML (one with ``backbone``/``head`` lists) is accepted in its place: it becomes
``model.cfg`` and every other value takes its default. Overrides are ``key=value`` strings or
``(key, value)`` pairs (:data:`fruitnet.config.Override`); dotted keys address a section
(``train.epochs=5``), bare keys are routed to the section that defines them (``epochs=5`` →
``train.epochs``, ``mosaic=0`` → ``augment.mosaic``, ``scale=s`` → ``model.scale`` while
``scale=0.5`` → ``augment.scale``, ``data=x.yaml`` → ``data``). The resolved mapping (all
defaults filled, the model file and data YAML absolute, the model's scale explicit) is what a run
saves as ``config.yaml`` and what ``--resume`` reads back (:func:`resume_experiment`: only
:data:`RESUMABLE` keys may change then).
"""

from __future__ import annotations

import copy
import difflib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from fruitnet.config import (
    Override,
    apply_overrides,
    defaults,
    load_with_base,
    parse_override,
    resolve_config,
)
from fruitnet.data.config import DATA_NAMES
from fruitnet.errors import ConfigError

SECTIONS = ("model", "data", "train", "augment")
#: What may change when a run is resumed: the length of the run and where it computes. Anything
#: else would make the resumed epochs train something other than the run's saved config.
RESUMABLE = ("train.epochs", "train.device", "train.workers", "train.threads", "train.plots")
_MISSING = object()
MODEL_SCALES = ("n", "s", "m", "l", "x", "t", "c", "e", "b")


def is_model_yaml(data: Mapping[str, Any]) -> bool:
    """True for an Ultralytics-style model graph (``backbone``/``head`` lists)."""
    return "backbone" in data or "head" in data


def _route(item: Override, known: Mapping[str, Any]) -> tuple[str, Any]:
    """An override as a ``(dotted key, value)`` pair, a bare key routed to its section."""
    keys, value = parse_override(item)
    key = ".".join(keys)
    if len(keys) > 1 or key in SECTIONS:
        return key, value
    if key == "scale" and value in MODEL_SCALES:  # scale=n: the model; scale=0.5: augmentation
        return "model.scale", value
    for section in ("train", "augment"):
        if key in known[section]:
            return f"{section}.{key}", value
    if key in ("scale", "cfg", "nc"):
        return f"model.{key}", value
    names = sorted([*known["train"], *known["augment"], "scale", "cfg", "data"])
    close = difflib.get_close_matches(key, names, n=3)
    hint = f"; did you mean {', '.join(close)}?" if close else ""
    raise ConfigError(f"override {item!r}: unknown key {key!r}{hint}")


def _check(cfg: dict[str, Any], known: Mapping[str, Any], source: str) -> None:
    unknown = set(cfg) - set(SECTIONS) - {"name", "description"}
    if unknown:
        raise ConfigError(
            f"{source}: unknown top-level keys {sorted(unknown)}; expected {SECTIONS}"
        )
    for key in ("model", "train", "augment"):
        if not isinstance(cfg.get(key), dict):
            raise ConfigError(f"{source}: '{key}' must be a mapping")
    for section in ("train", "augment"):
        bad = set(cfg[section]) - set(known[section])
        if bad:
            raise ConfigError(f"{source}: unknown {section} keys {sorted(bad)}")
    if cfg["train"]["optimizer"] not in ("SGD", "AdamW", "Adam"):
        raise ConfigError(f"{source}: train.optimizer must be SGD, AdamW or Adam")
    if cfg["train"]["schedule"] not in ("linear", "cosine"):
        raise ConfigError(f"{source}: train.schedule must be linear or cosine")
    workers = cfg["train"]["workers"]
    if workers != "auto" and not (isinstance(workers, int) and workers >= 0):
        raise ConfigError(f"{source}: train.workers must be 'auto' or an integer >= 0")
    for key in ("batch", "imgsz", "epochs"):
        if not isinstance(cfg["train"][key], int) or cfg["train"][key] < 1:
            raise ConfigError(f"{source}: train.{key} must be a positive integer")


def _read(config: str | Path | Mapping[str, Any]) -> tuple[dict[str, Any], str, Path | None]:
    """The raw experiment a config names (a model YAML becomes ``{"model": ...}``), its name for
    messages and its folder."""
    if isinstance(config, Mapping):
        raw = copy.deepcopy(dict(config))
        return ({"model": {"cfg": raw}} if is_model_yaml(raw) else raw), "<dict>", None
    try:
        path, scale = resolve_config(config, "experiments")
    except ConfigError:
        try:
            path, scale = resolve_config(config, "models")
        except ConfigError:
            raise ConfigError(
                f"{config}: neither an experiment (configs/experiments/) nor a model config "
                "(configs/models/), nor a file"
            ) from None
    raw = load_with_base(path)
    if is_model_yaml(raw):  # a model YAML trains with the default experiment
        raw = {"model": {"cfg": str(path), "scale": scale}}
    return raw, str(path), path.parent


def load_experiment(
    config: str | Path | Mapping[str, Any] | None = None, overrides: Iterable[Override] = ()
) -> dict[str, Any]:
    """Resolve an experiment or model YAML (or mapping) plus overrides into a full config.

    Args:
        config: An experiment YAML (a path or a name in ``configs/experiments/``), a model YAML
            (a path, or a name such as ``yolov8n.yaml``), a mapping in either form, or ``None``
            for the defaults.
        overrides: ``key=value`` strings or ``(key, value)`` pairs (module docstring).

    Returns:
        ``{"model": {"cfg": path, "scale": str}, "data": str | mapping | None, "train": {...},
        "augment": {...}}``.

    Raises:
        ConfigError: Unknown keys, bad values or missing files (one-line message).
    """
    known = defaults()
    cfg = {key: known[key] for key in SECTIONS}
    source, base_dir = "<defaults>", None
    if config is not None:
        raw, source, base_dir = _read(config)
        for key, value in raw.items():
            if key == "model" and isinstance(value, (str, Path)):
                value = {"cfg": str(value), "scale": None}  # `model: yolov8s.yaml`
            if key in ("train", "augment", "model") and isinstance(value, Mapping):
                cfg[key].update(copy.deepcopy(dict(value)))
            else:
                cfg[key] = copy.deepcopy(value)
    cfg = apply_overrides(cfg, [_route(o, known) for o in overrides])
    _check(cfg, known, source)
    model = cfg["model"]
    if isinstance(model.get("cfg"), (str, Path)):
        path, name_scale = resolve_config(model["cfg"], "models", base_dir)
        model["cfg"], model["scale"] = str(path), model.get("scale") or name_scale
    data = cfg.get("data")
    if isinstance(data, (str, Path)) and data and str(data) not in DATA_NAMES:
        cfg["data"] = str(resolve_config(data, None, base_dir)[0])
    return cfg


def resume_experiment(
    saved: Mapping[str, Any], overrides: Iterable[Override] = (), source: str = "--resume"
) -> dict[str, Any]:
    """The saved config of a run to resume, with the :data:`RESUMABLE` overrides applied.

    ``train.epochs`` is the new total: a larger value extends the run (the learning-rate schedule
    and the mosaic closing are recomputed for the new total from the resumed epoch on).

    Args:
        saved: The ``train_cfg`` of the run's ``last.pt``.
        overrides: ``key=value`` strings or ``(key, value)`` pairs (as for
            :func:`load_experiment`).
        source: The checkpoint, for messages.

    Raises:
        ConfigError: An override of any other key that changes its value, or a bad value.
    """
    known = defaults()
    cfg = copy.deepcopy(dict(saved))
    routed = [_route(o, known) for o in overrides]
    for key, value in routed:
        if key in RESUMABLE:
            continue
        node: Any = cfg
        for part in key.split("."):
            node = node.get(part, _MISSING) if isinstance(node, Mapping) else _MISSING
        if node != value:
            allowed = ", ".join(k.split(".", 1)[1] for k in RESUMABLE)
            raise ConfigError(
                f"{key} cannot change on --resume ({source} continues its saved config, "
                f"{key} = {node if node is not _MISSING else 'unset'}); only {allowed} may. "
                "Start a new run to change it"
            )
    cfg = apply_overrides(cfg, routed)
    _check(cfg, known, source)
    return cfg
