"""Checkpoints: state dicts plus the metadata needed to rebuild the model; never pickled modules.

Layout (a plain dict saved with ``torch.save`` and read with ``torch.load(weights_only=True)``)::

    {"format": "fruitnet-checkpoint", "version": 1,
     "model_yaml": {...resolved model config...}, "state_dict": {name: tensor},
     "names": {id: name}, "imgsz": int, "epoch": int, "best_fitness": float | None,
     "train_cfg": {...} | None, "optimizer": state_dict | None, "ema": state_dict | None,
     "updates": int, "metrics": {...}, "fruitnet_version": str, "date": iso-8601}

Writes are atomic (temporary file in the same folder, fsync, then ``os.replace``) so an
interrupted save never destroys the previous checkpoint.
"""

from __future__ import annotations

import datetime as _dt
import os
import pickle
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import torch.nn as nn

from fruitnet import __version__
from fruitnet.errors import CheckpointError
from fruitnet.models.builder import build_model

FORMAT = "fruitnet-checkpoint"
VERSION = 1


def save_checkpoint(path: str | Path, payload: dict[str, Any]) -> Path:
    """Atomically write ``payload`` (plus format/version/date fields) to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {
        "format": FORMAT,
        "version": VERSION,
        "fruitnet_version": __version__,
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        **payload,
    }
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            torch.save(data, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; checkpoints are ordinary files
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a fruitnet checkpoint safely (``weights_only=True``).

    Raises:
        CheckpointError: Missing file, not a torch file, pickled code, or not a fruitnet checkpoint.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: weights file not found")
    try:
        data = torch.load(path, map_location=map_location, weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError, OSError) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise CheckpointError(
            f"{path}: not a fruitnet checkpoint (cannot be read safely: {first[:160]}). "
            "Ultralytics/YOLOv5 .pt files can be converted with tools/import_weights.py"
        ) from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(
            f"{path}: not a fruitnet checkpoint (no 'format: {FORMAT}' entry). "
            "Ultralytics/YOLOv5 .pt files can be converted with tools/import_weights.py"
        )
    if int(data.get("version", 0)) > VERSION:
        raise CheckpointError(
            f"{path}: checkpoint version {data['version']} is newer than {VERSION}"
        )
    return data


def model_from_checkpoint(data: dict[str, Any] | str | Path, use_ema: bool = True):
    """The :class:`~fruitnet.models.model.DetectionModel` a checkpoint describes, weights loaded.

    The EMA weights are used when present and ``use_ema`` is true (what validation reported).
    """
    if not isinstance(data, dict):
        data = load_checkpoint(data)
    names = {int(k): v for k, v in data["names"].items()}
    model = build_model(dict(data["model_yaml"]), nc=len(names), names=names)
    state = data.get("ema") if use_ema and data.get("ema") else data["state_dict"]
    missing, unexpected = model.load_state_dict(state, strict=False)
    if missing or unexpected:
        raise CheckpointError(
            f"checkpoint does not match its model config: missing {list(missing)[:5]}, "
            f"unexpected {list(unexpected)[:5]}"
        )
    return model.float().eval()


@dataclass
class LoadedModel:
    """A model ready for export or benchmarking and where it came from.

    Attributes:
        model: The detection model (float32, eval).
        source: The weights path or config name it was made from.
        is_checkpoint: True for trained weights, False for a randomly initialised config.
        imgsz: Training image size stored in the checkpoint (None for a config).
    """

    model: nn.Module
    source: str
    is_checkpoint: bool
    imgsz: int | None = None


def is_model_config(source: str | Path) -> bool:
    """True if ``source`` names a model YAML (``yolov8n.yaml`` or a path ending in .yaml/.yml)."""
    return str(source).lower().endswith((".yaml", ".yml"))


def load_model(source: str | Path, nc: int | None = None) -> LoadedModel:
    """Load a fruitnet checkpoint, or build a model config (random init) for parity checks.

    Args:
        source: A fruitnet ``.pt`` checkpoint, or a model YAML name/path (``yolov8n.yaml``).
        nc: Number of classes for a config (ignored for checkpoints).

    Raises:
        CheckpointError: Missing file or a file that is not a fruitnet checkpoint.
        ModelConfigError: A model YAML that cannot be built.
    """
    if is_model_config(source):
        return LoadedModel(build_model(str(source), nc=nc).eval(), str(source), False)
    data = load_checkpoint(source)
    model = model_from_checkpoint(data)
    imgsz = data.get("imgsz")
    return LoadedModel(model, str(source), True, int(imgsz) if imgsz else None)
