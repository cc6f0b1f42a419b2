"""Text reports of evaluation results: the validator's per-class table and the COCO summary."""

from __future__ import annotations

from typing import Any

COCO_STAT_LABELS = (
    ("map50_95", "AP   IoU=0.50:0.95  area=all     maxDets=100"),
    ("map50", "AP   IoU=0.50       area=all     maxDets=100"),
    ("map75", "AP   IoU=0.75       area=all     maxDets=100"),
    ("map_small", "AP   IoU=0.50:0.95  area=small   maxDets=100"),
    ("map_medium", "AP   IoU=0.50:0.95  area=medium  maxDets=100"),
    ("map_large", "AP   IoU=0.50:0.95  area=large   maxDets=100"),
    ("ar1", "AR   IoU=0.50:0.95  area=all     maxDets=1"),
    ("ar10", "AR   IoU=0.50:0.95  area=all     maxDets=10"),
    ("ar100", "AR   IoU=0.50:0.95  area=all     maxDets=100"),
    ("ar_small", "AR   IoU=0.50:0.95  area=small   maxDets=100"),
    ("ar_medium", "AR   IoU=0.50:0.95  area=medium  maxDets=100"),
    ("ar_large", "AR   IoU=0.50:0.95  area=large   maxDets=100"),
)


def format_metrics_table(metrics: dict[str, Any]) -> str:
    """Per-class and overall P, R (Ultralytics, at max mean F1), mAP50 and mAP50-95 (COCO-style,
    with the Ultralytics-style values alongside) as a text table; for a mask model also mask
    mAP50 and mAP50-95 (COCO segm)."""
    head = f"{'class':<20}{'images':>7}{'labels':>8}{'P':>8}{'R':>8}{'mAP50':>8}{'mAP50-95':>10}"
    head += f"{'ul_mAP50':>10}{'ul_mAP50-95':>13}"
    masks = "mask_map50" in metrics
    if masks:  # a mask model: COCO segm at the original resolution
        head += f"{'mask_mAP50':>12}{'mask_mAP50-95':>15}"
    n_img = metrics.get("n_images", 0)

    def row(name: str, n_gt: int, p: float, r: float, m50: float, m: float, u50, u, src) -> str:
        cells = f"{name:<20.20}{n_img:>7}{n_gt:>8}{p:>8.3f}{r:>8.3f}{m50:>8.3f}{m:>10.3f}"
        cells += f"{u50:>10.3f}{u:>13.3f}"
        if masks:
            k50, k = max(src.get("mask_map50", 0.0), 0.0), max(src.get("mask_map50_95", 0.0), 0.0)
            cells += f"{k50:>12.3f}{k:>15.3f}"
        return cells

    per_class = metrics.get("per_class", {})
    lines = [head, row(
        "all", int(metrics.get("n_gt", 0)), metrics["ul_precision"], metrics["ul_recall"],
        metrics["map50"], metrics["map50_95"], metrics["ul_map50"], metrics["ul_map50_95"],
        metrics,
    )]  # fmt: skip
    for c in per_class.values():
        lines.append(row(
            c["name"], int(c["n_gt"]), c.get("ul_precision", 0.0), c.get("ul_recall", 0.0),
            max(c["map50"], 0.0), max(c["map50_95"], 0.0), c.get("ul_ap50", 0.0),
            c.get("ul_ap50_95", 0.0), c,
        ))  # fmt: skip
    speed = metrics.get("speed_ms")
    if speed:
        lines.append(
            f"speed: {speed[0]:.1f} ms pre-process, {speed[1]:.1f} ms inference, "
            f"{speed[2]:.1f} ms NMS per image"
        )
    return "\n".join(lines)


def format_coco_summary(metrics: dict) -> str:
    """The 12 COCO stats (pycocotools' summary lines) and a per-class AP table, as text; a first
    line names the IoU type when ``metrics["iou_type"]`` is ``"segm"``."""
    max_dets = metrics.get("max_dets", 100)
    lines = ["IoU type: segm (mask IoU)"] if metrics.get("iou_type") == "segm" else []
    lines += [
        f" {label.replace('maxDets=100', f'maxDets={max_dets}'):<46} = {metrics[key]:.3f}"
        for key, label in COCO_STAT_LABELS
    ]
    lines += ["", f"{'class':>8} {'name':<20} {'GT':>7} {'AP50-95':>8} {'AP50':>8}"]
    for cat_id, row in metrics["per_class"].items():
        lines.append(
            f"{cat_id!s:>8} {row['name']:<20.20} {row['n_gt']:>7} "
            f"{row['map50_95']:>8.3f} {row['map50']:>8.3f}"
        )
    lines.append(
        f"{metrics['n_images']} images, {metrics['n_gt']} GT, {metrics['n_dt']} detections"
    )
    return "\n".join(lines)
