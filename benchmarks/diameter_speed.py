"""Time per fruit of the diameter methods on one core (fruits about 100 px across).

Fruits of 80-120 px diameter from :func:`fruitnet.data.synthetic.render_scene`, GT amodal boxes.
``ours`` is the whole :func:`~fruitnet.harvest.diameter.estimate_diameter`; ``mec`` and
``ellipse`` are our edge extraction plus OpenCV's ``minEnclosingCircle`` / ``fitEllipse`` on the
same points (their accuracy is in ``benchmarks/harvest_accuracy.py``). CPU time of this one
thread is reported beside wall time, which includes waiting when other processes share the cores.

Usage::

    python benchmarks/diameter_speed.py [--scenes 40] [--repeats 5] [--imgsz 640]
"""

# ruff: noqa: E402
import common

common.one_core_environment()  # before numpy loads

import argparse
import json
import time

import cv2
import numpy as np

from fruitnet.data.synthetic import render_scene
from fruitnet.harvest.diameter import estimate_diameter, roi_window
from fruitnet.harvest.edges import extract_edges


def roi_of(image: np.ndarray, box, margin: float = 0.1) -> np.ndarray:
    """The ROI ``estimate_diameter`` measures in (:func:`fruitnet.harvest.diameter.roi_window`)."""
    x1, y1, x2, y2 = roi_window(box, image.shape, margin)
    return np.ascontiguousarray(image[y1:y2, x1:x2])


def best_time(fn, repeats: int) -> tuple[float, float]:
    """Best of ``repeats`` runs as ``(cpu_seconds, wall_seconds)``.

    CPU time (``process_time``, one thread) is the single-core cost even when other processes
    share the machine; wall time is reported beside it. Best-of is the timeit convention.
    """
    cpu, wall = [], []
    for _ in range(repeats):
        c0, w0 = time.process_time(), time.perf_counter()
        fn()
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
    return min(cpu), min(wall)


def time_methods(image: np.ndarray, box, repeats: int) -> dict:
    """``(cpu, wall)`` seconds per fruit: ours (whole estimate_diameter) vs. edges + OpenCV fits."""
    roi = roi_of(image, box)
    pts = extract_edges(roi).points.astype(np.float32)
    if len(pts) < 5:
        return {}
    edges = np.array(best_time(lambda: extract_edges(roi), repeats))
    return {
        "ours": np.array(best_time(lambda: estimate_diameter(image, box), repeats)),
        "edges_only": edges,
        "mec": edges + best_time(lambda: cv2.minEnclosingCircle(pts), repeats),
        "ellipse": edges + best_time(lambda: cv2.fitEllipse(pts), repeats),
    }


def bench_speed(args) -> dict:
    """Time per fruit of 80-120 px (about 100 px across) on one core."""
    rows = []
    for kind in ("apple", "tomato"):
        for i in range(args.scenes):
            image, _, gt = render_scene(args.seed + i, args.imgsz, kind)
            for o in gt["objects"]:
                if o["kind"] == "fruit" and o["labeled"] and 80 <= o["diameter_px"] <= 120:
                    t = time_methods(image, o["amodal_box"], args.repeats)
                    if t:
                        rows.append(t)
    out = {"n_fruits": len(rows), "clock": f"best of {args.repeats} per fruit, median of fruits"}
    for m in ("ours", "edges_only", "mec", "ellipse"):
        arr = np.array([r[m] for r in rows]) * 1e3
        out[m] = {
            "cpu_ms": float(np.median(arr[:, 0])),
            "wall_ms": float(np.median(arr[:, 1])),
            "cpu_ms_p90": float(np.percentile(arr[:, 0], 90)),
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=40, help="scenes per kind")
    ap.add_argument("--imgsz", type=int, default=640)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=5, help="timing repeats per fruit (best of)")
    ap.add_argument("--out", help="write the results as json")
    args = ap.parse_args()
    common.single_core()
    results = {"speed": bench_speed(args)}
    print(json.dumps(results, indent=1))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(results, f, indent=1)


if __name__ == "__main__":
    main()
