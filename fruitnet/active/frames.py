"""Simulator frames as a YOLO segmentation dataset, to train the detector used in the loop.

Frame ``i`` of seed ``S`` is a new scene (the ``frames`` seed stream, so no scene of the grid
dataset or of the evaluation episodes), viewed from a random target's start pose moved by a
uniform random offset inside the 5 × 5 × 3 grid's box: the distances and angles the closed loop
sees. Every fruit with at least ``min_pixels`` visible pixels is labelled (class 0 ``fruit``):
its visible mask as a polygon row in ``labels/``, its amodal mask (the full projection clipped to
the image) line for line in ``labels_amodal/`` (:mod:`fruitnet.data.formats` reads both), so
``fruitnet train`` can fit a box, segmentation or amodal segmentation model on ``data.yaml``.

Layout::

    OUT/data.yaml                   train: images/train, val: images/val, names: {0: fruit}
    OUT/images/{train,val}/000123.png
    OUT/labels/{train,val}/000123.txt
    OUT/labels_amodal/{train,val}/000123.txt
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from fruitnet.active.collect import default_sim_factory, png_bytes, sim_config_dict, write_atomic
from fruitnet.active.env import STREAMS, derive_seed
from fruitnet.active.grid import ViewGrid
from fruitnet.active.parallel import WORKER, run_indices

__all__ = ["frame_labels", "write_frames"]

NAMES = {0: "fruit"}


def frame_labels(frame: Any, min_pixels: int = 20) -> tuple[list[str], list[str]]:
    """YOLO polygon rows of a frame's fruits: visible and amodal, line for line.

    Args:
        frame: A ``SimFrame`` rendered with ``amodal=True``.
        min_pixels: Least visible pixels of a labelled fruit.
    """
    from fruitnet.data.synthetic.polygons import join_pieces, mask_pieces, polygon_row

    if frame.amodal_masks is None:
        raise ValueError("frame_labels: render the frame with amodal=True")
    h, w = frame.rgb.shape[:2]
    visible_rows, amodal_rows = [], []
    for k in range(len(frame.fruit_ids)):
        vis = frame.visible_masks[k]
        if int(vis.sum()) < min_pixels:
            continue
        vp, ap = mask_pieces(vis), mask_pieces(frame.amodal_masks[k] | vis)
        if not vp or not ap:
            continue
        visible_rows.append(polygon_row(0, join_pieces(vp), w, h))
        amodal_rows.append(polygon_row(0, join_pieces(ap), w, h))
    return visible_rows, amodal_rows


def _init(settings: dict) -> None:
    WORKER["frames"] = settings
    WORKER["sim"] = settings["sim_factory"](settings["sim"])


def _frame(index: int) -> int:
    s, sim = WORKER["frames"], WORKER["sim"]
    key = STREAMS["frames"]
    sim.reset(derive_seed(key, s["seed"], index))
    rng = np.random.default_rng(derive_seed(key, s["seed"], index, 1))
    target = int(rng.integers(len(sim.fruits)))
    start = sim.start_pose(target, rng)
    half = np.abs(ViewGrid().offsets).max(0)
    pose = sim.offset_pose(start, rng.uniform(-half, half))
    frame = sim.render(pose, amodal=True)
    visible, amodal = frame_labels(frame, s["min_pixels"])
    split = "val" if index >= s["n_train"] else "train"
    out, name = Path(s["out"]), f"{index:06d}"
    write_atomic(out / "images" / split / f"{name}.png", png_bytes(frame.rgb))
    write_atomic(
        out / "labels_amodal" / split / f"{name}.txt", "".join(f"{r}\n" for r in amodal).encode()
    )
    write_atomic(
        out / "labels" / split / f"{name}.txt", "".join(f"{r}\n" for r in visible).encode()
    )
    return len(visible)


def write_frames(
    out: str | os.PathLike,
    n: int,
    seed: int = 0,
    *,
    val_fraction: float = 0.2,
    workers: int = 2,
    sim_config: Any = None,
    min_pixels: int = 20,
    progress: bool = True,
    sim_factory: Any = default_sim_factory,
) -> Path:
    """Render ``n`` labelled frames into ``out`` (see the module docstring).

    Args:
        out: Output folder (frames of the same names are replaced).
        n: Frames; the last ``round(n · val_fraction)`` (at least 1 when ``n >= 2``) are ``val``.
        seed: Base seed (same seed → same frames).
        val_fraction: Share of validation frames.
        workers: Processes (``0``/``1``: this process).
        sim_config: ``SimConfig`` or dict (default ``SimConfig()``).
        min_pixels: Least visible pixels of a labelled fruit.
        progress: Show a progress bar.
        sim_factory: Builds a simulator from a ``SimConfig`` dict in each worker.

    Returns:
        Path of ``data.yaml``.
    """
    if n < 1:
        raise ValueError(f"frames: --n must be >= 1, got {n}")
    if not 0 <= val_fraction < 1:
        raise ValueError(f"frames: val_fraction must be in [0, 1), got {val_fraction}")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"frames: --out {out} is a file, not a folder")
    n_val = min(n - 1, max(1 if n >= 2 else 0, round(n * val_fraction)))
    sim = (
        sim_config_dict(sim_config)
        if sim_factory is default_sim_factory
        else dict(sim_config or {})
    )
    settings = {"out": str(out), "seed": int(seed), "sim": sim, "n_train": n - n_val,
                "min_pixels": int(min_pixels), "sim_factory": sim_factory}  # fmt: skip
    for sub in ("images", "labels", "labels_amodal"):
        for split in ("train", "val"):
            (out / sub / split).mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    counts = run_indices(list(range(n)), _frame, _init, (settings,), workers, progress, "frames")
    data = {
        "train": "images/train",
        "val": "images/val" if n_val else "images/train",
        "names": dict(NAMES),
        "active_frames": {
            "seed": int(seed),
            "n": n,
            "val": n_val,
            "instances": int(sum(counts)),
            "min_pixels": int(min_pixels),
            "seconds": round(time.perf_counter() - t0, 2),
            "sim": sim,
        },
    }
    path = out / "data.yaml"
    write_atomic(path, yaml.safe_dump(data, sort_keys=False).encode())
    return path
