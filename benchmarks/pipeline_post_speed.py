"""CPU time per fruit of ``HarvestPipeline.process`` on a mask model's detections, with and
without the per-fruit cache the diameter and the occlusion's reference disc share.

``shared`` is the pipeline as it is (the occlusion's fit on the mask reuses the diameter's
circle); ``separate`` hands ``occlusion_rate`` no cache, so it fits that circle again (what the
pipeline did before). The detections are computed once; the two take turns for ``--rounds``
rounds over the same frames (one thread, ``process_time``), so load drift hits both alike.

Usage::

    python benchmarks/pipeline_post_speed.py --data DIR --weights NAME=best.pt [...] [--n 40]
"""

from __future__ import annotations

# ruff: noqa: E402
import common

common.one_core_environment()  # before numpy loads

import argparse
import time
from pathlib import Path

import numpy as np
from seg_harvest_accuracy import frames

import fruitnet
import fruitnet.harvest.pipeline as pipeline_module
from fruitnet.harvest.occlusion import occlusion_rate

STEPS = ("diameter", "occlusion", "pose")


def _no_cache(*args, cache=None, **kwargs):
    return occlusion_rate(*args[:6], **kwargs)


def measure(weights: str, data: Path, n: int, rounds: int) -> dict:
    pred = fruitnet.load(weights, device="cpu", conf=0.25)
    dets = [(img, pred.predict(img, bgr=False)) for _, img, _, _, _ in frames(data, "val", n)]
    pipe = pipeline_module.HarvestPipeline(pred, steps=STEPS)
    fruits = sum(len(d.boxes) for _, d in dets)
    ms = {"shared": [], "separate": []}
    try:
        for _ in range(rounds):
            for mode, fn in (("shared", occlusion_rate), ("separate", _no_cache)):
                pipeline_module.occlusion_rate = fn
                c0 = time.process_time()
                for img, d in dets:
                    pipe.process(img, d)
                ms[mode].append(1e3 * (time.process_time() - c0) / max(fruits, 1))
    finally:
        pipeline_module.occlusion_rate = occlusion_rate
    return {"fruits": fruits, **{k: float(np.min(v)) for k, v in ms.items()}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="synthetic segmentation dataset")
    ap.add_argument("--weights", nargs="+", required=True, help="[NAME=]checkpoint")
    ap.add_argument("--n", type=int, default=40, help="validation images")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--md", type=Path)
    args = ap.parse_args(argv)
    common.single_core()
    lines = ["| model | fruits | shared cache, ms/fruit | separate, ms/fruit | saved |",
             "|---|---|---|---|---|"]  # fmt: skip
    for spec in args.weights:
        name, _, path = spec.rpartition("=")
        r = measure(path, args.data, args.n, args.rounds)
        saved = 1 - r["shared"] / r["separate"]
        lines.append(f"| {name or path} | {r['fruits']} | {r['shared']:.2f} | "
                     f"{r['separate']:.2f} | {saved:.0%} |")  # fmt: skip
    return common.publish("\n".join(lines), args.md)


if __name__ == "__main__":
    raise SystemExit(main())
