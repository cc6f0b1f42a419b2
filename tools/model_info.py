"""Print a model's per-layer table, parameters and GFLOPs.

Usage: python tools/model_info.py CONFIG [--nc N] [--scale S] [--imgsz 640]
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config", help="model YAML (path or name such as yolov8n.yaml)")
    parser.add_argument("--nc", type=int, default=None, help="number of classes")
    parser.add_argument("--scale", default=None, help="model scale (n, s, ...)")
    parser.add_argument("--imgsz", type=int, default=640, help="input size for GFLOPs")
    args = parser.parse_args(argv)

    import fruitnet

    model = fruitnet.build_model(args.config, nc=args.nc, scale=args.scale)
    stats = fruitnet.profile(model, imgsz=args.imgsz)
    print(model.info())
    print(f"GFLOPs at {args.imgsz}: {stats['gflops']:.2f} ({stats['flops_convention']})")
    return 0


if __name__ == "__main__":
    from fruitnet.cli import run

    sys.exit(run(main))
