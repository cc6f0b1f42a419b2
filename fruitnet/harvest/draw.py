"""Annotated preview of harvest records: box, fitted circle, pose arrow, grasp points, labels."""

from __future__ import annotations

import cv2
import numpy as np

from fruitnet.harvest.pipeline import FruitRecord

__all__ = ["draw_records"]

_BOX = (255, 200, 0)
_CIRCLE = (0, 255, 255)
_POSE = (255, 0, 255)
_GRASP = (0, 255, 0)


def _pt(xy) -> tuple[int, int]:
    return int(round(xy[0])), int(round(xy[1]))


def draw_records(image: np.ndarray, records: list[FruitRecord]) -> np.ndarray:
    """A copy of the RGB ``image`` with every valid record drawn on it (an invalid record's box
    may not be finite)."""
    out = np.ascontiguousarray(image.copy())
    scale = max(out.shape[:2]) / 640
    thick = max(1, int(round(1.5 * scale)))
    for rec in records:
        if not rec.valid:
            continue
        x1, y1, x2, y2 = rec.box
        cv2.rectangle(out, _pt((x1, y1)), _pt((x2, y2)), _BOX, thick)
        if rec.diameter_px is not None and rec.center_px is not None:
            cv2.circle(out, _pt(rec.center_px), int(round(rec.diameter_px / 2)), _CIRCLE, thick)
        if rec.pose_vector_px is not None and rec.center_px is not None:
            tip = np.asarray(rec.center_px)
            tail = tip - np.asarray(rec.pose_vector_px)
            cv2.arrowedLine(out, _pt(tail), _pt(tip), _POSE, thick, tipLength=0.2)
        for g in rec.grasp_px or []:
            cv2.circle(out, _pt(g), 2 * thick + 1, _GRASP, -1)
        parts = [f"{rec.class_name} {rec.confidence:.2f}"]
        if rec.diameter_mm is not None:
            parts.append(f"{rec.diameter_mm:.0f}mm")
        elif rec.diameter_px is not None:
            parts.append(f"{rec.diameter_px:.0f}px")
        if rec.occlusion is not None:
            parts.append(f"occ {rec.occlusion:.2f}")
        if rec.decision:
            parts.append(rec.decision)
        cv2.putText(
            out,
            " ".join(parts),
            _pt((x1, max(y1 - 4, 10))),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.4 * scale,
            (255, 255, 255),
            max(1, thick - 1),
            cv2.LINE_AA,
        )
    return out
