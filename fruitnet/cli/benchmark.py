"""Benchmark detectors side by side: params, GFLOPs, weight size, latency/FPS in torch and ONNX.

MODEL is a model YAML (random init; use --nc) or a fruitnet checkpoint. Exit codes: 0 done,
2 bad input (unknown runtime, missing weights, bad config, a size, count or threshold out of
range).

Examples:
    fruitnet benchmark yolov8n.yaml yolov8n-faster-se.yaml --nc 1
    fruitnet benchmark runs/train/exp/weights/best.pt --runtime onnx --runs 100
    fruitnet benchmark yolov8n.yaml --imgsz 320 --md bench.md --csv bench.csv
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("models", nargs="+", metavar="MODEL", help="model YAML or checkpoint")
    p.add_argument("--imgsz", type=int, default=640, help="square network input")
    p.add_argument("--batch", type=int, default=1, help="images per inference call")
    p.add_argument("--runtime", default="torch,onnx", help="comma list: torch, onnx")
    p.add_argument("--runs", type=int, default=50, help="timed runs (after warm-up)")
    p.add_argument("--warmup", type=int, default=10, help="untimed runs first")
    p.add_argument("--threads", type=int, help="compute threads (default: all cores)")
    p.add_argument("--nc", type=int, help="classes for model YAMLs")
    p.add_argument("--conf", type=float, help="post-process score threshold (predict.conf)")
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
        warmup=args.warmup, nc=args.nc, threads=args.threads, conf=args.conf,
    )  # fmt: skip
    table = to_markdown(rows)
    print(table, end="")
    if args.md:
        with open(args.md, "w") as fh:
            fh.write(table)
    if args.csv:
        write_csv(rows, args.csv)
    return 0
