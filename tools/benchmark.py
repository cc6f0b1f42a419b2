"""Benchmark detectors side by side: params, GFLOPs, weight size, latency/FPS in torch and ONNX.

MODEL is a model YAML (random init; use --nc) or a fruitnet checkpoint. Exit codes: 0 done,
2 bad input (unknown runtime, missing weights, bad config).

Examples:
    python tools/benchmark.py yolov8n.yaml yolov8n-faster-se.yaml --nc 1
    python tools/benchmark.py runs/train/exp/weights/best.pt --runtime onnx --runs 100
    python tools/benchmark.py yolov8n.yaml --imgsz 320 --md bench.md --csv bench.csv
"""

from __future__ import annotations

import argparse
import sys


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("models", nargs="+", metavar="MODEL", help="model YAML or checkpoint")
    p.add_argument("--imgsz", type=int, default=640, help="square network input")
    p.add_argument("--batch", type=int, default=1, help="images per inference call")
    p.add_argument("--runtime", default="torch,onnx", help="comma list: torch, onnx")
    p.add_argument("--runs", type=int, default=50, help="timed runs (after warm-up)")
    p.add_argument("--warmup", type=int, default=10, help="untimed runs first")
    p.add_argument("--threads", type=int, help="compute threads (default: all cores)")
    p.add_argument("--nc", type=int, help="classes for model YAMLs")
    p.add_argument("--conf", type=float, default=0.25, help="post-process score threshold")
    p.add_argument("--csv", help="write the rows as CSV")
    p.add_argument("--md", help="write the Markdown table")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    from fruitnet.builder import ModelConfigError
    from fruitnet.engine.benchmark import RUNTIMES, benchmark_models, to_markdown, write_csv

    runtimes = tuple(r.strip() for r in args.runtime.split(",") if r.strip())
    bad = [r for r in runtimes if r not in RUNTIMES]
    if bad or not runtimes:
        print(
            f"error: unknown runtime {bad[0] if bad else '(none)'!r}; use torch,onnx",
            file=sys.stderr,
        )
        return 2
    if min(args.runs, args.batch, args.imgsz) < 1 or args.warmup < 0:
        print("error: --runs, --batch and --imgsz must be positive", file=sys.stderr)
        return 2
    try:
        rows = benchmark_models(
            args.models, imgsz=args.imgsz, batch=args.batch, runtimes=runtimes, runs=args.runs,
            warmup=args.warmup, nc=args.nc, threads=args.threads, conf=args.conf,
        )  # fmt: skip
    except (ValueError, ModelConfigError, FileNotFoundError) as err:  # ExportError is one
        print(f"error: {err}", file=sys.stderr)
        return 2
    table = to_markdown(rows)
    print(table, end="")
    if args.md:
        with open(args.md, "w") as fh:
            fh.write(table)
    if args.csv:
        write_csv(rows, args.csv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
