"""Label formats: YOLO txt rows and COCO instances json, read into one record type.

Every reader returns :class:`LabelRecord` objects (boxes normalised ``cx, cy, w, h`` to the image
size, optional polygons) plus a list of ``(kind, message)`` issues for the validation report
(:mod:`fruitnet.data.validate` names the kinds). Rows that fail a check are dropped, never guessed.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fruitnet.data.validate import check_rows

Issue = tuple[str, str]


@dataclass
class LabelRecord:
    """The labels of one image, whatever format they came from.

    Attributes:
        im_file: Image path.
        shape: ``(height, width)`` of the image in pixels.
        cls: ``[N]`` int64 class ids.
        bboxes: ``[N, 4]`` float32 ``cx, cy, w, h`` normalised to ``[0, 1]``.
        segments: ``N`` lists of polygons (each ``[K, 2]`` float32 normalised ``x, y``); an empty
            list for an instance without a polygon. Empty when the source has no polygons at all.
        iscrowd: ``[N]`` bool; crowd regions (COCO ``iscrowd=1``) are kept for evaluation and
            dropped by the training dataset.
        label_file: The file the labels were read from (``None`` for an image without labels).
    """

    im_file: str
    shape: tuple[int, int]
    cls: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    bboxes: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), np.float32))
    segments: list[list[np.ndarray]] = field(default_factory=list)
    iscrowd: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    label_file: str | None = None

    def __len__(self) -> int:
        return len(self.cls)

    def to_dict(self) -> dict:
        """JSON-ready form (used by the label cache)."""
        return {
            "im_file": self.im_file,
            "shape": list(self.shape),
            "cls": self.cls.tolist(),
            "bboxes": np.round(self.bboxes, 6).tolist(),
            "segments": [[np.round(p, 6).tolist() for p in polys] for polys in self.segments],
            "iscrowd": self.iscrowd.astype(int).tolist(),
            "label_file": self.label_file,
        }

    @classmethod
    def from_dict(cls, d: dict) -> LabelRecord:
        """Inverse of :meth:`to_dict`."""
        return cls(
            im_file=d["im_file"],
            shape=(int(d["shape"][0]), int(d["shape"][1])),
            cls=np.asarray(d["cls"], np.int64).reshape(-1),
            bboxes=np.asarray(d["bboxes"], np.float32).reshape(-1, 4),
            segments=[[np.asarray(p, np.float32).reshape(-1, 2) for p in s] for s in d["segments"]],
            iscrowd=np.asarray(d["iscrowd"], bool).reshape(-1),
            label_file=d["label_file"],
        )


def _tokenise(label_file: Path) -> tuple[list[int], list[list[str]]]:
    lines, rows = [], []
    for lineno, line in enumerate(label_file.read_text(encoding="utf-8-sig").splitlines(), start=1):
        tokens = line.split()
        if tokens:
            lines.append(lineno)
            rows.append(tokens)
    return lines, rows


def read_yolo_label(
    label_file: Path, im_file: str, shape: tuple[int, int], nc: int
) -> tuple[LabelRecord, list[Issue]]:
    """Read one YOLO txt label file (``cls cx cy w h`` or ``cls x1 y1 x2 y2 ...`` rows).

    A missing or empty file is a valid background image. Polygon rows are turned into their
    enclosing box; the polygon is kept in ``segments`` when every row of the file is a polygon.

    Args:
        label_file: The ``.txt`` file.
        im_file: The image it belongs to.
        shape: ``(height, width)`` of that image.
        nc: Number of classes (ids ``>= nc`` are errors).

    Returns:
        The record (bad rows dropped) and the issues found (file:line messages).
    """
    record = LabelRecord(im_file=im_file, shape=shape, label_file=str(label_file))
    if not label_file.is_file():
        record.label_file = None
        return record, [("label_missing", f"{label_file}: no label file (background image)")]
    try:
        lines, rows = _tokenise(label_file)
    except (OSError, UnicodeDecodeError) as err:
        return record, [("label_unreadable", f"{label_file}: cannot read label file ({err})")]
    if not rows:
        return record, [("label_empty", f"{label_file}: empty label file (background image)")]
    keep, cls, boxes, polys, issues = check_rows(str(label_file), lines, rows, nc)
    record.cls, record.bboxes = cls[keep], boxes[keep]
    kept = [p for p, k in zip(polys, keep) if k]
    if kept and all(p is not None for p in kept):
        record.segments = [[p] for p in kept]
    record.iscrowd = np.zeros(len(record.cls), bool)
    return record, issues


def _coco_category_map(data: dict, names: dict[int, str] | None, json_file: Path) -> dict[int, int]:
    cats = sorted(data.get("categories", []), key=lambda c: c["id"])
    if names and all(c.get("name") in names.values() for c in cats):
        by_name = {v: k for k, v in names.items()}
        return {c["id"]: by_name[c["name"]] for c in cats}
    if names and len(cats) > len(names):
        raise ValueError(f"{json_file}: {len(cats)} categories but the data YAML has {len(names)}")
    return {c["id"]: i for i, c in enumerate(cats)}


def _coco_polygons(seg: object, h: int, w: int) -> list[np.ndarray]:
    """COCO segmentation (polygon list or RLE) → normalised polygons."""
    if isinstance(seg, list):
        polys = [np.asarray(p, np.float32).reshape(-1, 2) for p in seg if len(p) >= 6]
    elif isinstance(seg, dict):
        import cv2
        from pycocotools import mask as mask_utils

        rle = seg if isinstance(seg.get("counts"), str | bytes) else None
        if rle is None:  # uncompressed RLE: counts is a list
            rle = mask_utils.frPyObjects(seg, h, w)
        m = mask_utils.decode(rle)
        contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        polys = [c.reshape(-1, 2).astype(np.float32) for c in contours if len(c) >= 3]
    else:
        polys = []
    return [p / np.array([w, h], np.float32) for p in polys]


def read_coco_json(
    json_file: Path,
    image_roots: list[Path] | None = None,
    names: dict[int, str] | None = None,
) -> tuple[list[LabelRecord], list[Issue]]:
    """Read a COCO instances json into records.

    ``file_name`` is resolved against ``image_roots``, then the json's folder, its ``images/``
    sub-folder, its parent folder and the parent's ``images/``; the first existing hit wins.
    Categories map to ``names`` by name when all names match, else to ``0..nc-1`` in
    category-id order. Polygons and RLE become polygons; ``iscrowd`` is kept.

    Returns:
        One record per image (images without annotations are background) and the issues.
    """
    data = json.loads(Path(json_file).read_text())
    here = Path(json_file).parent
    roots = [*(image_roots or []), here, here / "images", here.parent, here.parent / "images"]
    cat_map = _coco_category_map(data, names, json_file)
    nc = len(names) if names else len(cat_map)
    per_image: dict[int, list[dict]] = {}
    for ann in data.get("annotations", []):
        per_image.setdefault(ann["image_id"], []).append(ann)
    records, issues = [], []
    for img in data.get("images", []):
        rel = img["file_name"]
        hits = [r / rel for r in roots if (r / rel).exists()]
        im_file = str((hits[0] if hits else roots[0] / rel).resolve())
        h, w = int(img["height"]), int(img["width"])
        cls, boxes, segs, crowd = [], [], [], []
        for ann in per_image.get(img["id"], []):
            where = f"{json_file}: annotation id {ann.get('id')} ({rel})"
            if ann.get("category_id") not in cat_map or cat_map[ann["category_id"]] >= nc:
                issues.append(
                    (
                        "label_class_range",
                        f"{where}: unknown category_id "
                        f"{ann.get('category_id')}; annotation dropped",
                    )
                )
                continue
            x, y, bw, bh = (float(v) for v in ann["bbox"])
            if bw <= 0 or bh <= 0:
                issues.append(("label_zero_area", f"{where}: zero-area bbox; annotation dropped"))
                continue
            x1, y1 = max(x, 0.0), max(y, 0.0)
            x2, y2 = min(x + bw, w), min(y + bh, h)
            if x2 <= x1 or y2 <= y1:
                issues.append(("label_out_of_range", f"{where}: bbox outside the image; dropped"))
                continue
            cls.append(cat_map[ann["category_id"]])
            boxes.append([(x1 + x2) / 2 / w, (y1 + y2) / 2 / h, (x2 - x1) / w, (y2 - y1) / h])
            segs.append(_coco_polygons(ann.get("segmentation"), h, w))
            crowd.append(bool(ann.get("iscrowd", 0)))
        records.append(
            LabelRecord(
                im_file=im_file,
                shape=(h, w),
                cls=np.asarray(cls, np.int64),
                bboxes=np.asarray(boxes, np.float32).reshape(-1, 4),
                segments=segs if any(segs) else [],
                iscrowd=np.asarray(crowd, bool),
                label_file=str(json_file),
            )
        )
    return records, issues
