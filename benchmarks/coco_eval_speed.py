"""Speed of fruitnet's vectorised COCO evaluation (bbox, segm) against pycocotools and
faster-coco-eval.

Builds a synthetic benchmark in memory (default: 500 images of 640 x 640, 3 classes, ~10 GT and
100 detections per image, some crowd GT, tied scores), then times, in this process and on the same
dicts:

- pycocotools: ``COCOeval.evaluate() + accumulate() + summarize()`` (and the total with loading),
- faster-coco-eval (C++), if importable: the same three calls,
- fruitnet: ``evaluate_coco(gt_dict, dt_list, iou_type)``, everything from the dicts to the stats.

For ``segm`` the GT carry polygons (octagons inscribed in their boxes; crowd GT as compressed RLE)
and the detections compressed RLEs (``counts`` str) of jittered octagons and no ``bbox``.

Usage:
    python benchmarks/coco_eval_speed.py [--images 500] [--dets 100] [--repeats 3]
        [--iou-type bbox|segm|both]
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import io
import time

import numpy as np
from pycocotools import mask as mask_utils

from fruitnet.evaluation.coco_eval import STAT_NAMES, evaluate_coco


def _octagons(boxes: np.ndarray) -> list[list[float]]:
    """``x, y, w, h`` boxes as inscribed octagons, flat ``[x1, y1, ...]`` polygons."""
    t = np.array([0.5, 0.85, 1, 0.85, 0.5, 0.15, 0, 0.15])
    u = np.roll(t, 2)
    xs = boxes[:, :1] + t * boxes[:, 2:3]
    ys = boxes[:, 1:2] + u * boxes[:, 3:4]
    return np.stack([xs, ys], 2).reshape(len(boxes), -1).round(2).tolist()


def add_masks(gt: dict, dets: list[dict]) -> tuple[dict, list[dict]]:
    """Copies with ``segmentation`` added: GT polygons (crowd: RLE), detections RLE, no bbox."""
    gt, dets = copy.deepcopy(gt), copy.deepcopy(dets)
    for ann in gt["annotations"]:
        poly = _octagons(np.array([ann["bbox"]]))
        if ann["iscrowd"]:
            rle = mask_utils.merge(mask_utils.frPyObjects(poly, 640, 640))
            ann["segmentation"] = {"size": rle["size"], "counts": rle["counts"].decode()}
        else:
            ann["segmentation"] = poly
    polys = _octagons(np.array([d.pop("bbox") for d in dets]))
    for d, rle in zip(dets, mask_utils.frPyObjects(polys, 640, 640)):
        d["segmentation"] = {"size": rle["size"], "counts": rle["counts"].decode()}
    return gt, dets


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


def run_cocoapi(
    coco_cls, eval_cls, gt: dict, dets: list[dict], iou_type: str = "bbox"
) -> tuple[np.ndarray, float, float]:
    """Stats, seconds for evaluate+accumulate+summarize, and seconds including loading."""
    gt, dets = copy.deepcopy(gt), copy.deepcopy(dets)
    with contextlib.redirect_stdout(io.StringIO()):
        t0 = time.perf_counter()
        coco_gt = coco_cls()
        coco_gt.dataset = gt
        coco_gt.createIndex()
        coco_dt = coco_gt.loadRes(dets)
        evaluator = eval_cls(coco_gt, coco_dt, iou_type)
        t1 = time.perf_counter()
        evaluator.evaluate()
        evaluator.accumulate()
        evaluator.summarize()
        t2 = time.perf_counter()
    return np.asarray(evaluator.stats[:12], dtype=np.float64), t2 - t1, t2 - t0


def compare(gt: dict, dets: list[dict], iou_type: str, repeats: int) -> None:
    """Print a side-by-side timing table and the largest stat difference to pycocotools."""
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    print(f"\n## {iou_type}: {len(gt['images'])} images, {len(gt['annotations'])} GT, "
          f"{len(dets)} detections\n")  # fmt: skip
    ref, t_ref, t_ref_all = run_cocoapi(COCO, COCOeval, gt, dets, iou_type)
    rows = [("pycocotools", t_ref, t_ref_all, 0.0)]
    try:
        from faster_coco_eval import COCO as FastCOCO
        from faster_coco_eval import COCOeval_faster
    except ImportError:
        print("faster-coco-eval not importable; skipped (pip install faster-coco-eval)\n")
    else:
        runs = [run_cocoapi(FastCOCO, COCOeval_faster, gt, dets, iou_type) for _ in range(repeats)]
        rows.append((
            "faster-coco-eval", min(r[1] for r in runs), min(r[2] for r in runs),
            float(np.abs(runs[0][0] - ref).max()),
        ))  # fmt: skip
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = evaluate_coco(gt, dets, iou_type=iou_type)
        times.append(time.perf_counter() - t0)
    ours = np.array([out[k] for k in STAT_NAMES])
    rows.append(("fruitnet", min(times), min(times), float(np.abs(ours - ref).max())))
    print("| evaluator | eval s | with load s | speed-up vs pycocotools eval | max abs diff |")
    print("|---|---:|---:|---:|---:|")
    for name, t_eval, t_all, diff in rows:
        print(f"| {name} | {t_eval:.3f} | {t_all:.3f} | {t_ref / t_eval:.1f}x | {diff:.2e} |")
    print("\nstats (pycocotools / fruitnet):")
    for name, a, b in zip(STAT_NAMES, ref, ours):
        print(f"  {name:<11}{a:>9.5f}{b:>9.5f}")


def main(argv: list[str] | None = None) -> None:
    """Time each requested IoU type on the same synthetic benchmark."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=500)
    parser.add_argument("--dets", type=int, default=100, help="detections per image")
    parser.add_argument("--classes", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=3, help="fruitnet/faster runs (best kept)")
    parser.add_argument("--iou-type", default="both", choices=("bbox", "segm", "both"))
    args = parser.parse_args(argv)
    gt, dets = synthetic_coco(args.images, args.classes, dets_per_image=args.dets)
    if args.iou_type in ("bbox", "both"):
        compare(gt, dets, "bbox", args.repeats)
    if args.iou_type in ("segm", "both"):
        compare(*add_masks(gt, dets), "segm", args.repeats)


if __name__ == "__main__":
    main()
