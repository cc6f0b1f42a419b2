"""Import an Ultralytics (v8/11/12) or original YOLOv5 checkpoint into a fruitnet checkpoint.

The .pt file is read without executing any of its pickled code (restricted unpickler); only its
tensors and module state are used. Exit codes: 0 written, 2 refused or bad input.

Examples:
    fruitnet import yolov8n.pt --config yolov8n.yaml --out yolov8n_fruitnet.pt
    fruitnet import yolov8s.pt --config yolov8s.yaml --nc 2 --out start.pt
    fruitnet import yolov5n.pt --config yolov5n.yaml --out yolov5n_fruitnet.pt
"""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("src", help="Ultralytics / YOLOv5 .pt checkpoint")
    p.add_argument("--config", required=True, help="matching fruitnet model YAML (yolov8n.yaml)")
    p.add_argument("--out", required=True, help="fruitnet checkpoint to write")
    p.add_argument("--nc", type=int, help="classes (default: the checkpoint's)")
    p.add_argument(
        "--min-match", type=float, default=0.5, help="fraction of tensors that must match"
    )


def run(args: argparse.Namespace) -> int:
    from fruitnet.models.weights_import import import_weights

    if not 0.0 <= args.min_match <= 1.0:  # also refuses NaN, which would accept any match
        raise ValueError(f"--min-match must be a fraction in [0, 1], got {args.min_match}")

    _, report = import_weights(args.src, args.config, args.out, args.nc, args.min_match)
    print(report.summary())
    print(args.out)
    return 0
