"""The embedded default dataset: generated once, cached under ``$FRUITNET_HOME/datasets``."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import yaml

from fruitnet.data.synthetic.writer import GENERATOR_REVISION, generate_dataset

DEFAULT_SPEC = {"train": 400, "val": 100, "imgsz": 320, "seed": 0}


def fruitnet_home() -> Path:
    """``$FRUITNET_HOME`` or ``~/.cache/fruitnet``."""
    return Path(os.environ.get("FRUITNET_HOME", "~/.cache/fruitnet")).expanduser()


def _complete(folder: Path, spec: dict, kind: str) -> bool:
    try:
        meta = yaml.safe_load((folder / "data.yaml").read_text())["synthetic"]
    except (OSError, yaml.YAMLError, KeyError, TypeError):
        return False
    if meta.get("kind") != kind or meta.get("revision") != GENERATOR_REVISION:
        return False
    for split in ("train", "val"):
        n = spec[split]
        for sub, ext in (("images", "jpg"), ("labels", "txt"), ("gt", "json")):
            if len(list((folder / sub / split).glob(f"*.{ext}"))) != n:
                return False
    return True


def ensure_default_dataset(root: str | os.PathLike | None = None, kind: str = "apple") -> Path:
    """Path of the default ``data.yaml``, generating the dataset when missing or incomplete.

    Generated with train 400, val 100, imgsz 320, seed 0 into a temporary folder that is renamed
    into place only when complete, so an interrupted run is never taken for a finished one.

    Args:
        root: Folder holding the datasets (default ``$FRUITNET_HOME/datasets``).
        kind: ``apple`` or ``tomato``.

    Returns:
        ``<root>/orchard-<kind>-v1/data.yaml``.
    """
    root = Path(root) if root is not None else fruitnet_home() / "datasets"
    target = root / f"orchard-{kind}-v1"
    if _complete(target, DEFAULT_SPEC, kind):
        return target / "data.yaml"
    root.mkdir(parents=True, exist_ok=True)
    tmp = root / f".{target.name}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    generate_dataset(tmp, kind=kind, **DEFAULT_SPEC)
    if target.exists() and not _complete(target, DEFAULT_SPEC, kind):
        shutil.rmtree(target, ignore_errors=True)
    try:
        os.rename(tmp, target)
    except OSError:  # another process finished first
        shutil.rmtree(tmp, ignore_errors=True)
        if not _complete(target, DEFAULT_SPEC, kind):
            raise
    return target / "data.yaml"
