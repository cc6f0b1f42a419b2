"""Render a synthetic orchard dataset (YOLO layout + depth + ground truth json).

Example:
    fruitnet synth --out datasets/orchard --train 400 --val 100 --imgsz 320 --seed 0
"""

from __future__ import annotations

import argparse
import time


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


def run(args: argparse.Namespace) -> int:
    from fruitnet.data.synthetic import generate_dataset

    t0 = time.perf_counter()
    yaml_path = generate_dataset(
        args.out, args.train, args.val, args.imgsz, args.seed, args.kind, args.workers,
        args.format, args.test,
    )  # fmt: skip
    n = args.train + args.val + args.test
    dt = time.perf_counter() - t0
    print(
        f"wrote {n} images to {yaml_path.parent} in {dt:.1f} s ({n / dt:.1f} img/s); "
        f"data config: {yaml_path}"
    )
    return 0
