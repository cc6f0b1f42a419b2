"""Run the harvest pipeline over image files and write json records plus annotated previews.

Logic behind ``tools/analyze.py``. Depth maps are 16-bit PNG/TIFF (mm) or ``.npy``; for a
directory source, each image's depth is found in the depth directory by the same stem (also
``<stem>_depth``), and images without one are processed without depth.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from fruitnet.data.images import find_images, read_image
from fruitnet.harvest.draw import draw_records
from fruitnet.harvest.pipeline import FruitRecord, HarvestPipeline
from fruitnet.structures.camera import Intrinsics

__all__ = ["analyze", "find_depth", "read_depth"]

_DEPTH_SUFFIXES = (".png", ".tif", ".tiff", ".npy")


def find_depth(image: Path, depth: str | Path | None) -> Path | None:
    """The depth file for ``image``: ``depth`` itself if a file, else a same-stem file inside it."""
    if depth is None:
        return None
    d = Path(depth)
    if d.is_file():
        return d
    for stem in (image.stem, f"{image.stem}_depth"):
        for suffix in _DEPTH_SUFFIXES:
            cand = d / f"{stem}{suffix}"
            if cand.is_file() and cand.resolve() != image.resolve():
                return cand
    return None


def read_depth(path: Path) -> np.ndarray:
    """A depth file (16-bit PNG/TIFF or ``.npy``, mm) as ``[H, W]``."""
    if path.suffix.lower() == ".npy":
        arr = np.load(path, allow_pickle=False)
    else:
        arr = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if arr is None:
            raise ValueError(f"cannot read depth {path}")
    if arr.ndim == 3:
        arr = arr[..., 0]
    return arr


def analyze(
    predictor,
    source: str | Path,
    depth: str | Path | None = None,
    camera: str | Path | Intrinsics | None = None,
    out: str | Path | None = None,
    **pipeline_kwargs,
) -> dict[str, list[FruitRecord]]:
    """Run :class:`HarvestPipeline` on every image of ``source``.

    Args:
        predictor: Detector (``.predict(image) -> Detections`` or a callable).
        source: Image file or directory.
        depth: Depth file (single image) or directory.
        camera: Intrinsics or camera file.
        out: Output directory for ``<stem>.json`` and ``<stem>_harvest.jpg`` (nothing written
            when ``None``).
        **pipeline_kwargs: Passed to :class:`HarvestPipeline`.

    Returns:
        Image path → its records.

    Raises:
        FileNotFoundError: for a missing source, depth or camera file.
    """
    images = find_images(source)
    if depth is not None and not Path(depth).exists():
        raise FileNotFoundError(f"depth not found: {depth}")
    if isinstance(camera, (str, Path)):
        camera = Intrinsics.from_file(camera)
    pipe = HarvestPipeline(predictor, camera, **pipeline_kwargs)
    out_dir = None if out is None else Path(out)
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
    results = {}
    for path in images:
        rgb = read_image(path, rgb=True)
        dpath = find_depth(path, depth)
        dmap = None if dpath is None else read_depth(dpath)
        if dmap is not None and dmap.shape != rgb.shape[:2]:
            raise ValueError(f"depth {dpath} is {dmap.shape}, image {path} is {rgb.shape[:2]}")
        records = pipe(rgb, dmap)
        results[str(path)] = records
        if out_dir is not None:
            payload = {
                "image": str(path),
                "depth": None if dpath is None else str(dpath),
                "fruits": [r.to_dict() for r in records],
            }
            (out_dir / f"{path.stem}.json").write_text(json.dumps(payload, indent=1))
            preview = cv2.cvtColor(draw_records(rgb, records), cv2.COLOR_RGB2BGR)
            cv2.imwrite(str(out_dir / f"{path.stem}_harvest.jpg"), preview)
    return results
