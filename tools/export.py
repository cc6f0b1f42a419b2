"""Export fruitnet weights (or a model config, random init) to ONNX.

Exit codes: 0 written, 2 bad input (missing weights, bad sizes, missing calibration images).

Examples:
    python tools/export.py --weights runs/train/exp/weights/best.pt          # → best.onnx beside it
    python tools/export.py --weights best.pt --dynamic --nms                 # in-graph NMS
    python tools/export.py --weights best.pt --int8 --calib data/images/train
    python tools/export.py --weights yolov8n.yaml --nc 1 --out /tmp/v8n.onnx # random init
"""

from __future__ import annotations

import argparse
import sys


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--weights", required=True, help="fruitnet .pt checkpoint or model YAML")
    p.add_argument("--imgsz", type=int, nargs="+", help="H [W] (default: training size or 640)")
    p.add_argument("--batch", type=int, default=1, help="traced batch size")
    p.add_argument("--dynamic", action="store_true", help="dynamic batch, height and width")
    p.add_argument("--nms", action="store_true", help="in-graph NMS: output [B, max_det, 6]")
    p.add_argument("--conf", type=float, default=0.25, help="NMS score threshold (with --nms)")
    p.add_argument("--iou", type=float, default=0.7, help="NMS IoU threshold (with --nms)")
    p.add_argument("--max-det", type=int, default=300, help="detections per image (with --nms)")
    p.add_argument("--half", action="store_true", help="float16 weights and input")
    p.add_argument("--int8", action="store_true", help="INT8 static quantisation (QDQ)")
    p.add_argument("--calib", help="folder of calibration images for --int8")
    p.add_argument("--calib-images", type=int, default=64, help="calibration images used")
    p.add_argument("--data", help="with --int8: data YAML whose val split gives the mAP change")
    p.add_argument("--opset", type=int, default=17)
    p.add_argument("--nc", type=int, help="classes when --weights is a model YAML")
    p.add_argument("--out", help="output .onnx (default: next to the weights, same stem)")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    from fruitnet.builder import ModelConfigError
    from fruitnet.engine.export import ExportError, export

    imgsz = None
    if args.imgsz:
        if len(args.imgsz) > 2:
            print("error: --imgsz takes H or H W", file=sys.stderr)
            return 2
        imgsz = args.imgsz[0] if len(args.imgsz) == 1 else tuple(args.imgsz)
    try:
        path = export(
            args.weights, out=args.out, imgsz=imgsz, batch=args.batch, dynamic=args.dynamic,
            nms=args.nms, half=args.half, int8=args.int8, calib=args.calib,
            calib_images=args.calib_images, opset=args.opset, conf=args.conf, iou=args.iou,
            max_det=args.max_det, nc=args.nc,
        )  # fmt: skip
    except (ExportError, ModelConfigError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.int8:
        from fruitnet.deploy.quantize import int8_report

        fp32 = path.with_name(path.stem + ".fp32.onnx")
        r = int8_report(fp32, path, data=args.data)
        line = (f"INT8 speed-up {r['speedup']:.2f}x ({r['fp32_ms']:.1f} -> {r['int8_ms']:.1f} ms "
                f"median, {r['threads']} threads)")  # fmt: skip
        if args.data:
            line += (
                f"; mAP50 {r['fp32_map50']:.4f} -> {r['int8_map50']:.4f} "
                f"({r['map50_change_points']:+.2f} points) on the val split of {args.data}"
            )
        print(line, file=sys.stderr)
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
