"""Harvest analysis of images: per-fruit json records and annotated previews.

Examples:
    fruitnet analyze --weights best.pt --source img.jpg --depth depth.png --camera camera.json
    fruitnet analyze --weights best.pt --source images/ --depth depth/ --out runs/analyze
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--weights", required=True, help="fruitnet checkpoint (.pt)")
    p.add_argument("--source", required=True, help="image file or directory")
    p.add_argument("--depth", help="depth file (mm) or directory of same-stem depth files")
    p.add_argument("--camera", help="camera intrinsics (.json/.yaml)")
    p.add_argument("--out", default="runs/analyze", help="output directory")


def run(args: argparse.Namespace) -> int:
    for flag in ("weights", "source", "depth", "camera"):
        value = getattr(args, flag)
        if value is not None and not Path(value).exists():
            raise FileNotFoundError(f"--{flag} not found: {value}")
    from fruitnet.harvest.analyze import analyze
    from fruitnet.inference.predictor import load

    results = analyze(load(args.weights), args.source, args.depth, args.camera, args.out)
    n = sum(len(r) for r in results.values())
    print(f"analyze: {n} fruits in {len(results)} images -> {args.out}")
    return 0
