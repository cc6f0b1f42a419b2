"""The direction dataset: a grid-dataset folder (``fruitnet.active.collect``) as crops and labels.

Folder layout (contract B of issue 14)::

    DIR/dataset.json        {"version": 1, "n": N, "grid": {"shape": [5, 5, 3], "spacing_mm": 30},
                             "image_size": 320, "score": "visibility", "sim": {...}, ...}
    DIR/images/000123.png   the RGB start view
    DIR/labels/000123.json  {"image": "images/000123.png", "direction_mm": [9 floats],
                             "best_offset_mm": [3], "target_box": [x1, y1, x2, y2], ...,
                             "target_amodal_box": [4], "scene_seed": int, ...}

:func:`load_samples` reads and checks every label before anything is trained, with errors that
name the file (a missing image, a label of the wrong length, NaN, an empty folder).
:func:`split_samples` makes the seed's 8:2 split, by scene when the labels name one (views of one
tree in both halves would flatter the validation numbers). :class:`DirectionDataset` crops each
start view around its target (:func:`~fruitnet.active.crop.target_crop`; the visible box, else
the amodal box, else the whole view), resizes it to the model's input and yields float
``[3, S, S]`` RGB in ``[0, 1]`` (the model normalises) with the label in grid units. Training
augmentation: colour jitter (brightness, contrast, saturation) and a horizontal flip, which
negates the label's ``x`` components (mirroring the view mirrors the best direction).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from fruitnet.active.crop import target_crop, to_tensor
from fruitnet.data.images import read_image
from fruitnet.errors import DataConfigError

__all__ = ["DirectionDataset", "DirectionSample", "GridInfo", "load_samples", "split_samples"]

LABEL_LENGTH = 9


@dataclass(frozen=True)
class GridInfo:
    """The viewpoint grid of a dataset (``dataset.json``'s ``grid``)."""

    shape: tuple[int, int, int] = (5, 5, 3)
    spacing_mm: float = 30.0

    @property
    def extent_mm(self) -> np.ndarray:
        """Largest offset per axis: ``(shape // 2) · spacing`` (60, 60, 30 mm)."""
        return np.array([s // 2 for s in self.shape], np.float64) * self.spacing_mm


@dataclass(frozen=True)
class DirectionSample:
    """One labelled start view.

    Attributes:
        image: The start view's file.
        label: ``[9]`` mm, three steps ``x, y, z``.
        best_offset_mm: ``[3]`` mm, the offset of the best view (the label's steps sum to it).
        box: The target's box to crop around, or ``None`` (whole view).
        group: What the train/val split keeps together (the scene seed), or ``None``.
        label_file: The label's file, for messages.
    """

    image: Path
    label: np.ndarray
    best_offset_mm: np.ndarray
    box: np.ndarray | None
    group: int | None
    label_file: Path


@dataclass
class DirectionSamples:
    """Every sample of a dataset folder and its grid."""

    root: Path
    samples: list[DirectionSample]
    grid: GridInfo = field(default_factory=GridInfo)
    meta: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.samples)


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as err:
        raise DataConfigError(f"{path}: cannot read ({err})") from None
    except json.JSONDecodeError as err:
        raise DataConfigError(f"{path}: invalid JSON (line {err.lineno}: {err.msg})") from None


def _numbers(path: Path, data: dict, key: str, length: int, finite: bool = True) -> np.ndarray:
    value = data.get(key)
    if not isinstance(value, list) or not all(
        isinstance(v, (int, float)) and not isinstance(v, bool) or v is None for v in value
    ):
        raise DataConfigError(f"{path}: '{key}' must be a list of {length} numbers, got {value!r}")
    array = np.array([math.nan if v is None else v for v in value], np.float64)
    if len(array) != length:
        raise DataConfigError(
            f"{path}: '{key}' has {len(array)} numbers, expected {length}"
            + (" (x, y, z of 3 steps, mm)" if length == LABEL_LENGTH else "")
        )
    bad = np.flatnonzero(~np.isfinite(array))
    if finite and len(bad):
        raise DataConfigError(
            f"{path}: '{key}' holds NaN or inf at position(s) {bad.tolist()}: {value}"
        )
    return array


def _box(path: Path, data: dict) -> np.ndarray | None:
    """The visible box when it is finite, else the amodal box, else ``None`` (whole view)."""
    for key in ("target_box", "target_amodal_box"):
        if data.get(key) is None:
            continue
        box = _numbers(path, data, key, 4, finite=False)
        if np.isfinite(box).all():
            if box[2] < box[0] or box[3] < box[1]:
                raise DataConfigError(f"{path}: '{key}' {box.tolist()} has x2 < x1 or y2 < y1")
            return box
    return None


def _grid(meta: dict, where: Path) -> GridInfo:
    grid = meta.get("grid") or {}
    try:
        shape = tuple(int(s) for s in grid.get("shape", (5, 5, 3)))
        spacing = float(grid.get("spacing_mm", 30.0))
    except (TypeError, ValueError, AttributeError):
        raise DataConfigError(
            f"{where}: 'grid' must be {{shape: [5, 5, 3], spacing_mm: 30}}"
        ) from None
    if len(shape) != 3 or min(shape) < 1 or not (math.isfinite(spacing) and spacing > 0):
        raise DataConfigError(f"{where}: bad grid {grid!r}")
    return GridInfo(shape, spacing)  # type: ignore[arg-type]


def load_samples(data: str | Path | Sequence[str | Path]) -> DirectionSamples:
    """Read and check a direction dataset folder, or several collected on the same grid.

    Several folders (e.g. collections with other seeds or start rules) are one dataset: their
    samples in folder order, ``root`` and ``meta`` of the first (``meta["sources"]`` lists them
    all); scenes stay whole in :func:`split_samples` across folders.

    Raises:
        DataConfigError: A missing folder, ``dataset.json`` or image, an empty ``labels/``, or
            a label that is not JSON, has a ``direction_mm`` of another length than 9 or holds
            NaN/inf; the message names the file; folders of different grids.
    """
    if not isinstance(data, (str, Path)):
        folders = [load_samples(d) for d in data]
        if not folders:
            raise DataConfigError("load_samples: no dataset folder given")
        for other in folders[1:]:
            if other.grid != folders[0].grid:
                raise DataConfigError(
                    f"{other.root}: grid {other.grid} differs from {folders[0].grid} of "
                    f"{folders[0].root}; only folders collected on one grid can be combined"
                )
        meta = {**folders[0].meta, "sources": [str(f.root) for f in folders]}
        samples = [x for f in folders for x in f.samples]
        return DirectionSamples(folders[0].root, samples, folders[0].grid, meta)
    root = Path(data)
    if not root.is_dir():
        raise DataConfigError(f"{root}: dataset folder not found")
    meta_path = root / "dataset.json"
    if not meta_path.is_file():
        raise DataConfigError(
            f"{meta_path}: not found; a direction dataset is a folder written by "
            "fruitnet.active.collect (tools/active.py collect --out DIR)"
        )
    meta = _read_json(meta_path)
    if not isinstance(meta, dict):
        raise DataConfigError(f"{meta_path}: expected a JSON object")
    version = meta.get("version", 1)
    if version != 1:
        raise DataConfigError(f"{meta_path}: dataset version {version!r} is not supported (1)")
    grid = _grid(meta, meta_path)
    label_files = sorted((root / "labels").glob("*.json"))
    if not label_files:
        raise DataConfigError(f"{root / 'labels'}: no label files (*.json); the dataset is empty")
    samples = []
    for path in label_files:
        label = _read_json(path)
        if not isinstance(label, dict):
            raise DataConfigError(f"{path}: expected a JSON object")
        image = label.get("image", f"images/{path.stem}.png")
        if not isinstance(image, str):
            raise DataConfigError(f"{path}: 'image' must be a path, got {image!r}")
        image_path = root / image
        if not image_path.is_file():
            raise DataConfigError(f"{path}: image {image} not found (looked at {image_path})")
        direction = _numbers(path, label, "direction_mm", LABEL_LENGTH)
        if "best_offset_mm" in label:
            best = _numbers(path, label, "best_offset_mm", 3)
        else:
            best = direction.reshape(-1, 3).sum(0)
        group = label.get("scene_seed")
        group = group if isinstance(group, int) and not isinstance(group, bool) else None
        samples.append(DirectionSample(image_path, direction, best, _box(path, label), group, path))
    return DirectionSamples(root, samples, grid, meta)


def split_samples(
    n_or_samples: int | Sequence[DirectionSample], val_fraction: float = 0.2, seed: int = 0
) -> tuple[list[int], list[int]]:
    """Deterministic train/val indices (the seed's 8:2 split by default).

    When every sample names its scene (``scene_seed``), whole scenes go to one side, drawn in a
    seeded random order until the validation side holds ``val_fraction`` of the samples (when
    no scene fits beside a training side, the samples are split one by one).

    Raises:
        ValueError: ``val_fraction`` not in ``(0, 1)`` or fewer than 2 samples.
    """
    if not 0.0 < float(val_fraction) < 1.0:
        raise ValueError(f"val_fraction must be in (0, 1), got {val_fraction!r}")
    samples = None if isinstance(n_or_samples, int) else list(n_or_samples)
    n = n_or_samples if samples is None else len(samples)
    if n < 2:
        raise ValueError(f"a train/val split needs at least 2 samples, got {n}")
    groups = [s.group for s in samples] if samples is not None else [None] * n
    if any(g is None for g in groups):
        groups = list(range(n))
    unique = sorted(set(groups))
    order = np.random.default_rng(seed).permutation(len(unique))
    n_val = min(max(1, int(round(n * float(val_fraction)))), n - 1)
    members: dict[Any, list[int]] = {}
    for i, g in enumerate(groups):
        members.setdefault(g, []).append(i)
    val: list[int] = []
    for k in order:
        if len(val) >= n_val:
            break
        if len(val) + len(members[unique[k]]) < n:  # keep at least one training sample
            val.extend(members[unique[k]])
    if not val:  # one scene holds (nearly) everything: split the samples themselves
        return split_samples(n, val_fraction, seed)
    val_set = set(val)
    return [i for i in range(n) if i not in val_set], sorted(val)


class DirectionDataset(Dataset):
    """Crops and grid-unit labels of some samples (module docstring).

    Args:
        samples: The samples (e.g. one side of :func:`split_samples`).
        imgsz: The model's input side.
        crop_scale: The model's crop scale.
        label_scale_mm: Labels are divided by this (grid units).
        augment: Colour jitter and horizontal flips (training).
        jitter: Largest relative change of brightness, contrast and saturation.
        flip: Probability of a horizontal flip.

    Items: ``(image [3, S, S] float32 in [0, 1], label [9] float32 grid units, index)``.
    The crops are made once, when the dataset is created (uint8, ``N · S² · 3`` bytes).
    """

    def __init__(
        self,
        samples: Sequence[DirectionSample],
        imgsz: int,
        crop_scale: float,
        label_scale_mm: float = 30.0,
        *,
        augment: bool = False,
        jitter: float = 0.3,
        flip: float = 0.5,
    ) -> None:
        self.samples = list(samples)
        self.augment, self.jitter, self.flip = bool(augment), float(jitter), float(flip)
        self.crops = np.stack([self._crop(s, imgsz, crop_scale) for s in self.samples])
        labels = np.stack([s.label for s in self.samples]) / float(label_scale_mm)
        self.labels = torch.from_numpy(labels.astype(np.float32))

    @staticmethod
    def _crop(sample: DirectionSample, imgsz: int, crop_scale: float) -> np.ndarray:
        rgb = read_image(sample.image, rgb=True)
        return target_crop(rgb, sample.box, crop_scale, imgsz)

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, index: int) -> tuple[torch.Tensor, torch.Tensor, int]:
        image = to_tensor(self.crops[index])[0]
        label = self.labels[index].clone()
        if self.augment:
            image = self._colour_jitter(image)
            if float(torch.rand(())) < self.flip:
                image = image.flip(-1)
                label[0::3] = -label[0::3]  # x right ↔ left; y and z unchanged
        return image, label, index

    def _colour_jitter(self, image: torch.Tensor) -> torch.Tensor:
        """Brightness, contrast and saturation each scaled by a factor in ``1 ± jitter``."""
        if not self.jitter:
            return image
        b, c, s = (1.0 + self.jitter * (2 * torch.rand(3) - 1)).tolist()
        image = image * b
        mean = image.mean()
        image = (image - mean) * c + mean
        grey = (0.299 * image[0] + 0.587 * image[1] + 0.114 * image[2]).unsqueeze(0)
        image = (image - grey) * s + grey
        return image.clamp_(0.0, 1.0)
