"""Export fruitnet weights (or a model config, random init) to ONNX or OpenVINO IR.

Exit codes: 0 written, 2 bad input (missing weights, bad sizes or thresholds, an unsupported
opset, an output that cannot be written, no readable calibration image; unreadable ones among
good ones are skipped with a warning). A failed export leaves nothing of its own behind.

``--format openvino`` converts the ONNX graph to an OpenVINO IR (``<stem>_openvino_model/`` with
``<stem>.xml`` + ``.bin``, the ONNX metadata in its rt_info) at ``--precision f32`` (default),
``bf16`` (an inference-precision hint applied when the model is compiled) or ``int8`` (NNCF
post-training quantisation on ``--calib`` images; ``--int8`` means the same).

Examples:
    fruitnet export --weights runs/train/exp/weights/best.pt          # → best.onnx beside it
    fruitnet export --weights best.pt --dynamic --nms                 # in-graph NMS
    fruitnet export --weights best.pt --int8 --calib data/images/train --data data.yaml
    fruitnet export --weights yolov8n.yaml --nc 1 --out /tmp/v8n.onnx # random init
    fruitnet export --weights best.pt --format openvino               # → best_openvino_model/
    fruitnet export --weights best.pt --format openvino --precision int8 --calib data/images/train
    fruitnet export --weights runs/active/exp/weights/best.pt   # a direction model: [B, 9] mm
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

FORMATS = ("onnx", "openvino")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--weights", required=True, help="fruitnet .pt checkpoint or model YAML")
    p.add_argument("--format", default="onnx", choices=FORMATS, help="onnx (default) or openvino")
    p.add_argument(
        "--precision", help="openvino: f32 (default), bf16 (inference hint) or int8 (needs --calib)"
    )
    p.add_argument("--imgsz", type=int, nargs="+", help="H [W] (default: training size or 640)")
    p.add_argument("--batch", type=int, default=1, help="traced batch size")
    p.add_argument("--dynamic", action="store_true", help="dynamic batch, height and width")
    p.add_argument("--nms", action="store_true", help="in-graph NMS: output [B, max_det, 6]")
    p.add_argument("--conf", type=float, help="NMS score threshold (default: predict.conf)")
    p.add_argument("--iou", type=float, help="NMS IoU threshold (default: predict.iou)")
    p.add_argument("--max-det", type=int, help="detections per image (default: predict.max_det)")
    p.add_argument("--half", action="store_true", help="onnx: float16 weights and input")
    p.add_argument("--int8", action="store_true",
                   help="INT8 static quantisation (onnx: QDQ; openvino: NNCF)")  # fmt: skip
    p.add_argument("--calib", help="folder of calibration images for INT8")
    p.add_argument("--calib-images", type=int, default=64, help="calibration images used")
    p.add_argument("--data", help="with INT8: data YAML whose val split gives the mAP change")
    p.add_argument("--opset", type=int, default=17, help="ONNX opset, 11 to 20 (default 17)")
    p.add_argument("--nc", type=int, help="classes when --weights is a model YAML")
    p.add_argument("--out", help="output .onnx, or for openvino a .xml or a NAME_openvino_model "
                   "folder (default: next to the weights, same stem)")  # fmt: skip


def _precision(args: argparse.Namespace) -> str:
    """The OpenVINO precision ``--precision`` / ``--int8`` ask for (one of them may be given)."""
    if args.int8 and args.precision and args.precision.lower() != "int8":
        raise ValueError(f"--int8 and --precision {args.precision} contradict; give one")
    if args.half:
        raise ValueError("--half is for ONNX; OpenVINO keeps float32 weights (--precision bf16 "
                         "for a reduced-precision hint)")  # fmt: skip
    return "int8" if args.int8 else (args.precision or "f32")  # checked by export_openvino


def run(args: argparse.Namespace) -> int:
    from fruitnet.export.onnx_export import export

    if _is_direction(args.weights):
        return _run_direction(args)
    imgsz = None
    if args.imgsz:
        if len(args.imgsz) > 2:
            raise ValueError("--imgsz takes H or H W")
        imgsz = args.imgsz[0] if len(args.imgsz) == 1 else tuple(args.imgsz)
    options = dict(imgsz=imgsz, batch=args.batch, dynamic=args.dynamic, nms=args.nms,
                   calib=args.calib, calib_images=args.calib_images, opset=args.opset,
                   conf=args.conf, iou=args.iou, max_det=args.max_det, nc=args.nc)  # fmt: skip
    if args.format == "openvino":
        return _run_openvino(args, options)
    if args.precision:
        raise ValueError("--precision is for --format openvino; ONNX takes --half or --int8")
    path = export(args.weights, out=args.out, half=args.half, int8=args.int8, **options)
    if args.int8:
        from fruitnet.benchmark.int8 import format_int8_report, int8_report

        fp32 = path.with_name(path.stem + ".fp32.onnx")
        print(format_int8_report(int8_report(fp32, path, data=args.data), args.data),
              file=sys.stderr)  # fmt: skip
    print(path)
    return 0


def _is_direction(weights: str) -> bool:
    """Whether ``weights`` is a direction-model checkpoint (``task: direction``)."""
    from fruitnet.errors import CheckpointError
    from fruitnet.models.checkpoint import is_model_config, load_checkpoint

    if is_model_config(weights) or not Path(weights).is_file():
        return False
    try:
        return load_checkpoint(weights).get("task") == "direction"
    except CheckpointError:
        return False  # export() reports what is wrong with the file


def _run_direction(args: argparse.Namespace) -> int:
    """A direction-model checkpoint: ONNX only, input ``images`` [B, 3, S, S], output [B, 9] mm
    (:mod:`fruitnet.active.direction_export`)."""
    from fruitnet.active.direction_export import export_direction

    refused = [flag for flag, given in (("--nms", args.nms), ("--half", args.half),
               ("--int8", args.int8), ("--imgsz", args.imgsz), ("--calib", args.calib),
               ("--precision", args.precision), ("--nc", args.nc)) if given]  # fmt: skip
    if args.format != "onnx":
        refused.insert(0, f"--format {args.format}")
    if refused:
        raise ValueError(f"{args.weights} is a direction-model checkpoint: it exports to ONNX at "
                         f"its training crop size; remove {', '.join(refused)}")  # fmt: skip
    path = export_direction(args.weights, out=args.out, opset=args.opset, dynamic=args.dynamic,
                            batch=args.batch)  # fmt: skip
    print(path)
    return 0


def _run_openvino(args: argparse.Namespace, options: dict) -> int:
    from fruitnet.export.openvino_export import export_openvino

    precision = _precision(args)
    path = export_openvino(args.weights, out=args.out, precision=precision, **options)
    if precision == "int8":
        from fruitnet.benchmark.int8 import format_int8_report, int8_report

        float_options = {k: v for k, v in options.items() if k not in ("calib", "calib_images")}
        with tempfile.TemporaryDirectory(prefix="fruitnet-openvino-f32-") as tmp:
            f32 = export_openvino(args.weights, out=Path(tmp) / "f32_openvino_model",
                                  **float_options)  # fmt: skip
            report = int8_report(f32, path, data=args.data, runtime="openvino")
        print(format_int8_report(report, args.data), file=sys.stderr)
    print(path)
    return 0
