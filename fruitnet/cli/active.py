"""Active perception in the orchard simulator: grid data, direction model, closed loop.

Actions:
    collect   the seed's next-best-view dataset (start images + 9-D direction labels)
    train     the direction model on a collected dataset (weights in P/NAME/weights/best.pt)
    eval      closed loop: every policy on the same episodes, metrics as a table and JSON
    frames    simulator frames as a YOLO segmentation dataset, to train the detector in the loop

The same seed gives the same data and episodes; collection, frames and evaluation use separate
seed streams, so a model is never evaluated on its training scenes. Exit codes: 0 done, 1 a
training run failed, 2 bad input.

Examples:
    fruitnet active collect --out datasets/nbv --n 600 --seed 0 --workers 2
    fruitnet active train --data datasets/nbv --project runs/active --name r18
    fruitnet active eval --weights runs/active/r18/weights/best.pt --episodes 200 --seed 1 \\
        --json runs/active/closed_loop.json
    fruitnet active eval --episodes 50 --policies stay random scan greedy oracle   # no model
    fruitnet active frames --out datasets/sim-frames --n 800 --seed 0
    fruitnet active eval --weights best.pt --detector runs/train/sim/weights/best.pt --robot
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ACTIONS = ("collect", "train", "eval", "frames")


def _sim_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--imgsz", type=int, default=320, help="render size of the camera (px)")
    p.add_argument(
        "--robot",
        action="store_true",
        help="mount the camera on a Franka Panda: poses its IK cannot reach are refused",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", required=True, metavar="ACTION")

    c = sub.add_parser("collect", help="collect the grid dataset", description=(
        "Render the 5x5x3 grid around a start view of a target that triggers exploration, "
        "score every view and write the start image and its direction label."))  # fmt: skip
    c.add_argument("--out", required=True, help="dataset folder (a partial one is resumed)")
    c.add_argument("--n", type=int, required=True, help="samples")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--workers", type=int, default=2, help="processes (0/1: this process)")
    c.add_argument(
        "--score",
        choices=("visibility", "confidence", "product"),
        default="visibility",
        help="view score (confidence/product need --detector)",
    )
    c.add_argument("--detector", help="fruitnet detector weights (view confidence and trigger)")
    c.add_argument(
        "--start",
        choices=("trigger", "unsatisfied"),
        default="trigger",
        help="start views: those that trigger exploration (the seed's rule) or any view short "
        "of the stop rule (also the views the closed loop passes through)",
    )
    c.add_argument(
        "--score-size",
        type=int,
        default=128,
        help="render size of the scored views for the visibility score",
    )
    _sim_flags(c)

    t = sub.add_parser(
        "train",
        help="train the direction model",
        description="Train the direction model (weights in P/NAME/weights).",
    )
    t.add_argument("--data", required=True, nargs="+", metavar="DIR",
                   help="dataset folder(s) written by 'collect' (several: one)")  # fmt: skip
    t.add_argument("--project", default="runs/active", help="runs folder")
    t.add_argument("--name", help="run name (default: numbered)")
    t.add_argument("--model", help="direction-model YAML (path or name; default config)")
    t.add_argument("--epochs", type=int, default=15)
    t.add_argument("--batch", type=int, default=16)
    t.add_argument("--lr", type=float, default=1e-4)
    t.add_argument("--pretrained", help="local backbone weights (e.g. ImageNet ResNet-50 .pth)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--device", default="cpu")
    t.add_argument("--workers", type=int, default=2, help="data-loader workers")
    t.add_argument("--val-fraction", type=float, default=0.2)
    t.add_argument("--exist-ok", action="store_true", help="reuse an existing run folder")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")

    e = sub.add_parser(
        "eval",
        help="closed-loop evaluation of the policies",
        description="Play N episodes with every policy; print and save metrics.",
    )
    e.add_argument("--weights", help="direction-model weights (without: learned is skipped)")
    e.add_argument("--episodes", type=int, default=200)
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--json", help="write {policy: metrics} here (episodes beside it)")
    e.add_argument("--detector", help="fruitnet detector in the loop (default: ground truth)")
    e.add_argument("--policies", nargs="+", metavar="P",
                   help="policies to run (space or comma separated; default all: learned stay "
                   "random scan greedy oracle)")  # fmt: skip
    e.add_argument("--tta", action="store_true", help="the learned policy also predicts on the "
                   "mirrored crop and averages (twice the model time)")  # fmt: skip
    e.add_argument("--max-moves", type=int, default=6, help="move budget per episode")
    e.add_argument("--workers", type=int, default=1, help="processes (episodes split among them)")
    e.add_argument(
        "--probe-size",
        type=int,
        default=128,
        help="render size of greedy's and the oracle's probes (ground truth)",
    )
    e.add_argument("--greedy-neighbours", type=int, choices=(6, 26), default=26)
    e.add_argument("--explore-confidence", type=float, default=0.6, help="trigger: C below")
    e.add_argument("--explore-occlusion", type=float, default=0.4, help="trigger: occlusion above")
    e.add_argument("--stop-confidence", type=float, default=0.8, help="stop: C at least")
    e.add_argument("--confidence-only", action="store_true",
                   help="stop on confidence alone (the seed's rule); default also occlusion <= "
                   "--explore-occlusion")  # fmt: skip
    e.add_argument("--workspace", type=float, nargs=3, default=(60.0, 60.0, 30.0),
                   metavar=("X", "Y", "Z"), help="half-extent (mm) of the box the camera may "
                   "explore around the start (default: the grid's, 60 60 30)")  # fmt: skip
    e.add_argument("--unbounded", action="store_true", help="no workspace box")
    e.add_argument("--device", default="cpu")
    _sim_flags(e)

    f = sub.add_parser(
        "frames",
        help="simulator frames for detector training",
        description="Write a YOLO segmentation dataset of simulator frames.",
    )
    f.add_argument("--out", required=True, help="dataset folder")
    f.add_argument("--n", type=int, required=True, help="frames")
    f.add_argument("--seed", type=int, default=0)
    f.add_argument("--val-fraction", type=float, default=0.2)
    f.add_argument("--workers", type=int, default=2)
    f.add_argument("--min-pixels", type=int, default=20, help="least visible pixels labelled")
    _sim_flags(f)


def _sim_config(args: argparse.Namespace):
    from fruitnet.active.sim import SimConfig

    return SimConfig(image_size=args.imgsz, robot=args.robot)


def _collect(args: argparse.Namespace) -> int:
    from fruitnet.active.collect import collect, finished_samples

    before = len(finished_samples(args.out, args.n)) if Path(args.out).is_dir() else 0
    t0 = time.perf_counter()
    path = collect(args.out, args.n, args.seed, workers=args.workers, score=args.score,
                   score_size=args.score_size, detector=args.detector, start=args.start,
                   sim_config=_sim_config(args), progress=not args.no_progress)  # fmt: skip
    dt = time.perf_counter() - t0
    new = args.n - before
    rate = f"{dt / new:.2f} s/sample" if new else "nothing new"
    resumed = f", {before} were already there" if before else ""
    print(f"wrote {new} samples to {path.parent} in {dt:.1f} s ({rate}{resumed}; {args.n} in all); "
          f"manifest: {path}")  # fmt: skip
    return 0


def _train(args: argparse.Namespace) -> int:
    from fruitnet.active.train import train_direction

    for folder in args.data:
        if not (Path(folder) / "dataset.json").is_file():
            raise ValueError(f"--data {folder}: no dataset.json; collect one with "
                             "'fruitnet active collect --out DIR --n N'")  # fmt: skip
    data = args.data[0] if len(args.data) == 1 else args.data
    run_dir = train_direction(
        data, args.model, epochs=args.epochs, batch=args.batch, lr=args.lr,
        project=args.project, name=args.name, exist_ok=args.exist_ok, seed=args.seed,
        device=args.device, workers=args.workers, pretrained=args.pretrained,
        val_fraction=args.val_fraction, progress=not args.no_progress,
    )  # fmt: skip
    print(f"weights: {Path(run_dir) / 'weights' / 'best.pt'}")
    return 0


def _policies(raw: list[str] | None) -> list[str] | None:
    if raw is None:
        return None
    return [p for item in raw for p in item.split(",") if p.strip()]


def _eval(args: argparse.Namespace) -> int:
    from fruitnet.active.env import EnvConfig
    from fruitnet.active.evaluate import evaluate, format_table
    from fruitnet.harvest.perception import PerceptionParams

    params = PerceptionParams(args.explore_confidence, args.explore_occlusion, args.stop_confidence)
    env = EnvConfig(params=params, max_moves=args.max_moves, probe_size=args.probe_size,
                    stop_needs_occlusion=not args.confidence_only,
                    workspace_mm=None if args.unbounded else tuple(args.workspace))  # fmt: skip
    if args.weights is not None and Path(args.weights).is_file():
        from fruitnet.active.direction import load_direction_checkpoint

        load_direction_checkpoint(args.weights)  # a bad file is refused before any episode runs
    t0 = time.perf_counter()
    results = evaluate(
        args.episodes, args.seed, policies=_policies(args.policies), weights=args.weights,
        detector=args.detector, sim_config=_sim_config(args), env=env, workers=args.workers,
        json_path=args.json, greedy_connectivity=args.greedy_neighbours, device=args.device,
        progress=not args.no_progress, tta=args.tta,
    )  # fmt: skip
    perception = "ground truth" if args.detector is None else f"detector {args.detector}"
    print(f"{args.episodes} episodes, seed {args.seed}, {perception}, at most {args.max_moves} "
          f"moves ({time.perf_counter() - t0:.0f} s)\n")  # fmt: skip
    print(format_table(results))
    if args.json:
        print(f"\nmetrics: {args.json}", file=sys.stderr)
    return 0


def _frames(args: argparse.Namespace) -> int:
    from fruitnet.active.frames import write_frames

    t0 = time.perf_counter()
    path = write_frames(args.out, args.n, args.seed, val_fraction=args.val_fraction,
                        workers=args.workers, sim_config=_sim_config(args),
                        min_pixels=args.min_pixels, progress=not args.no_progress)  # fmt: skip
    print(
        f"wrote {args.n} frames to {path.parent} in {time.perf_counter() - t0:.1f} s; "
        f"data config: {path} (train with: fruitnet train yolov8n-seg.yaml --data {path})"
    )
    return 0


#: Least value of the integer flags (checked before any work starts).
MINIMUM = {"n": 1, "episodes": 1, "epochs": 1, "batch": 1, "max_moves": 0, "workers": 0}


def run(args: argparse.Namespace) -> int:
    for flag, least in MINIMUM.items():
        value = getattr(args, flag, None)
        if value is not None and value < least:
            raise ValueError(f"--{flag.replace('_', '-')} must be >= {least}, got {value}")
    actions = {"collect": _collect, "train": _train, "eval": _eval, "frames": _frames}
    return actions[args.action](args)
