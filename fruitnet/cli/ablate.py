"""Run an ablation: model variants from declarative patches, trained, validated and benchmarked.

Writes ``OUT/results.md``, ``OUT/results.csv`` (one row per trial) and
``OUT/results_summary.csv`` as each trial finishes; finished trials
(``OUT/trials/<variant>/seed<k>.json``) are skipped on re-run. With several seeds the table shows
mean ± std, 95 % confidence intervals and each variant's paired t-test against the baseline.
Exit codes: 0 done, 1 a trial failed, 2 bad input.

Examples:
    fruitnet ablate faster_se.yaml --no-train                 # complexity columns only
    fruitnet ablate configs/ablations/faster_se.yaml --seeds 0,1,2 --jobs 2
    fruitnet ablate faster_se.yaml --seeds 0,1,2 --backend ray --jobs 2   # same numbers
    fruitnet ablate ecc.yaml --backend ray --address 10.0.0.5:6379 --cpus-per-trial 8
    fruitnet ablate ecc.yaml --set train.epochs=3 --fraction 0.25 --out runs/ablations/ecc-smoke
    fruitnet ablate ecc.yaml --dry-run       # one shell line per trial, for a scheduler
    fruitnet ablate faster_se.yaml --rebench # FPS of all finished trials, side by side
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="ablation YAML (a path, or a name in configs/ablations/)")
    p.add_argument("--out", help="output folder (default runs/ablations/<name>)")
    p.add_argument(
        "--seeds",
        help="comma-separated seeds, each variant runs once per seed (default: the YAML's seeds)",
    )
    p.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="trials run at a time on this machine (processes, or local Ray tasks)",
    )
    p.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="local: this process / a process pool (default); ray: Ray tasks",
    )
    p.add_argument(
        "--address",
        help="with --backend ray: a running Ray cluster (HOST:PORT or "
        "auto; default: start a local Ray instance); OUT must be on a shared disk",
    )
    p.add_argument(
        "--cpus-per-trial",
        type=int,
        metavar="C",
        help="torch threads of each trial and the CPUs its Ray task asks for "
        "(default: cores // jobs)",
    )
    p.add_argument(
        "--gpus-per-trial",
        type=float,
        default=0,
        metavar="G",
        help="GPUs each Ray task asks for (default 0)",
    )
    p.add_argument(
        "--fraction",
        type=float,
        metavar="F",
        help="train on a fixed subset of this fraction of the training images "
        "(0 < F <= 1; recorded in each trial's settings)",
    )
    p.add_argument("--no-train", action="store_true", help="complexity columns only")
    p.add_argument("--dry-run", action="store_true", help="print one command per trial")
    p.add_argument("--trial", help="run only this variant (name)")
    p.add_argument(
        "--rebench",
        action="store_true",
        help="re-measure the FPS of all finished trials side by side in this run "
        "(benchmark.repeats rounds)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a YAML value, e.g. train.epochs=3 (repeatable)",
    )


def run(args: argparse.Namespace) -> int:
    from fruitnet.ablation.runner import dry_run_commands, run_ablation
    from fruitnet.ablation.spec import load_ablation

    try:
        seeds = [int(s) for s in args.seeds.split(",") if s.strip()] if args.seeds else None
    except ValueError:
        raise ValueError(f"--seeds must be comma-separated integers, got {args.seeds!r}") from None
    for flag, value, least in (("--jobs", args.jobs, 1), ("--cpus-per-trial", args.cpus_per_trial,
                               1), ("--gpus-per-trial", args.gpus_per_trial, 0)):  # fmt: skip
        if value is not None and value < least:
            raise ValueError(f"{flag} must be >= {least}, got {value}")
    if args.address and args.backend != "ray":
        raise ValueError("--address needs --backend ray")
    overrides = [*args.set, *([f"fraction={args.fraction}"] if args.fraction is not None else [])]
    spec = load_ablation(args.config, overrides)
    out = Path(args.out) if args.out else Path("runs") / "ablations" / spec["name"]
    if args.dry_run:
        for line in dry_run_commands(spec, out, seeds or spec["seeds"], overrides,
                                     args.cpus_per_trial):  # fmt: skip
            print(line)
        return 0
    results = run_ablation(
        args.config, out, seeds=seeds, train=not args.no_train, jobs=args.jobs,
        only=args.trial, overrides=overrides, rebench=args.rebench, backend=args.backend,
        address=args.address, cpus_per_trial=args.cpus_per_trial,
        gpus_per_trial=args.gpus_per_trial, log=lambda m: print(m, file=sys.stderr, flush=True),
    )  # fmt: skip
    print((out / "results.md").read_text(), end="")
    return 1 if any(r.get("status") == "failed" for r in results) else 0
