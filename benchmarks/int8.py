"""INT8 static quantisation of a trained detector: mAP change and speed-up vs FP32 ONNX.

From a trained fruitnet checkpoint: the FP32 ONNX export and its INT8 (QDQ, per-channel,
MinMax calibration on ``--calib-images`` training images; head decode kept in float), both
validated with the project's validator on the data's val split (``OrtModule``; conf 0.001, IoU
0.7) next to the torch checkpoint itself, then timed side by side (alternating blocks of runs,
same session options) at the training size and at ``--speed-imgsz``.

Usage:
    python benchmarks/int8.py --weights best.pt --data data.yaml [--calib-images 64] [--md F]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np


def onnx_metrics(path: Path, data: str, imgsz: int) -> dict:
    import onnxruntime as ort

    from fruitnet.evaluation.validator import validate
    from fruitnet.export.metadata import read_metadata
    from fruitnet.inference.onnx_runtime import OrtModule, session_options

    session = ort.InferenceSession(str(path), sess_options=session_options(),
                                   providers=["CPUExecutionProvider"])  # fmt: skip
    return validate(OrtModule(session, read_metadata(path)), data=data, imgsz=imgsz, batch=1)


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
    from fruitnet.benchmark.timing import frame_blob, time_onnx_side_by_side
    from fruitnet.data import load_data_config
    from fruitnet.evaluation.validator import validate
    from fruitnet.export.onnx_export import export
    from fruitnet.models.checkpoint import load_checkpoint

    imgsz = int(load_checkpoint(args.weights).get("imgsz") or 640)
    cfg = load_data_config(args.data)
    calib = args.calib or str(cfg.train[0] if isinstance(cfg.train, list) else cfg.train)
    lines = [f"INT8 vs FP32 for {args.weights} (trained at {imgsz}²), val split of {args.data}, "
             f"calibration: {args.calib_images} images of {calib}", "",
             "| model | mAP50 | mAP50-95 | P | R |", "|---|---|---|---|---|"]  # fmt: skip
    torch_m = validate(args.weights, data=args.data, imgsz=imgsz, batch=1)
    speeds = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        paths = {}
        for size in dict.fromkeys((imgsz, args.speed_imgsz)):
            fp32 = export(args.weights, out=tmp / f"fp32_{size}.onnx", imgsz=size)
            int8 = export(args.weights, out=tmp / f"int8_{size}.onnx", imgsz=size, int8=True,
                          calib=calib, calib_images=args.calib_images)  # fmt: skip
            paths[size] = {"FP32": fp32, "INT8": int8}
        rows = {"torch (checkpoint)": torch_m}
        rows["ONNX FP32"] = onnx_metrics(paths[imgsz]["FP32"], args.data, imgsz)
        rows["ONNX INT8"] = onnx_metrics(paths[imgsz]["INT8"], args.data, imgsz)
        for name, m in rows.items():
            lines.append(f"| {name} | {m['map50']:.4f} | {m['map50_95']:.4f} | "
                         f"{m['ul_precision']:.4f} | {m['ul_recall']:.4f} |")  # fmt: skip
        drop = 100 * (rows["ONNX FP32"]["map50"] - rows["ONNX INT8"]["map50"])
        header = "| input | FP32 median (ms) | FP32 p90 | INT8 median (ms) | INT8 p90 | speed-up |"
        lines += ["", f"mAP50 change INT8 − FP32: {-drop:+.2f} points (COCO-style mAP50).", "",
                  header, "|---|---|---|---|---|---|"]  # fmt: skip
        for size, pair in paths.items():
            s = time_onnx_side_by_side(pair, frame_blob(size), args.runs, 10, args.threads)
            f, q = np.median(s["FP32"]), np.median(s["INT8"])
            speeds.append(f / q)
            p90 = {k: np.percentile(v, 90) for k, v in s.items()}
            lines.append(f"| 1×3×{size}×{size} | {f:.2f} | {p90['FP32']:.2f} | {q:.2f} | "
                         f"{p90['INT8']:.2f} | {f / q:.2f}× |")  # fmt: skip
    lines.append(f"\n{args.threads} intra-op threads, {args.runs} runs each in alternating blocks "
                 "of 10 after warm-up.")  # fmt: skip
    text = "\n".join(lines) + "\n"
    print(text)
    if args.md:
        args.md.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
