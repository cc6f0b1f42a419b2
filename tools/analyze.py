"""Harvest analysis of images: per-fruit json records and annotated previews.

Usage::

    python tools/analyze.py --weights best.pt --source img.jpg [--depth depth.png]
        [--camera camera.json] [--out runs/analyze]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", required=True, help="detector weights for fruitnet.load")
    parser.add_argument("--source", required=True, help="image file or directory")
    parser.add_argument("--depth", help="depth file (mm) or directory of same-stem depth files")
    parser.add_argument("--camera", help="camera intrinsics (.json/.yaml)")
    parser.add_argument("--out", default="runs/analyze", help="output directory")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    for flag in ("weights", "source", "depth", "camera"):
        value = getattr(args, flag)
        if value is not None and not Path(value).exists():
            print(f"analyze: --{flag} not found: {value}", file=sys.stderr)
            return 2
    import fruitnet
    from fruitnet.harvest.analyze import analyze

    try:
        load = fruitnet.load
    except (AttributeError, ImportError) as err:
        print(f"analyze: fruitnet.load is not available ({err})", file=sys.stderr)
        return 2
    try:
        predictor = load(args.weights)
    except Exception as err:  # any loader failure: report it in one line, no traceback
        print(f"analyze: cannot load weights {args.weights}: {err}", file=sys.stderr)
        return 2
    try:
        results = analyze(predictor, args.source, args.depth, args.camera, args.out)
    except (FileNotFoundError, ValueError) as err:
        print(f"analyze: {err}", file=sys.stderr)
        return 2
    n = sum(len(r) for r in results.values())
    print(f"analyze: {n} fruits in {len(results)} images -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
