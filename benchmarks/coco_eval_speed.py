"""Speed of fruitnet's vectorised COCO bbox evaluation against pycocotools and faster-coco-eval.

Builds a synthetic benchmark in memory (default: 500 images, 3 classes, ~10 GT and 100 detections
per image, some crowd GT, tied scores), then times, in this process and on the same dicts:

- pycocotools: ``COCOeval.evaluate() + accumulate() + summarize()`` (and the total with loading),
- faster-coco-eval (C++), if importable: the same three calls,
- fruitnet: ``evaluate_coco(gt_dict, dt_list)``, everything from the dicts to the stats.

Usage:
    python benchmarks/coco_eval_speed.py [--images 500] [--dets 100] [--repeats 3]
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import io
import time

import numpy as np

from fruitnet.evaluation.coco_eval import STAT_NAMES, evaluate_coco


def synthetic_coco(
    n_images: int = 500, n_classes: int = 3, gt_per_image: int = 10, dets_per_image: int = 100,
    seed: int = 0,
) -> tuple[dict, list[dict]]:  # fmt: skip
    """A random COCO ground truth and result list: detections jitter GT boxes or are random."""
    rng = np.random.default_rng(seed)
    images = [{"id": i + 1, "width": 640, "height": 640} for i in range(n_images)]
    cats = [{"id": c + 1, "name": f"class{c + 1}"} for c in range(n_classes)]
    anns, dets = [], []
    for img in images:
        n_gt = int(rng.poisson(gt_per_image))
        wh = rng.uniform(0.5, 1.5, (n_gt, 2)) * rng.choice([16, 48, 128], (n_gt, 1))
        xy = rng.uniform(0, 640 - wh)
        gt_box = np.concatenate([xy, wh], 1).round(1)
        gt_cls = rng.integers(1, n_classes + 1, n_gt)
        for box, c in zip(gt_box, gt_cls):
            anns.append({
                "id": len(anns) + 1, "image_id": img["id"], "category_id": int(c),
                "bbox": box.tolist(), "area": float(box[2] * box[3]),
                "iscrowd": int(rng.random() < 0.02),
            })  # fmt: skip
        n_near = min(dets_per_image, 3 * n_gt)
        src = rng.integers(0, max(n_gt, 1), n_near)
        near = gt_box[src] + rng.normal(0, 0.1, (n_near, 4)) * gt_box[src][:, [2, 3, 2, 3]]
        near_cls = np.where(rng.random(n_near) < 0.9, gt_cls[src], rng.integers(1, 4, n_near))
        n_far = dets_per_image - n_near
        far_wh = rng.uniform(8, 160, (n_far, 2))
        far = np.concatenate([rng.uniform(0, 640 - far_wh), far_wh], 1)
        boxes = np.concatenate([near, far])
        boxes[:, 2:] = np.maximum(boxes[:, 2:], 1.0)
        classes = np.concatenate([near_cls, rng.integers(1, n_classes + 1, n_far)])
        scores = rng.random(dets_per_image).round(3)  # rounding makes ties
        for box, c, s in zip(boxes.tolist(), classes.tolist(), scores.tolist()):
            dets.append({"image_id": img["id"], "category_id": c, "bbox": box, "score": s})
    return {"images": images, "annotations": anns, "categories": cats}, dets


def run_cocoapi(coco_cls, eval_cls, gt: dict, dets: list[dict]) -> tuple[np.ndarray, float, float]:
    """Stats, seconds for evaluate+accumulate+summarize, and seconds including loading."""
    gt, dets = copy.deepcopy(gt), copy.deepcopy(dets)
    with contextlib.redirect_stdout(io.StringIO()):
        t0 = time.perf_counter()
        coco_gt = coco_cls()
        coco_gt.dataset = gt
        coco_gt.createIndex()
        coco_dt = coco_gt.loadRes(dets)
        evaluator = eval_cls(coco_gt, coco_dt, "bbox")
        t1 = time.perf_counter()
        evaluator.evaluate()
        evaluator.accumulate()
        evaluator.summarize()
        t2 = time.perf_counter()
    return np.asarray(evaluator.stats[:12], dtype=np.float64), t2 - t1, t2 - t0


def main(argv: list[str] | None = None) -> None:
    """Print a side-by-side timing table and the largest stat difference to pycocotools."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=500)
    parser.add_argument("--dets", type=int, default=100, help="detections per image")
    parser.add_argument("--classes", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=3, help="fruitnet/faster runs (best kept)")
    args = parser.parse_args(argv)
    gt, dets = synthetic_coco(args.images, args.classes, dets_per_image=args.dets)
    print(f"{args.images} images, {len(gt['annotations'])} GT, {len(dets)} detections")

    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    ref, t_ref, t_ref_all = run_cocoapi(COCO, COCOeval, gt, dets)
    rows = [("pycocotools", t_ref, t_ref_all, 0.0)]
    try:
        from faster_coco_eval import COCO as FastCOCO
        from faster_coco_eval import COCOeval_faster
    except ImportError:
        print("faster-coco-eval not importable; skipped (pip install faster-coco-eval)")
    else:
        runs = [run_cocoapi(FastCOCO, COCOeval_faster, gt, dets) for _ in range(args.repeats)]
        stats = runs[0][0]
        rows.append((
            "faster-coco-eval", min(r[1] for r in runs), min(r[2] for r in runs),
            float(np.abs(stats - ref).max()),
        ))  # fmt: skip
    times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        out = evaluate_coco(gt, dets)
        times.append(time.perf_counter() - t0)
    ours = np.array([out[k] for k in STAT_NAMES])
    rows.append(("fruitnet", min(times), min(times), float(np.abs(ours - ref).max())))

    print(f"{'evaluator':<18}{'eval s':>10}{'with load s':>13}{'vs pycoco':>11}{'max |diff|':>12}")
    for name, t_eval, t_all, diff in rows:
        print(f"{name:<18}{t_eval:>10.3f}{t_all:>13.3f}{t_ref / t_eval:>10.1f}x{diff:>12.2e}")
    print("stats (pycocotools / fruitnet):")
    for name, a, b in zip(STAT_NAMES, ref, ours):
        print(f"  {name:<11}{a:>9.5f}{b:>9.5f}")


if __name__ == "__main__":
    main()
