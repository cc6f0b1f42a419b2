"""Checkpoints: state dicts plus the metadata needed to rebuild the model; never pickled modules.

Layout (a plain dict saved with ``torch.save`` and read with ``torch.load(weights_only=True)``)::

    {"format": "fruitnet-checkpoint", "version": 1,
     "model_yaml": {...resolved model config...}, "state_dict": {name: tensor},
     "names": {id: name}, "imgsz": int, "epoch": int, "best_fitness": float | None,
     "train_cfg": {...} | None, "optimizer": state_dict | None, "ema": state_dict | None,
     "updates": int, "metrics": {...}, "fruitnet_version": str, "date": iso-8601}

Writes are atomic (temporary file in the same folder, fsync, then ``os.replace``) so an
interrupted save never destroys the previous checkpoint.

Reads are checked once (:func:`check_checkpoint`): a file that is not a readable checkpoint, a
missing ``model_yaml`` or ``state_dict``, ``names`` that are empty or disagree with the model's
``nc``, a bad ``imgsz`` and weights holding NaN or inf are refused with one
:class:`~fruitnet.errors.CheckpointError` naming the file and the entry, instead of a model that
silently predicts nothing. :func:`load_checkpoint` adds ``path`` (the file it read) to the dict
so that later errors (:func:`model_from_checkpoint`) name it too.
"""

from __future__ import annotations

import datetime as _dt
import os
import pickle
import re
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import torch.nn as nn

from fruitnet import __version__
from fruitnet.config import MAX_IMGSZ
from fruitnet.errors import CheckpointError, ModelConfigError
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


#: What torch raises with a message worth showing; for others (a bare KeyError) the type is named.
_READ_ERRORS = (pickle.UnpicklingError, RuntimeError, EOFError, OSError)
_CONVERT_HINT = "Ultralytics/YOLOv5 .pt files can be converted with tools/import_weights.py"


def _read_error(err: BaseException) -> str:
    """The cause in torch's message for an unreadable file, as whole sentences on one line."""
    text = re.sub(r"\x1b\[[0-9;]*m", "", str(err))
    if "WeightsUnpickler error:" in text:  # the cause follows torch's advice on weights_only
        text = text.split("WeightsUnpickler error:", 1)[1]
    text = re.sub(r"^\s*\[enforce fail at [^\]]*\]\s*\.?\s*", "", text)  # C++ source location
    line = next((ln.strip() for ln in text.splitlines() if ln.strip()), "")
    sentence = re.split(r"(?<=[.!?])\s", line, maxsplit=1)[0].rstrip(".")
    if isinstance(err, _READ_ERRORS):  # torch's own words; anything else is named by its type
        return sentence or type(err).__name__
    return f"not a torch file, {type(err).__name__}: {sentence}".rstrip(": ")


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a fruitnet checkpoint safely (``weights_only=True``) and check it
    (:func:`check_checkpoint`).

    Returns:
        The checkpoint dict, with ``path`` set to the file read.

    Raises:
        CheckpointError: Missing file, not a torch file, pickled code, not a fruitnet checkpoint,
            or inconsistent contents; one line naming the file and what is wrong.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: weights file not found")
    if path.stat().st_size == 0:
        raise CheckpointError(
            f"{path}: not a fruitnet checkpoint (cannot be read safely: the file is empty). "
            f"{_CONVERT_HINT}"
        )
    try:
        data = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:  # noqa: BLE001 (arbitrary bytes make torch raise anything)
        raise CheckpointError(
            f"{path}: not a fruitnet checkpoint (cannot be read safely: {_read_error(err)}). "
            f"{_CONVERT_HINT}"
        ) from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(
            f"{path}: not a fruitnet checkpoint (no 'format: {FORMAT}' entry). {_CONVERT_HINT}"
        )
    version = data.get("version", 0)
    if not isinstance(version, int) or version > VERSION:
        raise CheckpointError(f"{path}: checkpoint version {version!r} is newer than {VERSION}")
    check_checkpoint(data, str(path))
    data["path"] = str(path)
    return data


def _names(raw: Any, where: str) -> dict[int, str]:
    if isinstance(raw, (list, tuple)):
        raw = dict(enumerate(raw))
    if not isinstance(raw, Mapping):
        raise CheckpointError(f"{where}: 'names' must be a mapping id -> name, got {raw!r}")
    if not raw:
        raise CheckpointError(f"{where}: 'names' is empty; a checkpoint needs its class names")
    try:
        names = {int(k): str(v) for k, v in raw.items()}
    except (TypeError, ValueError):
        raise CheckpointError(f"{where}: 'names' ids must be integers, got {list(raw)}") from None
    if sorted(names) != list(range(len(names))):
        raise CheckpointError(
            f"{where}: 'names' ids must be 0..{len(names) - 1}, got {sorted(names)}"
        )
    return dict(sorted(names.items()))


def _check_state(state: Any, key: str, where: str) -> None:
    if not isinstance(state, Mapping) or not state:
        raise CheckpointError(f"{where}: '{key}' holds no tensors (got {type(state).__name__})")
    for name, tensor in state.items():
        if not isinstance(tensor, torch.Tensor):
            raise CheckpointError(
                f"{where}: {key}[{name!r}] is a {type(tensor).__name__}, not a tensor"
            )
        if tensor.is_floating_point() or tensor.is_complex():
            bad = int((~torch.isfinite(tensor)).sum())
            if bad:
                raise CheckpointError(
                    f"{where}: {key}[{name!r}] has {bad} non-finite value(s) (NaN or inf) of "
                    f"{tensor.numel()}; the weights are unusable (did training diverge? use an "
                    "earlier checkpoint)"
                )


def check_checkpoint(data: Mapping[str, Any], where: str = "checkpoint") -> dict[int, str]:
    """Refuse a checkpoint dict that cannot give a working model.

    Checks: ``model_yaml`` is a mapping; ``names`` is a non-empty mapping with ids ``0..n-1``
    whose count equals ``model_yaml["nc"]``; ``state_dict`` (and ``ema`` when set) hold tensors,
    none of them NaN or inf; ``imgsz``, when set, is an integer in ``[1, MAX_IMGSZ]``.

    Args:
        data: The checkpoint dict.
        where: What to name in messages (the file).

    Returns:
        The class names, id → name.

    Raises:
        CheckpointError: Naming ``where``, the entry and the value (the first problem found).
    """
    model_yaml = data.get("model_yaml")
    if model_yaml is None:
        raise CheckpointError(
            f"{where}: no 'model_yaml' entry (not a complete fruitnet checkpoint)"
        )
    if not isinstance(model_yaml, Mapping):
        raise CheckpointError(f"{where}: 'model_yaml' must be a mapping, got {model_yaml!r}")
    if "names" not in data:
        raise CheckpointError(f"{where}: no 'names' entry (not a complete fruitnet checkpoint)")
    names = _names(data["names"], where)
    nc = model_yaml.get("nc")
    if nc is not None and nc != len(names):
        raise CheckpointError(
            f"{where}: 'names' has {len(names)} entries but the model was built for nc={nc} "
            f"(names {list(names.values())})"
        )
    if "state_dict" not in data:
        raise CheckpointError(
            f"{where}: no 'state_dict' entry (not a complete fruitnet checkpoint)"
        )
    _check_state(data["state_dict"], "state_dict", where)
    if data.get("ema") is not None:
        _check_state(data["ema"], "ema", where)
    imgsz = data.get("imgsz")
    ok = imgsz is None or (isinstance(imgsz, int) and not isinstance(imgsz, bool)
                           and 1 <= imgsz <= MAX_IMGSZ)  # fmt: skip
    if not ok:
        raise CheckpointError(
            f"{where}: imgsz must be an integer in [1, {MAX_IMGSZ}], got {imgsz!r}"
        )
    return names


def model_from_checkpoint(data: dict[str, Any] | str | Path, use_ema: bool = True):
    """The :class:`~fruitnet.models.model.DetectionModel` a checkpoint describes, weights loaded.

    The EMA weights are used when present and ``use_ema`` is true (what validation reported).
    A dict is checked as :func:`load_checkpoint` checks a file.

    Raises:
        CheckpointError: The checks of :func:`check_checkpoint`, a ``model_yaml`` that cannot be
            built, or weights whose names or shapes do not fit it.
    """
    if not isinstance(data, dict):
        data = load_checkpoint(data)
    where = str(data.get("path") or "checkpoint")
    names = check_checkpoint(data, where)
    try:
        model = build_model(dict(data["model_yaml"]), nc=len(names), names=names)
    except (ModelConfigError, ValueError) as err:
        raise CheckpointError(f"{where}: model_yaml cannot be built: {err}") from None
    key = "ema" if use_ema and data.get("ema") else "state_dict"
    state = data[key]
    own = model.state_dict()
    for name, tensor in state.items():
        if name in own and own[name].shape != tensor.shape:
            raise CheckpointError(
                f"{where}: {key} tensor {name} has shape {list(tensor.shape)} in the weights but "
                f"{list(own[name].shape)} in the model built from model_yaml (nc={len(names)}); "
                "do 'names' and model_yaml match what was trained?"
            )
    missing, unexpected = model.load_state_dict(state, strict=False)
    if missing or unexpected:
        raise CheckpointError(
            f"{where}: {key} does not match its model config: missing {list(missing)[:5]}, "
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
