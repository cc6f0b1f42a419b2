"""Label formats: YOLO txt rows and COCO instances json, read into one record type.

Every reader returns :class:`LabelRecord` objects (boxes normalised ``cx, cy, w, h`` to the image
size, optional visible and amodal polygons) plus a list of ``(kind, message)`` issues for the
validation report (:mod:`fruitnet.data.validate` names the kinds). Rows that fail a check are
dropped, never guessed.

Amodal polygons (the whole object, occluded parts included) come from a ``labels_amodal/`` folder
beside ``labels/`` holding files of the same relative names, one row per instance in the same
order as the visible file (:func:`amodal_label_path`), or from a COCO annotation's
``amodal_segmentation``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fruitnet.data.validate import check_polygon, check_rows

Issue = tuple[str, str]


@dataclass
class LabelRecord:
    """The labels of one image, whatever format they came from.

    Attributes:
        im_file: Image path.
        shape: ``(height, width)`` of the image in pixels.
        cls: ``[N]`` int64 class ids.
        bboxes: ``[N, 4]`` float32 ``cx, cy, w, h`` normalised to ``[0, 1]``.
        segments: ``N`` lists of visible polygons (each ``[K, 2]`` float32 normalised ``x, y``;
            several polygons of one instance are united); an empty list for an instance without
            a polygon. Empty when the source has no polygons at all.
        iscrowd: ``[N]`` bool; crowd regions (COCO ``iscrowd=1``) are kept for evaluation and
            dropped by the training dataset.
        label_file: The file the labels were read from (``None`` for an image without labels).
        amodal_segments: Amodal polygons, structured like ``segments``; an empty list for an
            instance without one. Empty when the source has no amodal labels.
    """

    im_file: str
    shape: tuple[int, int]
    cls: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    bboxes: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), np.float32))
    segments: list[list[np.ndarray]] = field(default_factory=list)
    iscrowd: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    label_file: str | None = None
    amodal_segments: list[list[np.ndarray]] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.cls)

    def to_dict(self) -> dict:
        """JSON-ready form (used by the label cache)."""
        return {
            "im_file": self.im_file,
            "shape": list(self.shape),
            "cls": self.cls.tolist(),
            "bboxes": np.round(self.bboxes, 6).tolist(),
            "segments": _polygons_to_lists(self.segments),
            "iscrowd": self.iscrowd.astype(int).tolist(),
            "label_file": self.label_file,
            "amodal_segments": _polygons_to_lists(self.amodal_segments),
        }

    @classmethod
    def from_dict(cls, d: dict) -> LabelRecord:
        """Inverse of :meth:`to_dict`."""
        return cls(
            im_file=d["im_file"],
            shape=(int(d["shape"][0]), int(d["shape"][1])),
            cls=np.asarray(d["cls"], np.int64).reshape(-1),
            bboxes=np.asarray(d["bboxes"], np.float32).reshape(-1, 4),
            segments=_polygons_from_lists(d["segments"]),
            iscrowd=np.asarray(d["iscrowd"], bool).reshape(-1),
            label_file=d["label_file"],
            amodal_segments=_polygons_from_lists(d.get("amodal_segments", [])),
        )


def _polygons_to_lists(segments: list[list[np.ndarray]]) -> list:
    return [[np.round(p, 6).tolist() for p in polys] for polys in segments]


def _polygons_from_lists(segments: list) -> list[list[np.ndarray]]:
    return [[np.asarray(p, np.float32).reshape(-1, 2) for p in polys] for polys in segments]


def amodal_label_path(label_file: Path) -> Path | None:
    """``.../labels/train/x.txt`` -> ``.../labels_amodal/train/x.txt`` (the last ``labels``
    folder of the path is replaced); ``None`` when the path has no ``labels`` folder."""
    parts = Path(label_file).parts
    hits = [i for i, part in enumerate(parts[:-1]) if part == "labels"]
    if not hits:
        return None
    i = hits[-1]
    return Path(*parts[:i], "labels_amodal", *parts[i + 1 :])


def _tokenise(label_file: Path) -> tuple[list[int], list[list[str]]]:
    lines, rows = [], []
    for lineno, line in enumerate(label_file.read_text(encoding="utf-8-sig").splitlines(), start=1):
        tokens = line.split()
        if tokens:
            lines.append(lineno)
            rows.append(tokens)
    return lines, rows


def read_yolo_label(
    label_file: Path,
    im_file: str,
    shape: tuple[int, int],
    nc: int,
    amodal_file: Path | None | bool = True,
) -> tuple[LabelRecord, list[Issue]]:
    """Read one YOLO txt label file (``cls cx cy w h`` or ``cls x1 y1 x2 y2 ...`` rows).

    A missing or empty file is a valid background image. Polygon rows are turned into their
    enclosing box and kept in ``segments``; in a file that mixes box and polygon rows (which
    Ultralytics rejects) every row is kept, box rows without a polygon, and a
    ``label_mixed_rows`` issue is counted.

    Args:
        label_file: The ``.txt`` file.
        im_file: The image it belongs to.
        shape: ``(height, width)`` of that image.
        nc: Number of classes (ids ``>= nc`` are errors).
        amodal_file: The file of amodal polygons, one row per row of ``label_file``; ``True``
            (default) looks for :func:`amodal_label_path`, ``False``/``None`` reads none.

    Returns:
        The record (bad rows dropped) and the issues found (file:line messages).
    """
    record = LabelRecord(im_file=im_file, shape=shape, label_file=str(label_file))
    if amodal_file is True:
        amodal_file = amodal_label_path(label_file)
    amodal_file = amodal_file if isinstance(amodal_file, Path) and amodal_file.is_file() else None
    if not label_file.is_file():
        record.label_file = None
        issues = [("label_missing", f"{label_file}: no label file (background image)")]
        lines, rows = [], []
    else:
        try:
            lines, rows = _tokenise(label_file)
        except (OSError, UnicodeDecodeError) as err:
            return record, [("label_unreadable", f"{label_file}: cannot read label file ({err})")]
        issues = (
            [] if rows else [("label_empty", f"{label_file}: empty label file (background image)")]
        )
    keep, cls, boxes, polys, row_issues = check_rows(str(label_file), lines, rows, nc)
    issues += row_issues
    record.cls, record.bboxes = cls[keep], boxes[keep]
    record.iscrowd = np.zeros(len(record.cls), bool)
    kept = [p for p, k in zip(polys, keep) if k]
    n_poly = sum(p is not None for p in kept)
    if n_poly:
        record.segments = [[p] if p is not None else [] for p in kept]
        if n_poly < len(kept):
            issues.append(
                (
                    "label_mixed_rows",
                    f"{label_file}: {len(kept) - n_poly} box rows among {n_poly} polygon rows; "
                    "rows kept, box rows get box masks",
                )
            )
    if amodal_file is not None:
        amodal, amodal_issues = _read_amodal(amodal_file, str(label_file), rows, keep, cls, nc)
        record.amodal_segments = amodal
        issues += amodal_issues
    return record, issues


def _read_amodal(
    amodal_file: Path,
    label_file: str,
    rows: list[list[str]],
    keep: np.ndarray,
    cls: np.ndarray,
    nc: int,
) -> tuple[list[list[np.ndarray]], list[Issue]]:
    """Amodal polygons of the kept visible rows (``[]`` for an instance whose amodal row is
    bad), or ``[]`` for the whole file on a row-count or class mismatch."""
    dropped = "amodal labels of this file dropped"
    try:
        a_lines, a_rows = _tokenise(amodal_file)
    except (OSError, UnicodeDecodeError) as err:
        return [], [("label_unreadable", f"{amodal_file}: cannot read label file ({err})")]
    if len(a_rows) != len(rows):
        return [], [
            (
                "amodal_count_mismatch",
                f"{amodal_file}: {len(a_rows)} rows but {label_file} has {len(rows)}; {dropped}",
            )
        ]
    a_keep, a_cls, _, a_polys, a_issues = check_rows(
        str(amodal_file), a_lines, a_rows, nc, dedupe=False
    )
    both = np.nonzero(keep & a_keep & (cls != a_cls))[0]
    if len(both):
        i = both[0]
        return [], [
            (
                "amodal_class_mismatch",
                f"{amodal_file}:{a_lines[i]}: class {a_cls[i]} but the visible row says "
                f"{cls[i]} ({len(both)} such rows); {dropped}",
            )
        ]
    # check_rows gives each bad row exactly one issue, in row order.
    row_issue = dict(zip(np.nonzero(~a_keep)[0].tolist(), a_issues))
    issues: list[Issue] = []
    out: list[list[np.ndarray]] = []
    for i in np.nonzero(keep)[0].tolist():
        if i in row_issue:
            kind, msg = row_issue[i]
            issues.append((kind, msg.replace("row dropped", "amodal polygon dropped")))
            out.append([])
        elif a_polys[i] is None:
            issues.append(
                (
                    "amodal_box_row",
                    f"{amodal_file}:{a_lines[i]}: a box row, amodal labels are polygons; "
                    "amodal polygon dropped",
                )
            )
            out.append([])
        else:
            out.append([a_polys[i]])
    return (out if any(out) else []), issues


def _coco_category_map(data: dict, names: dict[int, str] | None, json_file: Path) -> dict[int, int]:
    cats = sorted(data.get("categories", []), key=lambda c: c["id"])
    if names and all(c.get("name") in names.values() for c in cats):
        by_name = {v: k for k, v in names.items()}
        return {c["id"]: by_name[c["name"]] for c in cats}
    if names and len(cats) > len(names):
        raise ValueError(f"{json_file}: {len(cats)} categories but the data YAML has {len(names)}")
    return {c["id"]: i for i, c in enumerate(cats)}


def _rle_polygons(seg: dict, h: int, w: int) -> list[np.ndarray]:
    """Outer contours (holes filled) of an RLE mask, in pixel units of the continuous plane.

    Contours are traced on the mask upsampled 2x and mapped back through the sub-pixel centres,
    so each contour runs a quarter pixel inside the mask's edge: rasterising the polygons again
    (:func:`fruitnet.data.masks.rasterize`) gives back the mask minus its holes.
    """
    import cv2
    from pycocotools import mask as mask_utils

    if isinstance(seg.get("counts"), list):  # uncompressed RLE
        seg = mask_utils.frPyObjects(seg, h, w)
    m = mask_utils.decode(seg)
    up = cv2.resize(m, (2 * m.shape[1], 2 * m.shape[0]), interpolation=cv2.INTER_NEAREST)
    contours, _ = cv2.findContours(up, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    return [(c.reshape(-1, 2).astype(np.float32) + 0.5) / 2 for c in contours if len(c) >= 3]


def _coco_polygons(seg: object, h: int, w: int, where: str) -> tuple[list[np.ndarray], list[Issue]]:
    """COCO segmentation (polygon list or RLE) → normalised polygons; a bad polygon is dropped
    with an issue (the annotation keeps its box and its other polygons)."""
    scale = np.array([w, h], np.float32)
    if isinstance(seg, dict):
        return [p / scale for p in _rle_polygons(seg, h, w)], []
    polys, issues = [], []
    for k, p in enumerate(seg if isinstance(seg, list) else []):
        flat = np.asarray(p, np.float64).reshape(-1)
        if len(flat) % 2:
            kind, msg = "label_polygon_odd", f"odd number of coordinates ({len(flat)})"
        elif len(flat) < 6:
            kind, msg = "label_polygon_points", f"{len(flat) // 2} point(s) (at least 3 needed)"
        else:
            kind, msg, pts = check_polygon(flat / np.tile([w, h], len(flat) // 2))
            if kind is None:
                polys.append(pts)
                continue
        issues.append((kind, f"{where}: polygon {k}: {msg}; polygon dropped"))
    return polys, issues


def read_coco_json(
    json_file: Path,
    image_roots: list[Path] | None = None,
    names: dict[int, str] | None = None,
) -> tuple[list[LabelRecord], list[Issue]]:
    """Read a COCO instances json into records.

    ``file_name`` is resolved against ``image_roots``, then the json's folder, its ``images/``
    sub-folder, its parent folder and the parent's ``images/``; the first existing hit wins.
    Categories map to ``names`` by name when all names match, else to ``0..nc-1`` in
    category-id order. ``segmentation`` and the optional ``amodal_segmentation`` (polygons or
    RLE; RLE becomes its outer contours, holes filled) become polygons; ``iscrowd`` is kept.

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
        cls, boxes, segs, amodal_segs, crowd = [], [], [], [], []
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
            polys, poly_issues = _coco_polygons(ann.get("segmentation"), h, w, where)
            amodal, amodal_issues = _coco_polygons(
                ann.get("amodal_segmentation"), h, w, f"{where} amodal_segmentation"
            )
            issues += poly_issues + amodal_issues
            segs.append(polys)
            amodal_segs.append(amodal)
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
                amodal_segments=amodal_segs if any(amodal_segs) else [],
            )
        )
    return records, issues
