"""Experiment configs: model, data, training hyper-parameters and augmentation in one mapping.

An experiment YAML has up to four sections and may inherit from one ``base:`` file::

    base: default.yaml          # optional, relative to this file
    model: {cfg: yolov8.yaml, scale: n}
    data: null                  # a data YAML; null = the embedded synthetic orchard dataset
    train: {epochs: 30, batch: 16, imgsz: 320, optimizer: SGD, lr0: 0.01, ...}
    augment: {mosaic: 1.0, close_mosaic: 5, ...}

A *model* YAML (one with ``backbone``/``head`` lists) is accepted in its place: it becomes
``model.cfg`` and every other value takes its default. Overrides are ``key=value`` strings; dotted
keys address a section (``train.epochs=5``), bare keys are routed to the section that defines them
(``epochs=5`` → ``train.epochs``, ``mosaic=0`` → ``augment.mosaic``, ``scale=s`` →
``model.scale`` while ``scale=0.5`` → ``augment.scale``, ``data=x.yaml`` → ``data``). The
resolved mapping (all defaults filled, paths absolute) is what a run saves as ``config.yaml`` and
what ``--resume`` reads back.
"""

from __future__ import annotations

import copy
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from fruitnet.config import CONFIG_ROOT, ConfigError, apply_overrides, find_config, load_with_base
from fruitnet.data.augment import DEFAULT_AUGMENT

#: Training defaults (REFERENCE §5), tuned for the short CPU schedule of the default experiment.
DEFAULT_TRAIN: dict[str, Any] = {
    "epochs": 20,
    "batch": 16,
    "imgsz": 320,
    "device": "cpu",
    "workers": "auto",  # loader processes; auto = min(8, cores // 2): 1 on 2 cores
    "threads": 0,  # torch compute threads; 0 = all cores minus loader workers (at least 1)
    "seed": 0,
    "optimizer": "SGD",  # SGD (nesterov) | AdamW | Adam
    "lr0": 0.01,
    "lrf": 0.01,
    "momentum": 0.937,
    "weight_decay": 5e-4,
    "nbs": 64,  # nominal batch size: weight_decay is scaled by batch / nbs
    "accumulate": False,  # True: Ultralytics gradient accumulation to nbs instead of scaling
    "warmup_epochs": 3.0,
    "warmup_min_iters": 0,
    "warmup_momentum": 0.8,
    "warmup_bias_lr": 0.1,
    "schedule": "linear",  # linear | cosine
    "ema": True,
    "ema_decay": 0.9999,
    "ema_tau": 2000,
    "clip_grad": 10.0,
    "amp": True,  # used only on CUDA
    "channels_last": True,
    "bn_momentum": None,  # BatchNorm momentum while training; None keeps the model's (0.03)
    "patience": 50,
    "val_conf": 0.001,
    "val_iou": 0.7,
    "max_det": 300,
    "val_every": 1,
    "project": "runs/train",
    "name": None,
    "exist_ok": False,
    "plots": True,
    "loss": {},  # head loss gains, e.g. {box: 7.5, cls: 0.5, dfl: 1.5}
}
DEFAULT_MODEL: dict[str, Any] = {"cfg": "yolov8.yaml", "scale": "n"}
SECTIONS = ("model", "data", "train", "augment")
MODEL_SCALES = ("n", "s", "m", "l", "x", "t", "c", "e", "b")
EXPERIMENT_ROOT = CONFIG_ROOT / "experiments"


def is_model_yaml(data: Mapping[str, Any]) -> bool:
    """True for an Ultralytics-style model graph (``backbone``/``head`` lists)."""
    return "backbone" in data or "head" in data


def _route_bare(text: str) -> str:
    """``epochs=5`` → ``train.epochs=5`` (bare keys go to the section that defines them)."""
    key, _, value = (part.strip() for part in text.partition("="))
    if "." in key or key in SECTIONS:
        return text
    if key == "scale" and value in MODEL_SCALES:  # scale=n: the model; scale=0.5: augmentation
        return f"model.{text.strip()}"
    if key in DEFAULT_TRAIN:
        return f"train.{text.strip()}"
    if key in DEFAULT_AUGMENT:
        return f"augment.{text.strip()}"
    if key in ("scale", "cfg", "nc"):
        return f"model.{text.strip()}"
    known = sorted([*DEFAULT_TRAIN, *DEFAULT_AUGMENT, "scale", "cfg", "data"])
    import difflib

    close = difflib.get_close_matches(key, known, n=3)
    hint = f"; did you mean {', '.join(close)}?" if close else ""
    raise ConfigError(f"override {text!r}: unknown key {key!r}{hint}")


def _resolve_path(value: Any, base_dir: Path, folder: str) -> Any:
    """Make a relative path absolute.

    A bare file name is looked up in ``configs/<folder>`` first (so an experiment named like its
    model, ``yolov8-faster-se.yaml``, never resolves to itself), then next to the config file,
    then in the working directory; a path with folders is tried in the opposite order.
    """
    if not isinstance(value, str) or not value:
        return value
    path = Path(value).expanduser()
    if path.is_absolute():
        return str(path)
    candidates = [base_dir / path, Path.cwd() / path, CONFIG_ROOT / folder / path.name]
    if len(path.parts) == 1:
        candidates.reverse()
    for candidate in candidates:
        if candidate.is_file():
            return str(candidate.resolve())
    if folder == "models":
        return value  # a scale-in-name spelling such as yolov8n.yaml; the builder resolves it
    return str((base_dir / path).resolve())


def _check(cfg: dict[str, Any], source: str) -> None:
    unknown = set(cfg) - set(SECTIONS) - {"name", "description"}
    if unknown:
        raise ConfigError(
            f"{source}: unknown top-level keys {sorted(unknown)}; expected {SECTIONS}"
        )
    for key in ("model", "train", "augment"):
        if not isinstance(cfg.get(key), dict):
            raise ConfigError(f"{source}: '{key}' must be a mapping")
    bad = set(cfg["train"]) - set(DEFAULT_TRAIN)
    if bad:
        raise ConfigError(f"{source}: unknown train keys {sorted(bad)}")
    bad = set(cfg["augment"]) - set(DEFAULT_AUGMENT)
    if bad:
        raise ConfigError(f"{source}: unknown augment keys {sorted(bad)}")
    if cfg["train"]["optimizer"] not in ("SGD", "AdamW", "Adam"):
        raise ConfigError(f"{source}: train.optimizer must be SGD, AdamW or Adam")
    if cfg["train"]["schedule"] not in ("linear", "cosine"):
        raise ConfigError(f"{source}: train.schedule must be linear or cosine")
    workers = cfg["train"]["workers"]
    if workers != "auto" and not (isinstance(workers, int) and workers >= 0):
        raise ConfigError(f"{source}: train.workers must be 'auto' or an integer >= 0")


def default_experiment() -> dict[str, Any]:
    """The built-in defaults (yolov8n, embedded synthetic data, :data:`DEFAULT_TRAIN`)."""
    return {
        "model": dict(DEFAULT_MODEL),
        "data": None,
        "train": copy.deepcopy(DEFAULT_TRAIN),
        "augment": dict(DEFAULT_AUGMENT),
    }


def load_experiment(
    config: str | Path | Mapping[str, Any] | None = None, overrides: Iterable[str] = ()
) -> dict[str, Any]:
    """Resolve an experiment or model YAML (or mapping) plus overrides into a full config.

    Args:
        config: An experiment YAML, a model YAML (``configs/models/yolov8.yaml``, or a name such
            as ``yolov8n.yaml``), a mapping in either form, or ``None`` for the defaults.
        overrides: ``key=value`` strings (see the module docstring).

    Returns:
        ``{"model": {...}, "data": str | None, "train": {...}, "augment": {...}}``.

    Raises:
        ConfigError: Unknown keys, bad values or missing files (one-line message).
    """
    cfg = default_experiment()
    source, base_dir = "<defaults>", Path.cwd()
    if config is not None:
        if isinstance(config, Mapping):
            raw, source = copy.deepcopy(dict(config)), "<dict>"
        else:
            path = Path(config)
            if not path.is_file():
                path = find_config(config, "experiments")
            if not path.is_file():
                path = find_config(config, "models")
            if path.is_file():
                raw, source, base_dir = load_with_base(path), str(path), path.resolve().parent
            else:  # a scale-in-name model spelling (yolov8n.yaml); the builder resolves it
                raw, source = {"backbone": None}, str(config)
        if is_model_yaml(raw):
            model_path = source if source not in ("<dict>",) else None
            cfg["model"] = {"cfg": model_path if model_path else raw, "scale": None}
        else:
            for key, value in raw.items():
                if key in ("train", "augment", "model") and isinstance(value, Mapping):
                    cfg[key].update(copy.deepcopy(dict(value)))
                else:
                    cfg[key] = copy.deepcopy(value)
    cfg = apply_overrides(cfg, [_route_bare(o) for o in overrides])
    _check(cfg, source)
    model_cfg = cfg["model"].get("cfg")
    if isinstance(model_cfg, str):
        cfg["model"]["cfg"] = _resolve_path(model_cfg, base_dir, "models")
    if cfg.get("data"):
        cfg["data"] = _resolve_path(str(cfg["data"]), base_dir, "data")
    for key in ("batch", "imgsz", "epochs"):
        if not isinstance(cfg["train"][key], int) or cfg["train"][key] < 1:
            raise ConfigError(f"{source}: train.{key} must be a positive integer")
    return cfg
