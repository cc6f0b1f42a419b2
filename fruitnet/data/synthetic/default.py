"""The embedded default datasets: generated once, cached under ``$FRUITNET_HOME/datasets``.

``orchard-<kind>-v1`` holds box labels (detection); ``orchard-<kind>-seg-v1`` the same frames with
segmentation labels (visible and amodal polygons, COCO json), for ``task="segment"``.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import yaml

from fruitnet.data.synthetic.writer import GENERATOR_REVISION, SEG_REVISION, generate_dataset

DEFAULT_SPEC = {"train": 400, "val": 100, "imgsz": 320, "seed": 0}
TASKS = ("detect", "segment")


def fruitnet_home() -> Path:
    """``$FRUITNET_HOME`` or ``~/.cache/fruitnet``."""
    return Path(os.environ.get("FRUITNET_HOME", "~/.cache/fruitnet")).expanduser()


def default_dataset_name(kind: str = "apple", task: str = "detect") -> str:
    """Folder name of a default dataset: ``orchard-<kind>-v1`` or ``orchard-<kind>-seg-v1``."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; expected one of {TASKS}")
    return f"orchard-{kind}-seg-v1" if task == "segment" else f"orchard-{kind}-v1"


def _complete(folder: Path, spec: dict, kind: str, segments: bool = False) -> bool:
    try:
        meta = yaml.safe_load((folder / "data.yaml").read_text())["synthetic"]
    except (OSError, yaml.YAMLError, KeyError, TypeError):
        return False
    if meta.get("kind") != kind or meta.get("revision") != GENERATOR_REVISION:
        return False
    if segments and (not meta.get("segments") or meta.get("seg_revision") != SEG_REVISION):
        return False
    if not segments and meta.get("segments"):
        return False
    subs = [("images", "jpg"), ("labels", "txt"), ("gt", "json")]
    if segments:
        subs.append(("labels_amodal", "txt"))
    for split in ("train", "val"):
        n = spec[split]
        for sub, ext in subs:
            if len(list((folder / sub / split).glob(f"*.{ext}"))) != n:
                return False
        if segments and not (folder / "annotations" / f"instances_{split}.json").is_file():
            return False
    return True


def ensure_default_dataset(
    root: str | os.PathLike | None = None, kind: str = "apple", task: str = "detect"
) -> Path:
    """Path of a default ``data.yaml``, generating the dataset when missing or incomplete.

    Generated with train 400, val 100, imgsz 320, seed 0 into a temporary folder that is renamed
    into place only when complete, so an interrupted run is never taken for a finished one.

    Args:
        root: Folder holding the datasets (default ``$FRUITNET_HOME/datasets``).
        kind: ``apple`` or ``tomato``.
        task: ``detect`` (box labels) or ``segment`` (visible polygons in ``labels/``, amodal ones
            in ``labels_amodal/``, COCO json in ``annotations/``; the images are the detection
            dataset's).

    Returns:
        ``<root>/orchard-<kind>-v1/data.yaml``, or ``<root>/orchard-<kind>-seg-v1/data.yaml`` for
        ``task="segment"``.
    """
    segments = task == "segment"
    root = Path(root) if root is not None else fruitnet_home() / "datasets"
    target = root / default_dataset_name(kind, task)
    if _complete(target, DEFAULT_SPEC, kind, segments):
        return target / "data.yaml"
    root.mkdir(parents=True, exist_ok=True)
    tmp = root / f".{target.name}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    extra = {"segments": True} if segments else {}
    generate_dataset(tmp, kind=kind, **DEFAULT_SPEC, **extra)
    if target.exists() and not _complete(target, DEFAULT_SPEC, kind, segments):
        shutil.rmtree(target, ignore_errors=True)
    try:
        os.rename(tmp, target)
    except OSError:  # another process finished first
        shutil.rmtree(tmp, ignore_errors=True)
        if not _complete(target, DEFAULT_SPEC, kind, segments):
            raise
    return target / "data.yaml"
