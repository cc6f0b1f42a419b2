"""Validate a dataset: report bad images/labels, class counts and box-size statistics.

Exits 1 when a split has no usable image, 2 on a config error (missing folder, bad YAML) or a
bad argument.

Example:
    fruitnet check data.yaml --splits train val
"""

from __future__ import annotations

import argparse
import sys


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("data", help="data YAML")
    p.add_argument("--splits", nargs="+", default=None, help="splits to check (default: all)")
    p.add_argument("--max-messages", type=int, default=50, help="problem lines shown per split")
    p.add_argument("--no-cache", action="store_true", help="ignore and do not write the cache")


def run(args: argparse.Namespace) -> int:
    from fruitnet.data import load_data_config
    from fruitnet.data.stats import split_statistics

    if args.max_messages < 0:
        raise ValueError(f"--max-messages must be >= 0, got {args.max_messages}")

    cfg = load_data_config(args.data)
    splits = args.splits or [s for s in ("train", "val", "test") if getattr(cfg, s)]
    usable = True
    for split in splits:
        text, n_ok = split_statistics(
            cfg, split, cache=not args.no_cache, max_messages=args.max_messages
        )
        print(text)
        usable &= n_ok > 0
    if not usable:
        print("error: nothing usable remains in at least one split", file=sys.stderr)
        return 1
    return 0
