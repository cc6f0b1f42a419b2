"""Direction-model configs side by side: each trained on one dataset with the same schedule.

Every config of ``--configs`` is trained by :func:`fruitnet.active.train.train_direction` on
``--data`` (a folder written by ``tools/active.py collect``) with the same epochs, batch, learning
rate, seed and split; the table gives each one's best-epoch validation numbers (MSE in grid
units beside the mean-label baseline, RMSE in mm, first-step cosine, best-view hit rate), its
speed per frame (batch 1, torch and ONNX Runtime, as ``benchmarks/direction_speed.py`` times it)
and its parameters. Weights files: ``--pretrained CONFIG=PATH`` (ImageNet weights for
``direction-resnet50.yaml``, a detector checkpoint for ``direction-detector.yaml``); the detector
config is skipped without one, and a frozen ResNet-50 without ImageNet weights is trained on
random features (the table says so).

Usage:
    python benchmarks/direction_compare.py --data DIR [--configs ...] [--epochs 15] [--batch 16]
        [--lr 1e-4] [--seed 0] [--project runs/active-compare] [--runs 30]
        [--pretrained direction-resnet50.yaml=resnet50-0676ba61.pth] [--override imgsz=128]
        [--md table.md]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from common import publish

CONFIGS = ("direction-resnet18.yaml", "direction-mobilenet.yaml", "direction-resnet50.yaml",
           "direction-detector.yaml")  # fmt: skip


def speed(run_dir: Path, runs: int, threads: int, tmp: Path) -> tuple[float, float]:
    """Median torch and ONNX Runtime ms per frame of a run's best.pt (batch 1)."""
    import functools

    import numpy as np
    import onnxruntime as ort
    import torch

    from fruitnet.active.direction import direction_model_from_checkpoint
    from fruitnet.active.direction_export import export_direction
    from fruitnet.benchmark.timing import time_side_by_side
    from fruitnet.inference.onnx_runtime import session_options

    best = run_dir / "weights" / "best.pt"
    model = direction_model_from_checkpoint(best)
    path = export_direction(best, tmp / f"{run_dir.name}.onnx")
    session = ort.InferenceSession(str(path), sess_options=session_options(threads, False),
                                   providers=["CPUExecutionProvider"])  # fmt: skip
    x = torch.rand(1, 3, model.imgsz, model.imgsz)

    def run_torch():
        with torch.inference_mode():
            return model(x)

    fns = {"torch": run_torch,
           "ort": functools.partial(session.run, None, {"images": x.numpy()})}  # fmt: skip
    times = time_side_by_side(fns, runs, 5)
    return float(np.median(times["torch"])), float(np.median(times["ort"]))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--data", required=True, help="dataset folder (tools/active.py collect)")
    p.add_argument("--configs", nargs="+", default=list(CONFIGS))
    p.add_argument("--epochs", type=int, default=15)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--lr", type=float, default=1e-4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--project", default="runs/active-compare")
    p.add_argument("--runs", type=int, default=30, help="timed runs per model")
    p.add_argument("--threads", type=int, default=0, help="inference threads (0: all cores)")
    p.add_argument("--pretrained", action="append", default=[], metavar="CONFIG=PATH")
    p.add_argument("--override", action="append", default=[], metavar="KEY=VALUE",
                   help="config override for every model (imgsz=128)")  # fmt: skip
    p.add_argument("--md", type=Path, help="also write the table to this file")
    args = p.parse_args()
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch: a shared CPU
    import torch

    from fruitnet.active.direction import load_direction_checkpoint
    from fruitnet.active.train import train_direction
    from fruitnet.device import available_cores

    weights = dict(item.split("=", 1) for item in args.pretrained)
    threads = args.threads or available_cores()
    rows, notes = [], []
    with tempfile.TemporaryDirectory(prefix="direction-compare-") as tmp:
        for name in args.configs:
            stem = Path(name).stem
            if "detector" in stem and name not in weights:
                notes.append(f"{name}: skipped (no --pretrained {name}=DETECTOR.pt)")
                continue
            if "resnet50" in stem and name not in weights:
                notes.append(f"{name}: no ImageNet weights given: its frozen features are random")
            t0 = time.time()
            run = train_direction(args.data, name, epochs=args.epochs, batch=args.batch,
                                  lr=args.lr, seed=args.seed, workers=args.workers,
                                  project=args.project, name=stem, pretrained=weights.get(name),
                                  overrides=args.override, progress=False)  # fmt: skip
            seconds = time.time() - t0
            ckpt = load_direction_checkpoint(run / "weights" / "best.pt")
            state = ckpt["state_dict"]
            params = sum(t.numel() for k, t in state.items() if t.is_floating_point()
                         and "running_" not in k)  # fmt: skip
            torch.set_num_threads(threads)
            ms_torch, ms_ort = speed(run, args.runs, threads, Path(tmp))
            m = ckpt["metrics"]
            rows.append(f"| {name} | {m['mse']:.4f} | {m['baseline_mse']:.4f} | "
                        f"{m['rmse_mm']:.1f} | {m['cos1']:.3f} | {m['hit']:.3f} | "
                        f"{ckpt['epoch'] + 1} | {ms_torch:.1f} | {ms_ort:.1f} | "
                        f"{params / 1e6:.2f} M | {seconds / 60:.1f} |")  # fmt: skip
    header = [
        f"Direction models on {args.data}: {args.epochs} epochs, batch {args.batch}, Adam lr "
        f"{args.lr:g}, seed {args.seed}; speed batch 1, {threads} threads, median of {args.runs}",
        "",
        "| config | val MSE | mean-label MSE | RMSE mm | cos first step | best-view hit | "
        "best epoch | torch ms | ORT ms | params | train min |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    return publish("\n".join([*header, *rows, *([""] + notes if notes else [])]), args.md)


if __name__ == "__main__":
    raise SystemExit(main())
