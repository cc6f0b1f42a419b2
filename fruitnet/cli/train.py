"""Train a detector from an experiment YAML or a model YAML.

Exit codes: 0 done, 1 training failed (e.g. a non-finite loss; the last good checkpoint is kept),
2 bad input (missing config/data folder, a data split with nothing usable, bad override or device,
unreadable checkpoint; for --resume a best.pt, a changed setting or a finished run without a
larger --epochs; an unwritable --project or a full disk), refused before the run folder is made.

Examples:
    fruitnet train                                       # configs/experiments/default.yaml
    fruitnet train default.yaml epochs=5                 # an experiment by name, key=value
    fruitnet train yolov8n.yaml --data data.yaml --epochs 50 --imgsz 640 --batch 16
    fruitnet train configs/models/yolov5.yaml scale=n train.lr0=0.005
    fruitnet train --resume                              # newest runs/train/*/weights/last.pt
    fruitnet train --resume runs/train/exp --epochs 50   # continue exp up to 50 epochs in all
    torchrun --nproc_per_node 2 -m fruitnet train default.yaml
"""

from __future__ import annotations

import argparse

DEFAULT_EXPERIMENT = "default.yaml"
#: Typed flags and the config key each sets (the value keeps its type: ``--name 001`` is "001").
FLAGS = {"data": "data", "epochs": "train.epochs", "imgsz": "train.imgsz", "batch": "train.batch",
         "device": "train.device", "workers": "train.workers", "project": "train.project",
         "name": "train.name"}  # fmt: skip


def add_arguments(p: argparse.ArgumentParser) -> None:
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
        help="continue from a last.pt or run folder (default: the newest run's last.pt); "
        "--epochs sets the new total, --device/--workers may change, nothing else may",
    )  # fmt: skip


def run(args: argparse.Namespace) -> int:
    from fruitnet.engine.trainer import train
    from fruitnet.engine.trainer_state import find_last_checkpoint
    from fruitnet.errors import ConfigError

    config, overrides = args.config, list(args.overrides)
    if config is not None and not config.strip():
        raise ConfigError("the config name is empty; name an experiment or model YAML, or omit it")
    if config and "=" in config:  # only overrides were given
        overrides.insert(0, config)
        config = None
    flags = [(key, getattr(args, flag)) for flag, key in FLAGS.items()
             if getattr(args, flag) is not None]  # fmt: skip
    if args.resume is not None:
        if config:
            raise ConfigError(
                f"--resume continues a run's saved config; drop {config!r} (or start a new run "
                "without --resume)"
            )
        project = args.project or "runs/train"
        target = args.resume or (f"{project}/{args.name}" if args.name else None)
        located = ("train.project", "train.name")  # they find the run; they change nothing
        changes = overrides + [(key, value) for key, value in flags if key not in located]
        result = train(resume=find_last_checkpoint(target, project), overrides=changes)
    else:
        result = train(config or DEFAULT_EXPERIMENT, overrides + flags)
    if result.run_dir is not None:
        m = result.metrics
        print(
            f"done: {result.epochs_run} epochs in {result.train_seconds / 60:.1f} min "
            f"({result.images_per_second:.1f} train images/s); best mAP50 "
            f"{m.get('map50', 0):.4f} mAP50-95 {m.get('map50_95', 0):.4f}; "
            f"results in {result.run_dir}"
        )
    return 0
