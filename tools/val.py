"""Validate detections: COCO mAP (as pycocotools) of a results json against a COCO ground truth.

Exits 2 with a one-line error on a missing or malformed file.

Example:
    python tools/val.py --coco-gt instances_val.json --coco-dt results.json [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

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
    parser.add_argument("--json", action="store_true", help="print the metrics as JSON")
    return parser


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
    parser.error("nothing to evaluate: give --coco-gt GT.json --coco-dt DT.json")
    return 2


if __name__ == "__main__":
    sys.exit(main())
