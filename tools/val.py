"""Validate detections: COCO mAP (as pycocotools) of a results json against a COCO ground truth.

Or validate a trained checkpoint on a dataset (``--weights`` mode): a per-class table of P, R,
mAP50 and mAP50-95.

Exits 2 with a one-line error on a missing or malformed file.

Example:
    python tools/val.py --coco-gt instances_val.json --coco-dt results.json [--json]
    python tools/val.py --weights runs/train/exp/weights/best.pt [--data data.yaml] [--imgsz 320]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch loads (see tools/train.py)

_STAT_LABELS = (
    ("map50_95", "AP   IoU=0.50:0.95  area=all     maxDets=100"),
    ("map50", "AP   IoU=0.50       area=all     maxDets=100"),
    ("map75", "AP   IoU=0.75       area=all     maxDets=100"),
    ("map_small", "AP   IoU=0.50:0.95  area=small   maxDets=100"),
    ("map_medium", "AP   IoU=0.50:0.95  area=medium  maxDets=100"),
    ("map_large", "AP   IoU=0.50:0.95  area=large   maxDets=100"),
    ("ar1", "AR   IoU=0.50:0.95  area=all     maxDets=1"),
    ("ar10", "AR   IoU=0.50:0.95  area=all     maxDets=10"),
    ("ar100", "AR   IoU=0.50:0.95  area=all     maxDets=100"),
    ("ar_small", "AR   IoU=0.50:0.95  area=small   maxDets=100"),
    ("ar_medium", "AR   IoU=0.50:0.95  area=medium  maxDets=100"),
    ("ar_large", "AR   IoU=0.50:0.95  area=large   maxDets=100"),
)


def build_parser() -> argparse.ArgumentParser:
    """The command line; each mode adds its own argument group."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    coco = parser.add_argument_group("COCO json mode")
    coco.add_argument("--coco-gt", metavar="GT.json", help="COCO instances ground truth")
    coco.add_argument("--coco-dt", metavar="DT.json", help="COCO results list of detections")
    coco.add_argument("--max-dets", type=int, default=100, help="detections per image and class")
    model = parser.add_argument_group("checkpoint mode")
    model.add_argument("--weights", metavar="W.pt", help="fruitnet checkpoint to validate")
    model.add_argument("--data", help="data YAML (default: the checkpoint's, else the synthetic)")
    model.add_argument("--imgsz", type=int, help="input size (default: the training size)")
    model.add_argument("--batch", type=int, default=16)
    model.add_argument("--conf", type=float, default=0.001, help="confidence floor (mAP: 0.001)")
    model.add_argument("--iou", type=float, default=0.7, help="NMS IoU threshold")
    model.add_argument("--device", default="cpu")
    model.add_argument("--split", default="val", choices=("val", "test"))
    model.add_argument("--plots", metavar="DIR", help="write PR/F1 curves and confusion matrix")
    parser.add_argument("--json", action="store_true", help="print the metrics as JSON")
    return parser


def run_weights(args: argparse.Namespace) -> int:
    """``--weights`` mode: validate a checkpoint, print the per-class table (2 on bad input)."""
    from fruitnet.config import ConfigError
    from fruitnet.data import DataConfigError
    from fruitnet.engine.checkpoint import CheckpointError
    from fruitnet.engine.validator import format_metrics_table, validate

    try:
        metrics = validate(
            args.weights, data=args.data, imgsz=args.imgsz, batch=args.batch, conf=args.conf,
            iou=args.iou, device=args.device, split=args.split, plots_dir=args.plots,
        )  # fmt: skip
    except (CheckpointError, DataConfigError, ConfigError, OSError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({k: v for k, v in metrics.items() if _jsonable(v)}, indent=2))
    else:
        print(format_metrics_table(metrics))
    return 0


def _jsonable(value: object) -> bool:
    return isinstance(value, (int, float, str, list, dict)) and not hasattr(value, "shape")


def format_table(metrics: dict) -> str:
    """The 12 COCO stats and a per-class table, as text."""
    max_dets = metrics.get("max_dets", 100)
    lines = [
        f" {label.replace('maxDets=100', f'maxDets={max_dets}'):<46} = {metrics[key]:.3f}"
        for key, label in _STAT_LABELS
    ]
    lines += ["", f"{'class':>8} {'name':<20} {'GT':>7} {'AP50-95':>8} {'AP50':>8}"]
    for cat_id, row in metrics["per_class"].items():
        lines.append(
            f"{cat_id!s:>8} {row['name']:<20.20} {row['n_gt']:>7} "
            f"{row['map50_95']:>8.3f} {row['map50']:>8.3f}"
        )
    lines.append(
        f"{metrics['n_images']} images, {metrics['n_gt']} GT, {metrics['n_dt']} detections"
    )
    return "\n".join(lines)


def run_coco(args: argparse.Namespace) -> int:
    """``--coco-gt/--coco-dt`` mode: print the metrics; one-line error and 2 on bad input."""
    for what, path in (("ground-truth", args.coco_gt), ("detections", args.coco_dt)):
        if not Path(path).is_file():  # checked before the (slow) fruitnet import
            print(f"error: {what} file not found: {path}", file=sys.stderr)
            return 2
    from fruitnet.engine.coco_eval import evaluate_coco

    try:
        metrics = evaluate_coco(args.coco_gt, args.coco_dt, max_dets=args.max_dets)
    except (OSError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    metrics["max_dets"] = args.max_dets
    print(json.dumps(metrics, indent=2) if args.json else format_table(metrics))
    return 0


def main(argv: list[str] | None = None) -> int:
    """Parse ``argv`` and run the chosen mode; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.coco_gt or args.coco_dt:
        if not (args.coco_gt and args.coco_dt):
            parser.error("--coco-gt and --coco-dt must be given together")
        return run_coco(args)
    if args.weights:
        return run_weights(args)
    parser.error("nothing to evaluate: give --coco-gt GT.json --coco-dt DT.json or --weights W")
    return 2


if __name__ == "__main__":
    sys.exit(main())
