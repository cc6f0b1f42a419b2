"""Run an ablation: model variants from declarative patches, trained, validated and benchmarked.

Writes ``OUT/results.md`` and ``OUT/results.csv`` (the papers' table layout) as each trial
finishes; finished trials (``OUT/trials/<variant>/seed<k>.json``) are skipped on re-run.
Exit codes: 0 done, 1 a trial failed, 2 bad input.

Examples:
    python tools/ablate.py configs/ablations/faster_se.yaml --no-train      # complexity only
    python tools/ablate.py configs/ablations/faster_se.yaml --seeds 1,2,3
    python tools/ablate.py ecc.yaml --set train.epochs=3 --out runs/ablations/ecc-short
    python tools/ablate.py ecc.yaml --dry-run      # one shell line per trial, for a scheduler
    python tools/ablate.py faster_se.yaml --rebench  # FPS of all finished trials, side by side
"""

from __future__ import annotations

import argparse
import sys


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("config", help="ablation YAML (configs/ablations/NAME.yaml)")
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
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    from pathlib import Path

    from fruitnet.config import ConfigError
    from fruitnet.engine.ablation import dry_run_commands, load_ablation, run_ablation
    from fruitnet.engine.ablation_patch import PatchError

    try:
        seeds = [int(s) for s in args.seeds.split(",") if s.strip()] if args.seeds else None
    except ValueError:
        print(
            f"error: --seeds must be comma-separated integers, got {args.seeds!r}", file=sys.stderr
        )
        return 2
    if args.jobs < 1:
        print("error: --jobs must be >= 1", file=sys.stderr)
        return 2
    try:
        if args.dry_run:
            spec = load_ablation(args.config, args.set)
            out = Path(args.out or Path("runs") / "ablations" / spec["name"])
            for line in dry_run_commands(spec, out, seeds or spec["seeds"], args.set):
                print(line)
            return 0
        results = run_ablation(
            args.config, args.out, seeds=seeds, train=not args.no_train, jobs=args.jobs,
            only=args.trial, overrides=args.set, rebench=args.rebench,
            log=lambda m: print(m, file=sys.stderr, flush=True),
        )  # fmt: skip
    except (ConfigError, PatchError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    failed = [r for r in results if r.get("status") == "failed"]
    out = Path(args.out) if args.out else None
    table = out or Path("runs") / "ablations" / load_ablation(args.config, args.set)["name"]
    print((table / "results.md").read_text(), end="")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
