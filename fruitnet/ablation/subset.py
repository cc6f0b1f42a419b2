"""A fixed fraction of the training images, for quick screening (``--fraction`` / ``fraction:``).

The subset is a data YAML of its own (``OUT/data/subset-<digest>-f<F>/data.yaml``) whose
``train`` is a ``.txt`` list of the chosen images (their labels are found next to them as
usual) and whose ``val`` / ``test`` are the full splits, so every variant is scored on the same
validation set as a full run. The images are the first ``ceil(F · n)`` of one fixed shuffle
(seed :data:`SUBSET_SEED`) of the sorted training list: the same for every variant and seed,
the same on every machine, and nested (the 10 % subset lies inside the 25 % one).

Example:
    >>> subset_data("runs/ablations/ecc/data/tomato-s0-400x100-320/data.yaml", 0.25,
    ...             "runs/ablations/ecc/data")  # doctest: +SKIP
    PosixPath('.../data/subset-3f2a9c1d-f0.25/data.yaml')  # 100 of the 400 training images
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np
import yaml

from fruitnet.data.config import list_images, load_data_config
from fruitnet.errors import AblationError

#: Seed of the shuffle the subset is taken from (fixed: the subset is part of the settings).
SUBSET_SEED = 0


def check_fraction(value: object, where: str) -> float | None:
    """``value`` as a fraction in (0, 1]; 1 (all images) and ``None`` give ``None``."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value <= 1:
        raise AblationError(
            f"{where}: fraction {value!r} must be a number in (0, 1], e.g. 0.25 for a quarter "
            "of the training images"
        )
    return None if value == 1 else float(value)


def subset_data(data_yaml: str | Path, fraction: float, root: str | Path) -> Path:
    """Write (once) and return the data YAML of ``fraction`` of ``data_yaml``'s training images.

    Raises:
        AblationError: A training split given as a COCO ``.json`` (its images cannot be listed
            apart from their annotations), or one with no images.
    """
    cfg = load_data_config(data_yaml)
    if any(s.suffix == ".json" for s in cfg.train):
        raise AblationError(
            f"{cfg.source}: --fraction needs folders or .txt lists as the train split, not COCO "
            ".json; convert it to YOLO labels or leave --fraction out"
        )
    images = list_images(cfg.train)
    if not images:
        raise AblationError(f"{cfg.source}: the train split has no images to take a subset of")
    order = np.random.default_rng(SUBSET_SEED).permutation(len(images))
    count = max(1, math.ceil(round(fraction * len(images), 9)))  # 0.3 · 10 is 3, not 4
    keep = sorted(str(images[i].resolve()) for i in order[:count])
    digest = hashlib.sha256(str(cfg.source).encode()).hexdigest()[:8]
    folder = Path(root) / f"subset-{digest}-f{fraction:g}"
    path = folder / "data.yaml"
    listing = "\n".join(keep) + "\n"
    if path.is_file() and (folder / "train.txt").read_text() == listing:
        return path.resolve()
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "train.txt").write_text(listing)
    data = {
        "path": str(cfg.path),
        "train": str((folder / "train.txt").resolve()),
        "val": [str(s) for s in cfg.val],
        **({"test": [str(s) for s in cfg.test]} if cfg.test else {}),
        "names": {int(k): v for k, v in cfg.names.items()},
    }
    note = (f"# {len(keep)} of the {len(images)} training images of {cfg.source} (fraction "
            f"{fraction:g}, shuffle seed {SUBSET_SEED}; fruitnet.ablation.subset)\n")  # fmt: skip
    path.write_text(note + yaml.safe_dump(data, sort_keys=False))
    return path.resolve()
