"""fruitnet's segmentation main job against Ultralytics 8.4.190 yolov8n-seg: same data and schedule.

Both train on the embedded synthetic segmentation set (``orchard-apple-seg-v1``: 400 train /
100 val at 320²) for the same epochs, batch, image size, mosaic schedule and seed, one after the
other on this machine; then both models predict the same validation images at ``conf=0.001``
(masks at the original resolution) and one evaluator scores both: fruitnet's COCO evaluator,
equal to pycocotools (``iou_type="segm"`` and ``"bbox"``), against the generator's COCO json.
Ultralytics' own validation numbers (its mask mAP is computed at ¼ resolution) are printed too.

Usage::

    python benchmarks/seg_vs_ultralytics.py [--epochs 20] [--out runs/seg_vs_ul] [--json F]
    python benchmarks/seg_vs_ultralytics.py --fruitnet-weights runs/train/seg/weights/best.pt

Ultralytics is only the yardstick here; fruitnet never imports it.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import common
import numpy as np

import fruitnet
from fruitnet.data.synthetic import ensure_default_dataset
from fruitnet.ops.masks import masks_to_rle


def _train_fruitnet(args: argparse.Namespace, data: Path) -> tuple[Path, float]:
    t0 = time.time()
    result = fruitnet.train(
        "configs/experiments/seg.yaml",
        [
            ("data", str(data)),
            ("train.epochs", args.epochs),
            ("train.batch", args.batch),
            ("train.imgsz", args.imgsz),
            ("train.project", str(args.out)),
            ("train.name", "fruitnet"),
            ("train.exist_ok", True),
        ],
    )
    return result.best or result.last, time.time() - t0


def _train_ultralytics(args: argparse.Namespace, data: Path) -> tuple[Path, float, dict]:
    from ultralytics import YOLO

    t0 = time.time()
    model = YOLO("yolov8n-seg.yaml")
    model.train(
        data=str(data), epochs=args.epochs, imgsz=args.imgsz, batch=args.batch, device="cpu",
        workers=args.workers, close_mosaic=args.close_mosaic, seed=0, plots=False, amp=False,
        project=str(Path(args.out).resolve()), name="ultralytics", exist_ok=True, verbose=False,
    )  # fmt: skip
    seconds = time.time() - t0
    run = Path(args.out).resolve() / "ultralytics" / "weights"
    metrics = getattr(model.trainer, "metrics", {}) or {}
    return run / "best.pt", seconds, {k: float(v) for k, v in metrics.items()}


def _dt_fruitnet(weights: Path, images: list[Path], gt_ids: dict[str, int], imgsz: int) -> list:
    predictor = fruitnet.load(weights, conf=0.001, iou=0.7, max_det=300, imgsz=imgsz)
    out = []
    for path in images:
        det = predictor.predict(str(path))
        out += _records(gt_ids[path.name], det.boxes, det.scores, det.classes, det.masks)
    return out


def _dt_ultralytics(weights: Path, images: list[Path], gt_ids: dict[str, int], imgsz: int) -> list:
    from ultralytics import YOLO

    model = YOLO(str(weights))
    out = []
    for path in images:
        r = model.predict(str(path), conf=0.001, iou=0.7, max_det=300, imgsz=imgsz,
                          retina_masks=True, verbose=False)[0]  # fmt: skip
        masks = None if r.masks is None else r.masks.data.cpu().numpy() > 0.5
        out += _records(gt_ids[path.name], r.boxes.xyxy.cpu().numpy(), r.boxes.conf.cpu().numpy(),
                        r.boxes.cls.cpu().numpy().astype(int), masks)  # fmt: skip
    return out


def _records(image_id: int, boxes, scores, classes, masks) -> list[dict]:
    rles = masks_to_rle(masks) if masks is not None and len(masks) else [None] * len(boxes)
    return [
        {
            "image_id": image_id,
            "category_id": int(c) + 1,
            "bbox": [float(b[0]), float(b[1]), float(b[2] - b[0]), float(b[3] - b[1])],
            "score": float(s),
            **({"segmentation": rle} if rle is not None else {}),
        }
        for b, s, c, rle in zip(boxes, scores, classes, rles)
    ]


def _score(gt: dict, dt: list) -> dict[str, float]:
    box = fruitnet.evaluate_coco(gt, dt, iou_type="bbox")
    seg = fruitnet.evaluate_coco(gt, [d for d in dt if "segmentation" in d], iou_type="segm")
    return {
        "mAP50": box["map50"], "mAP50-95": box["map50_95"],
        "mask mAP50": seg["map50"], "mask mAP50-95": seg["map50_95"],
    }  # fmt: skip


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--epochs", type=int, default=20)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--imgsz", type=int, default=320)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--close-mosaic", type=int, default=5, help="as configs/experiments/default")
    p.add_argument("--out", type=Path, default=Path("runs/seg_vs_ul"))
    p.add_argument("--fruitnet-weights", type=Path, help="skip fruitnet's training: use these")
    p.add_argument("--ultralytics-weights", type=Path, help="skip Ultralytics' training")
    p.add_argument("--md", type=Path)
    p.add_argument("--json", type=Path)
    args = p.parse_args()
    data = ensure_default_dataset(kind="apple", task="segment")
    gt = json.loads((data.parent / "annotations" / "instances_val.json").read_text())
    gt_ids = {Path(im["file_name"]).name: im["id"] for im in gt["images"]}
    images = sorted((data.parent / "images" / "val").glob("*.jpg"))
    rows = {}
    if args.fruitnet_weights:
        fw, fs = args.fruitnet_weights, float("nan")
    else:
        fw, fs = _train_fruitnet(args, data)
    rows["fruitnet yolov8n-seg"] = {**_score(gt, _dt_fruitnet(fw, images, gt_ids, args.imgsz)),
                                    "train s": fs}  # fmt: skip
    ul_own = {}
    if args.ultralytics_weights:
        uw, us = args.ultralytics_weights, float("nan")
    else:
        uw, us, ul_own = _train_ultralytics(args, data)
    rows["Ultralytics 8.4.190 yolov8n-seg"] = {
        **_score(gt, _dt_ultralytics(uw, images, gt_ids, args.imgsz)), "train s": us,
    }  # fmt: skip
    cols = ["mAP50", "mAP50-95", "mask mAP50", "mask mAP50-95", "train s"]
    lines = [
        f"Segmentation, {args.epochs} epochs at {args.imgsz}², batch {args.batch}, "
        f"{len(images)} val images (COCO box and segm mAP, pycocotools-exact, original size)",
        "",
        "| model | " + " | ".join(cols) + " |",
        "|---|" + "---|" * len(cols),
    ]
    for name, r in rows.items():
        vals = [f"{r[c]:.4f}" if c != "train s" else f"{r[c]:.0f}" for c in cols]
        lines.append(f"| {name} | " + " | ".join(vals) + " |")
    if ul_own:
        own = {k: round(v, 4) for k, v in ul_own.items() if "mAP" in k}
        lines += ["", f"Ultralytics' own validation (¼-resolution masks): {own}"]
    if args.json:
        args.json.write_text(json.dumps({"rows": rows, "ultralytics_own": ul_own}, indent=2,
                                        default=lambda v: None if np.isnan(v) else v))  # fmt: skip
    return common.publish("\n".join(lines), args.md)


if __name__ == "__main__":
    raise SystemExit(main())
