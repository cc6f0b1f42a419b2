"""Grid-dataset collection speed, extrapolated to the issue's 600 samples (target ≤ 10 min).

Collects ``--n`` samples (75 grid views each, scored at ``--score-size``) into a temporary folder
with ``--workers`` processes and reports wall and CPU seconds per sample. CPU time (this process
and its workers, ``getrusage``) hardly grows when other programs share the cores, so it gives
what the collection takes on idle cores: each worker first pays a start-up (imports and
simulator, measured here in a separate process), then a steady cost per sample, and
``(workers × start-up + 600 × steady) / workers`` is the extrapolation. The wall extrapolation
is what it took on this machine as loaded as it was.

Usage::

    python benchmarks/active_collect_speed.py [--n 20] [--workers 2] [--score-size 128]
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import common

from fruitnet.active.collect import collect


def cpu_seconds() -> float:
    """User + system CPU seconds of this process and its finished children."""
    total = 0.0
    for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN):
        r = resource.getrusage(who)
        total += r.ru_utime + r.ru_stime
    return total


STARTUP = """
from fruitnet.active.collect import CollectSettings, _init_worker, sim_config_dict
_init_worker(CollectSettings(out=".", seed=0, sim=sim_config_dict(None)), None)
"""


def startup_cpu() -> float:
    """CPU seconds a fresh worker process spends before its first sample."""
    c0 = cpu_seconds()
    subprocess.run([sys.executable, "-c", STARTUP], check=True, capture_output=True)
    return cpu_seconds() - c0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=20)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--score-size", type=int, default=128)
    p.add_argument("--target", type=int, default=600, help="samples to extrapolate to")
    p.add_argument("--md", type=Path, help="also write the report here")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        c0, t0 = cpu_seconds(), time.perf_counter()
        collect(Path(tmp) / "nbv", args.n, 0, workers=args.workers,
                score_size=args.score_size, progress=False)  # fmt: skip
        wall, cpu = time.perf_counter() - t0, cpu_seconds() - c0
    workers = max(args.workers, 1)
    cores = min(workers, os.cpu_count() or 1)
    load = os.getloadavg()[0]
    start = startup_cpu() if args.workers > 1 else 0.0  # in-process: imports done before timing
    steady = max(cpu - workers * start, 0.0) / args.n if args.workers > 1 else cpu / args.n
    wall_min = wall / args.n * args.target / 60
    idle_min = (workers * start + steady * args.target) / cores / 60
    lines = [
        f"# Grid collection: {args.n} samples, {args.workers} worker(s), views at "
        f"{args.score_size} px (load average {load:.1f} on {os.cpu_count()} cores)",
        "",
        f"| measure | per sample | extrapolated to {args.target} |",
        "|---|---|---|",
        f"| wall (this machine, as loaded) | {wall / args.n:.2f} s | {wall_min:.1f} min |",
        f"| CPU (workers + parent) | {cpu / args.n:.2f} s | |",
        f"| CPU, steady (less {start:.1f} s start-up per worker) | {steady:.2f} s | "
        f"{idle_min:.1f} min on {cores} idle core(s) |",
    ]
    return common.publish("\n".join(lines), args.md)


if __name__ == "__main__":
    sys.exit(main())
