"""Frames per second of the orchard simulator (``fruitnet.active.sim.OrchardSim``).

For a few procedural scenes, renders ``--frames`` start views per scene (random targets) in four
settings, alternated frame by frame so that they share the machine's load:

- RGB + depth + visible masks (``amodal=False``) at 320² and 160²,
- the same plus the full-image amodal masks (``amodal=True``),

and reports frames/s from the median wall time per frame (and from the process CPU time, which
is what counts on a shared machine), the scene build time (textures generated beforehand: they
are made once per process), and with ``--robot`` the time of one Panda IK reachability query.

``--views N`` also measures what makes next-best-view learnable, over N scenes (seeds 1000..):
the share of start views (one random target per scene, ``start_pose``) whose target is more
than 40 % occluded, and for those the gain in visible fraction of the best view of the
5 × 5 × 3 grid (30 mm apart in the start pose's camera frame) over the start view.

Usage:
    python benchmarks/sim_speed.py [--scenes 4] [--frames 25] [--sizes 320 160] [--robot]
        [--views 100] [--views-size 160] [--md report.md]
"""

from __future__ import annotations

import argparse
import platform
import time

import common

common.one_core_environment()

import numpy as np  # noqa: E402

from fruitnet.active.sim import OrchardSim, SimConfig  # noqa: E402
from fruitnet.active.sim.scene import warm_textures  # noqa: E402

GRID = np.array(
    [(x, y, z) for x in (-60, -30, 0, 30, 60) for y in (-60, -30, 0, 30, 60) for z in (-30, 0, 30)],
    np.float64,
)


def time_renders(sim: OrchardSim, poses, settings) -> dict:
    """Per setting: wall and CPU seconds of each render, the settings alternated per pose."""
    out = {s: ([], []) for s in settings}
    for pose in poses:
        for size, amodal in settings:
            w0, c0 = time.perf_counter(), time.process_time()
            sim.render(pose, size=size, amodal=amodal)
            out[(size, amodal)][0].append(time.perf_counter() - w0)
            out[(size, amodal)][1].append(time.process_time() - c0)
    return out


def view_statistics(n_scenes: int, size: int) -> list[str]:
    """Start-view occlusion and best-grid-view gain over ``n_scenes`` scenes (report lines)."""
    occlusion, start_vf, best_vf = [], [], []
    with OrchardSim(SimConfig(image_size=size)) as sim:
        for seed in range(1000, 1000 + n_scenes):
            sim.reset(seed)
            rng = np.random.default_rng(seed)
            target = int(rng.integers(sim.num_fruits))
            start = sim.start_pose(target, rng)
            first = sim.render(start, targets=[target], amodal=False)
            occlusion.append(first.occlusion[0])
            start_vf.append(first.visible_fraction[0])
            best_vf.append(
                max(
                    sim.render(
                        sim.offset_pose(start, o), targets=[target], amodal=False
                    ).visible_fraction[0]
                    for o in GRID
                )
            )
    occ, start_vf, best_vf = np.array(occlusion), np.array(start_vf), np.array(best_vf)
    hard = occ > 0.4
    gain = best_vf - start_vf
    edges = [0, 0.05, 0.2, 0.4, 0.6, 0.8, 0.95, 1.0]
    hist = np.histogram(occ, bins=edges[:-1] + [1.0 + 1e-9])[0]
    bins = ", ".join(f"{a:.2f}-{b:.2f}: {c}" for a, b, c in zip(edges[:-1], edges[1:], hist))
    lines = [
        "",
        f"## Start views ({n_scenes} scenes, one random target each, {size}²)",
        "",
        f"- target occlusion > 0.4: {hard.mean():.1%} of start views (mean occlusion "
        f"{occ.mean():.3f}; histogram {bins})",
        f"- visible fraction: start {start_vf.mean():.3f}, best of the 75 grid views "
        f"{best_vf.mean():.3f} (mean gain {gain.mean():.3f})",
    ]
    if hard.any():
        lines.append(
            f"- occluded starts: mean gain {gain[hard].mean():.3f}; gain > 0.2 for "
            f"{(gain[hard] > 0.2).mean():.1%}; best view visible fraction >= 0.6 for "
            f"{(best_vf[hard] >= 0.6).mean():.1%}"
        )
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=4, help="procedural scenes (seeds 0..)")
    parser.add_argument("--frames", type=int, default=25, help="start views per scene")
    parser.add_argument("--sizes", type=int, nargs="+", default=[320, 160])
    parser.add_argument("--robot", action="store_true", help="also time Panda IK queries")
    parser.add_argument("--views", type=int, default=0, help="scenes for the view statistics")
    parser.add_argument("--views-size", type=int, default=160, help="render size for them")
    parser.add_argument("--md", default=None, help="also write the report to this file")
    args = parser.parse_args(argv)

    settings = [(size, amodal) for size in args.sizes for amodal in (False, True)]
    times = {s: ([], []) for s in settings}
    builds, ik = [], []
    t0 = time.perf_counter()
    warm_textures()
    texture_s = time.perf_counter() - t0
    with OrchardSim(SimConfig(robot=args.robot)) as sim:
        for seed in range(args.scenes):
            t0 = time.perf_counter()
            sim.reset(seed)
            builds.append(time.perf_counter() - t0)
            rng = np.random.default_rng(seed)
            targets = rng.integers(0, sim.num_fruits, args.frames)
            poses = [sim.start_pose(int(t), rng) for t in targets]
            sim.render(poses[0])  # warm-up: first-touch allocations
            for key, (wall, cpu) in time_renders(sim, poses, settings).items():
                times[key][0].extend(wall)
                times[key][1].extend(cpu)
            if args.robot:
                for pose in poses:
                    moved = sim.offset_pose(pose, rng.uniform(-60, 60, 3) * [1, 1, 0.5])
                    t0 = time.perf_counter()
                    sim.reachable(moved)
                    ik.append(time.perf_counter() - t0)

    lines = [
        f"# OrchardSim speed ({platform.processor() or platform.machine()}, "
        f"{args.scenes} scenes x {args.frames} frames, TinyRenderer)",
        "",
        "| size | outputs | frames/s (wall, median) | ms/frame (wall, median) | "
        "frames/s (CPU time) |",
        "|---:|---|---:|---:|---:|",
    ]
    for size, amodal in settings:
        wall, cpu = (np.asarray(v) for v in times[(size, amodal)])
        what = "rgb + depth + visible + amodal" if amodal else "rgb + depth + visible"
        med = float(np.median(wall))
        lines.append(
            f"| {size}² | {what} | {1 / med:.1f} | {med * 1000:.1f} | {len(cpu) / cpu.sum():.1f} |"
        )
    lines += [
        "",
        f"scene build (reset): {np.median(builds) * 1000:.0f} ms median; textures (once per "
        f"process): {texture_s:.2f} s",
    ]
    if ik:
        lines.append(f"Panda IK reachability: {np.median(ik) * 1000:.1f} ms median per query")
    if args.views:
        lines += view_statistics(args.views, args.views_size)
    return common.publish("\n".join(lines), args.md)


if __name__ == "__main__":
    raise SystemExit(main())
