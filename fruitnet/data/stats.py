"""Dataset statistics for reports: class counts, box sizes and polygon counts, next to the
validation report."""

from __future__ import annotations

import numpy as np

from fruitnet.data.config import DataConfig
from fruitnet.data.formats import LabelRecord
from fruitnet.data.scan import scan_data_split


def box_sizes_px(records: list[LabelRecord]) -> np.ndarray:
    """``[N, 2]`` box width/height in original-image pixels over all records."""
    sizes = [r.bboxes[:, 2:4] * np.array([r.shape[1], r.shape[0]], np.float32) for r in records]
    return np.concatenate(sizes).reshape(-1, 2) if sizes else np.zeros((0, 2), np.float32)


def class_counts(records: list[LabelRecord], nc: int) -> np.ndarray:
    """Instances per class id."""
    cls = np.concatenate([r.cls for r in records]) if records else np.zeros(0, np.int64)
    return np.bincount(cls, minlength=nc)[:nc]


def format_statistics(records: list[LabelRecord], names: dict[int, str]) -> str:
    """Class-count and box-size lines."""
    counts = class_counts(records, len(names))
    n_bg = sum(1 for r in records if len(r) == 0)
    lines = [
        f"  images with labels: {len(records) - n_bg}, background images: {n_bg}",
        "  class counts:",
    ]
    lines += [f"    {i:3d} {names[i]:<20s} {int(c)}" for i, c in enumerate(counts)]
    n_poly = sum(sum(1 for s in r.segments if s) for r in records)
    n_amodal = sum(sum(1 for s in r.amodal_segments if s) for r in records)
    if n_poly or n_amodal:
        lines.append(f"  instances with a polygon: {n_poly}, with an amodal polygon: {n_amodal}")
    wh = box_sizes_px(records)
    if len(wh):
        q = np.percentile(wh, [0, 5, 50, 95, 100], axis=0)
        lines.append(
            "  box size px (min/p5/median/p95/max): "
            f"w {'/'.join(f'{v:.0f}' for v in q[:, 0])}, "
            f"h {'/'.join(f'{v:.0f}' for v in q[:, 1])}"
        )
        small = int((wh.max(1) < 16).sum())
        lines.append(
            f"  boxes < 16 px: {small} ({100 * small / len(wh):.1f}%), "
            f"mean per image: {len(wh) / max(len(records), 1):.2f}"
        )
    return "\n".join(lines)


def split_statistics(
    cfg: DataConfig, split: str, cache: bool = True, max_messages: int = 50
) -> tuple[str, int]:
    """Scan a split and format the validation report plus statistics.

    Returns:
        ``(text, usable image count)``.
    """
    records, report = scan_data_split(cfg, split, cache=cache)
    text = (
        f"[{split}] " + report.summary(max_messages) + "\n" + format_statistics(records, cfg.names)
    )
    return text, report.n_images_ok
