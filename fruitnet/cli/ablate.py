"""Run an ablation: model variants from declarative patches, trained, validated and benchmarked.

Writes ``OUT/results.md`` and ``OUT/results.csv`` (the papers' table layout) as each trial
finishes; finished trials (``OUT/trials/<variant>/seed<k>.json``) are skipped on re-run.
Exit codes: 0 done, 1 a trial failed, 2 bad input.

Examples:
    fruitnet ablate faster_se.yaml --no-train                 # complexity columns only
    fruitnet ablate configs/ablations/faster_se.yaml --seeds 1,2,3
    fruitnet ablate ecc.yaml --set train.epochs=3 --out runs/ablations/ecc-short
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
    p.add_argument("--seeds", help="comma-separated seeds (default: the YAML's)")
    p.add_argument("--jobs", type=int, default=1, help="trials run in parallel")
    p.add_argument("--no-train", action="store_true", help="complexity columns only")
    p.add_argument("--dry-run", action="store_true", help="print one command per trial")
    p.add_argument("--trial", help="run only this variant (name)")
    p.add_argument(
        "--rebench", action="store_true",
        help="re-measure the FPS of all finished trials side by side in this run",
    )  # fmt: skip
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE",
        help="override a YAML value, e.g. train.epochs=3 (repeatable)",
    )  # fmt: skip


def run(args: argparse.Namespace) -> int:
    from fruitnet.ablation.runner import dry_run_commands, run_ablation
    from fruitnet.ablation.spec import load_ablation

    try:
        seeds = [int(s) for s in args.seeds.split(",") if s.strip()] if args.seeds else None
    except ValueError:
        raise ValueError(f"--seeds must be comma-separated integers, got {args.seeds!r}") from None
    if args.jobs < 1:
        raise ValueError("--jobs must be >= 1")
    spec = load_ablation(args.config, args.set)
    out = Path(args.out) if args.out else Path("runs") / "ablations" / spec["name"]
    if args.dry_run:
        for line in dry_run_commands(spec, out, seeds or spec["seeds"], args.set):
            print(line)
        return 0
    results = run_ablation(
        args.config, out, seeds=seeds, train=not args.no_train, jobs=args.jobs,
        only=args.trial, overrides=args.set, rebench=args.rebench,
        log=lambda m: print(m, file=sys.stderr, flush=True),
    )  # fmt: skip
    print((out / "results.md").read_text(), end="")
    return 1 if any(r.get("status") == "failed" for r in results) else 0
