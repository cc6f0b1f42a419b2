"""Benchmark detectors side by side: params, GFLOPs, weight size, latency/FPS per runtime.

MODEL is a model YAML (random init; use --nc) or a fruitnet checkpoint. Runtimes: torch, onnx
(default: both), onnx-int8, openvino (f32), openvino-bf16, openvino-int8; the INT8 ones calibrate
on --calib, else on synthetic frames (their rows time speed, not accuracy). Exit codes: 0 done,
2 bad input (unknown runtime, missing weights, bad config, a size, count or threshold out of
range).

Examples:
    fruitnet benchmark yolov8n.yaml yolov8n-faster-se.yaml --nc 1
    fruitnet benchmark runs/train/exp/weights/best.pt --runtime onnx --runs 100
    fruitnet benchmark yolov8n.yaml --imgsz 320 --md bench.md --csv bench.csv
    fruitnet benchmark best.pt --runtime torch,onnx,openvino,openvino-int8 --threads 2
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("models", nargs="+", metavar="MODEL", help="model YAML or checkpoint")
    p.add_argument("--imgsz", type=int, default=640, help="square network input")
    p.add_argument("--batch", type=int, default=1, help="images per inference call")
    p.add_argument("--runtime", default="torch,onnx",
                   help="comma list: torch, torch-cl, torch-bf16, torch-bf16-cl, torch-compile, "
                   "onnx, onnx-int8, openvino, openvino-bf16, openvino-int8 "
                   "(default torch,onnx)")  # fmt: skip
    p.add_argument("--runs", type=int, default=50, help="timed runs (after warm-up)")
    p.add_argument("--warmup", type=int, default=10, help="untimed runs first")
    p.add_argument("--threads", type=int, help="compute threads (default: all cores)")
    p.add_argument("--nc", type=int, help="classes for model YAMLs")
    p.add_argument("--conf", type=float, help="post-process score threshold (predict.conf)")
    p.add_argument("--calib", help="INT8 runtimes: calibration image folder (default: synthetic)")
    p.add_argument("--calib-images", type=int, default=16, help="INT8 calibration images used")
    p.add_argument("--csv", help="write the rows as CSV")
    p.add_argument("--md", help="write the Markdown table")


def _check_writable(path: str | None, flag: str) -> None:
    if path is None:
        return
    target = Path(path)
    if target.is_dir():
        raise ValueError(f"{flag} {path}: is a folder; give the file to write")
    if not target.parent.is_dir():
        raise ValueError(f"{flag} {path}: {target.parent} is not an existing folder")


def run(args: argparse.Namespace) -> int:
    from fruitnet.benchmark.report import to_markdown, write_csv
    from fruitnet.benchmark.speed import benchmark_models

    runtimes = tuple(r.strip() for r in args.runtime.split(",") if r.strip())
    if not runtimes:
        raise ValueError("--runtime names no runtime; use torch,onnx")
    for flag in ("csv", "md"):  # refused now, not after the benchmark has run
        _check_writable(getattr(args, flag), f"--{flag}")
    rows = benchmark_models(
        args.models, imgsz=args.imgsz, batch=args.batch, runtimes=runtimes, runs=args.runs,
        warmup=args.warmup, nc=args.nc, threads=args.threads, conf=args.conf, calib=args.calib,
        calib_images=args.calib_images,
    )  # fmt: skip
    table = to_markdown(rows)
    print(table, end="")
    if args.md:
        with open(args.md, "w") as fh:
            fh.write(table)
    if args.csv:
        write_csv(rows, args.csv)
    return 0
