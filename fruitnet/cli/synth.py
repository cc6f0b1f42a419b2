"""Render a synthetic orchard dataset (YOLO layout + depth + ground truth json).

Exit codes: 0 written, 2 bad input (an --out that is empty or a file, negative counts, no images
to render, an --imgsz outside [1, 8192]).

With ``--segments`` the labels are segmentation polygons: visible masks in ``labels/``, amodal
masks in ``labels_amodal/`` (line for line) and COCO ``annotations/instances_<split>.json``; the
images are those of the same seed without it.

Example:
    fruitnet synth --out datasets/orchard --train 400 --val 100 --imgsz 320 --seed 0
    fruitnet synth --out datasets/orchard-seg --segments
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="output folder (earlier frames in it are replaced)")
    p.add_argument("--train", type=int, default=400, help="training images")
    p.add_argument("--val", type=int, default=100, help="validation images")
    p.add_argument("--test", type=int, default=0, help="test images")
    p.add_argument("--imgsz", type=int, default=320, help="square image size")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--kind", choices=("apple", "tomato"), default="apple")
    p.add_argument("--workers", type=int, default=None, help="processes (default: CPU count)")
    p.add_argument("--format", choices=("jpg", "png"), default="jpg", help="image format")
    p.add_argument(
        "--segments",
        action="store_true",
        help="write polygon labels (visible in labels/, amodal in labels_amodal/) and COCO json",
    )


def check_args(args: argparse.Namespace) -> None:
    """Refuse arguments that would render nothing, or render into the wrong place."""
    from fruitnet.config import check_imgsz

    if not args.out.strip():
        raise ValueError("--out is empty; give the dataset folder to write")
    if Path(args.out).exists() and not Path(args.out).is_dir():
        raise ValueError(f"--out {args.out}: is a file, not a folder")
    for flag in ("train", "val", "test", "workers"):
        value = getattr(args, flag)
        if value is not None and value < 0:
            raise ValueError(f"--{flag} must be >= 0, got {value}")
    if args.train + args.val + args.test == 0:
        raise ValueError("--train, --val and --test are all 0: no images to render")
    check_imgsz(args.imgsz, 1, "--imgsz")


def run(args: argparse.Namespace) -> int:
    from fruitnet.data.synthetic import generate_dataset

    check_args(args)

    t0 = time.perf_counter()
    yaml_path = generate_dataset(
        args.out, args.train, args.val, args.imgsz, args.seed, args.kind, args.workers,
        args.format, args.test, segments=args.segments,
    )  # fmt: skip
    n = args.train + args.val + args.test
    dt = time.perf_counter() - t0
    what = "images with segment labels" if args.segments else "images"
    print(
        f"wrote {n} {what} to {yaml_path.parent} in {dt:.1f} s ({n / dt:.1f} img/s); "
        f"data config: {yaml_path}"
    )
    return 0
