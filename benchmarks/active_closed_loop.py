"""Closed-loop active perception: every policy on the same ≥ 200 episodes (issue 14, point 4).

Each episode is a new procedural orchard scene, a target whose start view triggers exploration
(confidence < 0.6 or occlusion > 0.4) and a start pose 250-350 mm away; every policy (learned,
stay, random, scan, greedy, oracle) plays it within the same move budget, and the table reports
success rate (confidence ≥ 0.8 and occlusion ≤ 0.4 within the budget) with its 95 % Wilson
interval, mean moves, path length, visibility gain, final occlusion, renders per episode and
episodes per second of one process. The ratios the issue asks (learned ≥ 1.5 × random, ≥ 80 % of
the oracle) are printed under the table when the learned policy runs.

Usage::

    python benchmarks/active_closed_loop.py --weights runs/active/r18/weights/best.pt \\
        [--episodes 200] [--seed 1] [--workers 2] [--detector DET.pt] [--md closed_loop.md] \\
        [--tta] [--policies learned oracle]
    python benchmarks/active_closed_loop.py --episodes 50      # baselines only (no model)
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import common

from fruitnet.active.env import EnvConfig
from fruitnet.active.evaluate import evaluate, format_table
from fruitnet.active.sim import SimConfig
from fruitnet.harvest.perception import PerceptionParams


def ratios(results: dict) -> list[str]:
    """The issue's targets as lines: learned vs random and vs the oracle."""
    if "learned" not in results:
        return []
    learned = results["learned"]["success_rate"]
    lines = []
    for name, need in (("random", 1.5), ("oracle", 0.8)):
        if name in results:
            other = results[name]["success_rate"]
            ratio = learned / other if other else float("inf")
            verdict = "met" if ratio >= need else "NOT met"
            lines.append(f"learned / {name} success = {ratio:.2f} (target >= {need}: {verdict})")
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--weights", help="direction-model weights (without: baselines only)")
    p.add_argument("--detector", help="detector in the loop (default: ground-truth perception)")
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--max-moves", type=int, default=6)
    p.add_argument("--imgsz", type=int, default=320)
    p.add_argument("--robot", action="store_true", help="camera on the Panda (IK refusals)")
    p.add_argument("--tta", action="store_true", help="learned: average with the mirrored crop")
    p.add_argument("--policies", nargs="+", help="policies to run (default all)")
    p.add_argument("--json", help="metrics JSON (default: next to --md, or none)")
    p.add_argument("--md", type=Path, help="also write the report here")
    args = p.parse_args(argv)
    if args.episodes < 200:
        print(f"note: {args.episodes} episodes; the issue's numbers need >= 200", file=sys.stderr)
    env = EnvConfig(params=PerceptionParams(), max_moves=args.max_moves)
    json_path = args.json or (args.md.with_suffix(".json") if args.md else None)
    t0 = time.perf_counter()
    results = evaluate(
        args.episodes, args.seed, weights=args.weights, detector=args.detector,
        sim_config=SimConfig(image_size=args.imgsz, robot=args.robot), env=env,
        workers=args.workers, json_path=json_path, tta=args.tta, policies=args.policies,
    )  # fmt: skip
    wall = time.perf_counter() - t0
    perception = "ground-truth perception" if args.detector is None else f"detector {args.detector}"
    text = "\n".join([
        f"# Closed loop: {args.episodes} episodes, seed {args.seed}, {perception}, "
        f"at most {args.max_moves} moves{', Panda IK' if args.robot else ''}"
        f"{', learned with flip TTA' if args.tta else ''}",
        "",
        format_table(results),
        "",
        *ratios(results),
        f"wall time {wall:.0f} s with {args.workers} worker(s); ep/s is per process",
    ])  # fmt: skip
    return common.publish(text, args.md)


if __name__ == "__main__":
    sys.exit(main())
