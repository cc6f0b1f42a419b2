"""Import an Ultralytics (v8/11/12) or original YOLOv5 checkpoint into a fruitnet checkpoint.

The .pt file is read without executing any of its pickled code (restricted unpickler); only its
tensors and module state are used. Exit codes: 0 written, 2 refused or bad input.

Examples:
    python tools/import_weights.py yolov8n.pt --config yolov8n.yaml --out yolov8n_fruitnet.pt
    python tools/import_weights.py yolov8s.pt --config yolov8s.yaml --nc 2 --out start.pt
    python tools/import_weights.py yolov5n.pt --config yolov5n.yaml --out yolov5n_fruitnet.pt
"""

from __future__ import annotations

import argparse
import sys


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("src", help="Ultralytics / YOLOv5 .pt checkpoint")
    p.add_argument("--config", required=True, help="matching fruitnet model YAML (yolov8n.yaml)")
    p.add_argument("--out", required=True, help="fruitnet checkpoint to write")
    p.add_argument("--nc", type=int, help="classes (default: the checkpoint's)")
    p.add_argument(
        "--min-match", type=float, default=0.5, help="fraction of tensors that must match"
    )
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    from fruitnet.builder import ModelConfigError
    from fruitnet.engine.weights_import import (
        ImportWeightsError,
        UnsafeCheckpointError,
        import_weights,
    )

    try:
        _, report = import_weights(args.src, args.config, args.out, args.nc, args.min_match)
    except (UnsafeCheckpointError, ImportWeightsError, ModelConfigError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(report.summary())
    print(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
