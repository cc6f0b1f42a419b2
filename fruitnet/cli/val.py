"""Validate a checkpoint on a dataset, or a COCO results file against a COCO ground truth.

``--weights`` mode: a per-class table of P, R, mAP50 and mAP50-95 (COCO-exact, with the
Ultralytics-style numbers alongside). ``--coco-gt/--coco-dt`` mode: the 12 COCO stats, equal to
pycocotools', of boxes (``--iou-type bbox``) or masks (``segm``: GT ``segmentation`` polygons or
RLE, results with RLE ``segmentation``). Exits 2 with a one-line error on a missing or malformed
file, a checkpoint whose class count differs from the data YAML's, ``--conf``/``--iou`` outside
[0, 1] or an ``--imgsz`` outside [1, 8192] (one that is not a multiple of the model stride is
rounded up, with a notice).

Examples:
    fruitnet val --weights runs/train/exp/weights/best.pt [--data data.yaml] [--imgsz 320]
    fruitnet val --coco-gt instances_val.json --coco-dt results.json [--iou-type segm] [--json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    coco = p.add_argument_group("COCO json mode")
    coco.add_argument("--coco-gt", metavar="GT.json", help="COCO instances ground truth")
    coco.add_argument("--coco-dt", metavar="DT.json", help="COCO results list of detections")
    coco.add_argument("--max-dets", type=int, default=100, help="detections per image and class")
    coco.add_argument(
        "--iou-type", default="bbox", choices=("bbox", "segm"), help="box or mask IoU (COCO segm)"
    )
    model = p.add_argument_group("checkpoint mode")
    model.add_argument("--weights", metavar="W.pt",
                       help="fruitnet checkpoint, .onnx or OpenVINO IR to validate")  # fmt: skip
    model.add_argument("--data", help="data YAML (default: the checkpoint's, else the synthetic)")
    model.add_argument("--imgsz", type=int, help="input size (default: the training size)")
    model.add_argument("--batch", type=int, default=16)
    model.add_argument("--conf", type=float, help="confidence floor (default: train.val_conf)")
    model.add_argument("--iou", type=float, help="NMS IoU threshold (default: train.val_iou)")
    model.add_argument("--device", default="cpu")
    model.add_argument(
        "--half", action="store_true", help="bf16 on a CPU (fast with native bf16), fp16 on CUDA"
    )
    model.add_argument("--split", default="val", choices=("val", "test"))
    model.add_argument("--plots", metavar="DIR", help="write PR/F1 curves and confusion matrix")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")


def run(args: argparse.Namespace) -> int:
    if args.coco_gt or args.coco_dt:
        if not (args.coco_gt and args.coco_dt):
            raise ValueError("--coco-gt and --coco-dt must be given together")
        return _run_coco(args)
    if args.weights:
        return _run_weights(args)
    raise ValueError("nothing to evaluate: give --coco-gt GT.json --coco-dt DT.json or --weights W")


def _run_weights(args: argparse.Namespace) -> int:
    from fruitnet.evaluation.report import format_metrics_table
    from fruitnet.evaluation.validator import validate

    metrics = validate(
        args.weights, data=args.data, imgsz=args.imgsz, batch=args.batch, conf=args.conf,
        iou=args.iou, device=args.device, split=args.split, half=args.half,
    )  # fmt: skip
    if args.plots:
        from fruitnet.plots.metrics import plot_metrics

        plot_metrics(metrics, args.plots)
    if args.json:
        print(json.dumps({k: v for k, v in metrics.items() if _jsonable(v)}, indent=2))
    else:
        print(format_metrics_table(metrics))
    return 0


def _jsonable(value: object) -> bool:
    return isinstance(value, (int, float, str, list, dict)) and not hasattr(value, "shape")


def _run_coco(args: argparse.Namespace) -> int:
    for what, path in (("ground-truth", args.coco_gt), ("detections", args.coco_dt)):
        if not Path(path).is_file():
            raise FileNotFoundError(f"{what} file not found: {path}")
    from fruitnet.evaluation.coco_eval import evaluate_coco
    from fruitnet.evaluation.report import format_coco_summary

    metrics = evaluate_coco(
        args.coco_gt, args.coco_dt, iou_type=args.iou_type, max_dets=args.max_dets
    )
    metrics.update(max_dets=args.max_dets, iou_type=args.iou_type)
    print(json.dumps(metrics, indent=2) if args.json else format_coco_summary(metrics))
    return 0
