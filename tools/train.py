"""Train a detector from an experiment YAML or a model YAML.

Exit codes: 0 done, 1 training failed (e.g. a non-finite loss; the last good checkpoint is kept),
2 bad input (missing config/data folder, bad override, unreadable checkpoint).

Examples:
    python tools/train.py                                   # configs/experiments/default.yaml
    python tools/train.py configs/experiments/default.yaml epochs=5
    python tools/train.py yolov8n.yaml --data data.yaml --epochs 50 --imgsz 640 --batch 16
    python tools/train.py configs/models/yolov5.yaml scale=n train.lr0=0.005
    python tools/train.py --resume                          # newest runs/train/*/weights/last.pt
    torchrun --nproc_per_node 2 tools/train.py configs/experiments/default.yaml
"""

from __future__ import annotations

import argparse
import os
import sys

# Before torch loads: idle OpenMP threads sleep instead of spinning, which keeps 2 compute threads
# fast on a shared CPU (see fruitnet.engine.trainer_state.cpu_threads). Not OMP_NUM_THREADS=1.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from fruitnet.engine.experiment import EXPERIMENT_ROOT  # noqa: E402

DEFAULT_CONFIG = EXPERIMENT_ROOT / "default.yaml"


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("config", nargs="?", help="experiment or model YAML (default: default.yaml)")
    p.add_argument("overrides", nargs="*", help="key=value overrides (dotted for nested keys)")
    p.add_argument("--data", help="data YAML (default: the embedded synthetic dataset)")
    p.add_argument("--epochs", type=int)
    p.add_argument("--imgsz", type=int)
    p.add_argument("--batch", type=int)
    p.add_argument("--device", help="cpu, 0, cuda:1")
    p.add_argument("--workers", type=int)
    p.add_argument("--project", help="runs folder (default runs/train)")
    p.add_argument("--name", help="run name (default expN)")
    p.add_argument(
        "--resume", nargs="?", const="", default=None,
        help="continue from a last.pt or run folder (default: the newest run's last.pt)",
    )  # fmt: skip
    args = p.parse_intermixed_args(argv)
    if args.config and "=" in args.config:  # only overrides were given
        args.overrides.insert(0, args.config)
        args.config = None
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    from fruitnet.config import ConfigError
    from fruitnet.data import DataConfigError
    from fruitnet.engine.checkpoint import CheckpointError
    from fruitnet.engine.trainer import TrainingError, train
    from fruitnet.engine.trainer_state import find_last_checkpoint

    overrides = list(args.overrides)
    if args.data:
        overrides.append(f"data={args.data}")
    for key in ("epochs", "imgsz", "batch", "device", "workers", "project", "name"):
        value = getattr(args, key)
        if value is not None:
            overrides.append(f"train.{key}={value}")
    try:
        if args.resume is not None:
            project = args.project or "runs/train"
            target = args.resume or (f"{project}/{args.name}" if args.name else None)
            result = train(resume=find_last_checkpoint(target, project))
        else:
            result = train(args.config or DEFAULT_CONFIG, overrides)
    except (ConfigError, DataConfigError, CheckpointError, FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except TrainingError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted; resume with --resume", file=sys.stderr)
        return 130
    if result.run_dir is not None:
        m = result.metrics
        print(
            f"done: {result.epochs_run} epochs in {result.train_seconds / 60:.1f} min "
            f"({result.images_per_second:.1f} train images/s); best mAP50 "
            f"{m.get('map50', 0):.4f} mAP50-95 {m.get('map50_95', 0):.4f}; "
            f"results in {result.run_dir}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
