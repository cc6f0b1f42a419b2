"""INT8 static quantisation of a trained detector: mAP change and speed-up vs FP32 ONNX.

From a trained fruitnet checkpoint: the FP32 ONNX export and its INT8 (QDQ, per-channel,
MinMax calibration on ``--calib-images`` training images; head decode kept in float), compared
by :func:`fruitnet.benchmark.int8.int8_report` (the same report ``fruitnet export --int8``
prints): validated with the project's validator on the data's val split next to the torch
checkpoint itself, and timed side by side (alternating blocks of runs, same session options) at
the training size and at ``--speed-imgsz``.

Usage:
    python benchmarks/int8.py --weights best.pt --data data.yaml [--calib-images 64] [--md F]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from common import publish


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--weights", required=True, type=Path)
    p.add_argument("--data", required=True, help="data YAML (val split evaluated)")
    p.add_argument("--calib", help="calibration image folder (default: the data's train images)")
    p.add_argument("--calib-images", type=int, default=64)
    p.add_argument("--speed-imgsz", type=int, default=640)
    p.add_argument("--runs", type=int, default=100)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--md", type=Path)
    args = p.parse_args(argv)
    from fruitnet.benchmark.int8 import int8_report
    from fruitnet.data import load_data_config
    from fruitnet.evaluation.validator import validate
    from fruitnet.export.onnx_export import export
    from fruitnet.models.checkpoint import load_checkpoint

    imgsz = int(load_checkpoint(args.weights).get("imgsz") or 640)
    calib = args.calib or str(load_data_config(args.data).train[0])
    lines = [f"INT8 vs FP32 for {args.weights} (trained at {imgsz}²), val split of {args.data}, "
             f"calibration: {args.calib_images} images of {calib}", "",
             "| model | mAP50 | mAP50-95 | P | R |", "|---|---|---|---|---|"]  # fmt: skip
    torch_m = validate(args.weights, data=args.data, imgsz=imgsz, batch=1)
    lines.append(f"| torch (checkpoint) | {torch_m['map50']:.4f} | {torch_m['map50_95']:.4f} | "
                 f"{torch_m['ul_precision']:.4f} | {torch_m['ul_recall']:.4f} |")  # fmt: skip
    reports = {}
    with tempfile.TemporaryDirectory() as tmp:
        for size in dict.fromkeys((imgsz, args.speed_imgsz)):
            fp32 = export(args.weights, out=Path(tmp) / f"fp32_{size}.onnx", imgsz=size)
            int8 = export(args.weights, out=Path(tmp) / f"int8_{size}.onnx", imgsz=size,
                          int8=True, calib=calib, calib_images=args.calib_images)  # fmt: skip
            data = args.data if size == imgsz else None  # accuracy at the training size
            reports[size] = int8_report(fp32, int8, data, args.runs, args.threads, warmup=10)
    r = reports[imgsz]
    for name, key in (("ONNX FP32", "fp32"), ("ONNX INT8", "int8")):
        lines.append(f"| {name} | {r[f'{key}_map50']:.4f} | {r[f'{key}_map50_95']:.4f} | "
                     f"{r[f'{key}_precision']:.4f} | {r[f'{key}_recall']:.4f} |")  # fmt: skip
    header = "| input | FP32 median (ms) | FP32 p90 | INT8 median (ms) | INT8 p90 | speed-up |"
    lines += ["", f"mAP50 change INT8 − FP32: {r['map50_change_points']:+.2f} points "
              "(COCO-style mAP50).", "", header, "|---|---|---|---|---|---|"]  # fmt: skip
    for size, s in reports.items():
        cells = [f"{s[k]:.2f}" for k in ("fp32_ms", "fp32_p90_ms", "int8_ms", "int8_p90_ms")]
        lines.append(f"| 1×3×{size}×{size} | {' | '.join(cells)} | {s['speedup']:.2f}× |")
    lines.append(f"\n{args.threads} intra-op threads, {args.runs} runs each in alternating blocks "
                 "of 10 after warm-up.")  # fmt: skip
    return publish("\n".join(lines), args.md)


if __name__ == "__main__":
    sys.exit(main())
