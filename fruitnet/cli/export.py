"""Export fruitnet weights (or a model config, random init) to ONNX.

Exit codes: 0 written, 2 bad input (missing weights, bad sizes or thresholds, an unsupported
opset, an output that cannot be written, no readable calibration image; unreadable ones among
good ones are skipped with a warning). A failed export leaves nothing of its own behind.

Examples:
    fruitnet export --weights runs/train/exp/weights/best.pt          # → best.onnx beside it
    fruitnet export --weights best.pt --dynamic --nms                 # in-graph NMS
    fruitnet export --weights best.pt --int8 --calib data/images/train --data data.yaml
    fruitnet export --weights yolov8n.yaml --nc 1 --out /tmp/v8n.onnx # random init
"""

from __future__ import annotations

import argparse
import sys


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--weights", required=True, help="fruitnet .pt checkpoint or model YAML")
    p.add_argument("--imgsz", type=int, nargs="+", help="H [W] (default: training size or 640)")
    p.add_argument("--batch", type=int, default=1, help="traced batch size")
    p.add_argument("--dynamic", action="store_true", help="dynamic batch, height and width")
    p.add_argument("--nms", action="store_true", help="in-graph NMS: output [B, max_det, 6]")
    p.add_argument("--conf", type=float, help="NMS score threshold (default: predict.conf)")
    p.add_argument("--iou", type=float, help="NMS IoU threshold (default: predict.iou)")
    p.add_argument("--max-det", type=int, help="detections per image (default: predict.max_det)")
    p.add_argument("--half", action="store_true", help="float16 weights and input")
    p.add_argument("--int8", action="store_true", help="INT8 static quantisation (QDQ)")
    p.add_argument("--calib", help="folder of calibration images for --int8")
    p.add_argument("--calib-images", type=int, default=64, help="calibration images used")
    p.add_argument("--data", help="with --int8: data YAML whose val split gives the mAP change")
    p.add_argument("--opset", type=int, default=17, help="ONNX opset, 11 to 20 (default 17)")
    p.add_argument("--nc", type=int, help="classes when --weights is a model YAML")
    p.add_argument("--out", help="output .onnx (default: next to the weights, same stem)")


def run(args: argparse.Namespace) -> int:
    from fruitnet.export.onnx_export import export

    imgsz = None
    if args.imgsz:
        if len(args.imgsz) > 2:
            raise ValueError("--imgsz takes H or H W")
        imgsz = args.imgsz[0] if len(args.imgsz) == 1 else tuple(args.imgsz)
    path = export(
        args.weights, out=args.out, imgsz=imgsz, batch=args.batch, dynamic=args.dynamic,
        nms=args.nms, half=args.half, int8=args.int8, calib=args.calib,
        calib_images=args.calib_images, opset=args.opset, conf=args.conf, iou=args.iou,
        max_det=args.max_det, nc=args.nc,
    )  # fmt: skip
    if args.int8:
        from fruitnet.benchmark.int8 import format_int8_report, int8_report

        fp32 = path.with_name(path.stem + ".fp32.onnx")
        print(format_int8_report(int8_report(fp32, path, data=args.data), args.data),
              file=sys.stderr)  # fmt: skip
    print(path)
    return 0
