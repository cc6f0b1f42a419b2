"""Print a model's per-layer table, parameters and GFLOPs (or the registered modules).

Examples:
    fruitnet info yolov8n.yaml --nc 1
    fruitnet info configs/models/yolov8-ecc.yaml --scale s --imgsz 320
    fruitnet info --modules                       # every module name a model YAML may use
"""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", nargs="?", help="model YAML (path or name such as yolov8n.yaml)")
    p.add_argument("--nc", type=int, default=None, help="number of classes")
    p.add_argument("--scale", default=None, help="model scale (n, s, ...)")
    p.add_argument(
        "--imgsz", type=int, default=640, help="input size for GFLOPs (a stride multiple)"
    )
    p.add_argument("--modules", action="store_true", help="list the registered modules")


def run(args: argparse.Namespace) -> int:
    from fruitnet.config import check_imgsz
    from fruitnet.models.builder import build_model, list_modules
    from fruitnet.models.complexity import profile
    from fruitnet.registry import get

    if args.modules:
        for name in list_modules():
            print(f"{name:<16} {get(name).role}")
        return 0
    if not args.config:
        raise ValueError("give a model YAML (e.g. yolov8n.yaml) or --modules")
    model = build_model(args.config, nc=args.nc, scale=args.scale)
    imgsz = check_imgsz(args.imgsz, int(model.stride.max()), "--imgsz")
    stats = profile(model, imgsz=imgsz)
    print(model.info())
    print(f"GFLOPs at {imgsz}: {stats['gflops']:.2f} ({stats['flops_convention']})")
    return 0
