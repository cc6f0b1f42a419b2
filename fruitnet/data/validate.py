"""Validation of images and label rows, and the report that counts every problem.

Issue kinds (the keys of :attr:`ValidationReport.counts`):

=====================  ========================================================  ==================
kind                   meaning                                                   action
=====================  ========================================================  ==================
image_empty            zero-byte image file                                      image skipped
image_unreadable       not an image (PIL cannot identify it) / cannot be opened  image skipped
image_corrupt          decoding fails (broken data)                              image skipped
image_truncated        JPEG without its end-of-image marker / truncated stream   image skipped
image_too_small        width or height below 10 px                               image skipped
label_columns          row of 1, 2 or 4 columns (neither box nor polygon)        row dropped
label_non_numeric      a value that is not a finite number / non-integer class   row dropped
label_negative_class   class id < 0                                              row dropped
label_class_range      class id >= nc                                            row dropped
label_out_of_range     a box coordinate outside [0, 1]                           row dropped
label_zero_area        box width or height of 0                                  row dropped
label_duplicate        the same row again in one file                            row dropped
label_polygon_odd      polygon row with an odd number of coordinates             row dropped
label_polygon_points   polygon with fewer than 3 distinct points                 row dropped
label_polygon_range    polygon coordinate outside [-0.01, 1.01] (else clipped)   row dropped
label_polygon_area     polygon of zero area (collinear points)                   row dropped
label_mixed_rows       file mixing box and polygon rows (counted once a file)    kept [#]_
amodal_count_mismatch  labels_amodal file with another row count than labels/    amodal dropped
amodal_class_mismatch  labels_amodal row whose class differs from labels/        amodal dropped
amodal_box_row         labels_amodal row that is a box, not a polygon            amodal row dropped
label_missing          no label file: a background image (valid, informational)  kept
label_empty            empty label file: a background image (valid)              kept
label_unreadable       label file that cannot be read/decoded                    no labels
image_size_mismatch    COCO width/height differ from the file (file size used)   kept
=====================  ========================================================  ==================

.. [#] Every row is kept; box rows have no polygon, so their instance mask is the filled box.
   Ultralytics rejects such a file (and its image) outright.

Polygon rows (``cls x1 y1 ... xn yn``, normalised) accept the same 1 % tolerance as Ultralytics
(``-0.01 <= v <= 1.01``) and are clipped to ``[0, 1]``; box rows keep the strict ``[0, 1]``.
``amodal_*`` kinds drop the amodal polygons of the whole file (the visible labels stay); a bad
polygon in a ``labels_amodal`` file is counted under the ``label_polygon_*`` kinds and drops that
one amodal polygon (the instance falls back to its visible mask). The two files are matched row
by row over their non-blank lines.

Damage inside JPEG entropy-coded data that libjpeg conceals (it decodes with a warning and fills
grey) cannot be detected by decoding; broken headers, broken streams and truncation (a missing
end-of-image marker) are.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from fruitnet.errors import DataConfigError

#: Kinds that are informational (valid data), not problems.
INFO_KINDS = ("label_missing", "label_empty")

MIN_IMAGE_SIZE = 10
_EXIF_ORIENTATION = 0x0112
_EPS = 1e-6
#: Polygon vertices may overshoot the image by 1 % (Ultralytics' tolerance); they are clipped.
POLYGON_TOLERANCE = 0.01
_AREA_EPS = 1e-12


@dataclass
class ValidationReport:
    """Counts and ``file:line: message`` lines of every problem found in a split.

    Attributes:
        counts: Issue kind → number of occurrences.
        messages: One line per issue, in scan order.
        n_images: Images listed.
        n_images_ok: Images that passed the image checks (the usable ones).
        n_instances: Label rows kept.
    """

    counts: Counter = field(default_factory=Counter)
    messages: list[str] = field(default_factory=list)
    n_images: int = 0
    n_images_ok: int = 0
    n_instances: int = 0

    def add(self, kind: str, message: str) -> None:
        """Record one issue."""
        self.counts[kind] += 1
        self.messages.append(message)

    @property
    def problems(self) -> dict[str, int]:
        """Counts of the real problems (background images excluded)."""
        return {k: v for k, v in sorted(self.counts.items()) if k not in INFO_KINDS and v}

    def summary(self, max_messages: int = 20) -> str:
        """Human-readable report: totals, counts per kind and the first messages."""
        lines = [
            f"{self.n_images} images, {self.n_images_ok} usable, "
            f"{self.n_images - self.n_images_ok} skipped, {self.n_instances} instances"
        ]
        lines += [f"  {k}: {v}" for k, v in sorted(self.counts.items()) if v]
        shown = [m for m in self.messages if not m.endswith("(background image)")]
        lines += [f"  {m}" for m in shown[:max_messages]]
        if len(shown) > max_messages:
            lines.append(f"  ... {len(shown) - max_messages} more")
        return "\n".join(lines)

    def split_summary(self, split: str, data: str | Path | None = None, examples: int = 3) -> str:
        """What training prints of a split: :meth:`summary` with a few ``file:line`` examples,
        headed ``[split]`` like ``fruitnet check``, plus where the full list is when an image was
        skipped or a row dropped."""
        text = f"[{split}] {self.summary(examples)}"
        if self.problems and data is not None:
            text += f"\n  run `fruitnet check {data}` for the full list"
        return text

    def require_usable(
        self, split: str, data: str | Path | None = None, labels: bool = False
    ) -> None:
        """Refuse a split with no usable image (or, with ``labels``, no label row left).

        Raises:
            DataConfigError: One line: the data YAML, the split, the counts per problem and where
                the full list is.
        """
        where = f"{data}: the" if data is not None else "the"
        check = f"; run `fruitnet check {data}` for the full list" if data is not None else ""
        counts = ", ".join(f"{k}: {v}" for k, v in (self.problems or self.counts).items())
        if self.n_images_ok == 0:
            raise DataConfigError(
                f"{where} {split} split has no usable image ({self.n_images} listed, all "
                f"skipped: {counts}){check}"
            )
        if labels and self.n_instances == 0:
            raise DataConfigError(
                f"{where} {split} split has no label row left ({self.n_images_ok} usable "
                f"images, none with a usable label: {counts}); nothing to learn from{check}"
            )

    def to_dict(self) -> dict:
        """JSON-ready form (used by the label cache)."""
        return {
            "counts": dict(self.counts),
            "messages": self.messages,
            "n_images": self.n_images,
            "n_images_ok": self.n_images_ok,
            "n_instances": self.n_instances,
        }

    @classmethod
    def from_dict(cls, d: dict) -> ValidationReport:
        """Inverse of :meth:`to_dict`."""
        return cls(
            Counter(d["counts"]),
            list(d["messages"]),
            d["n_images"],
            d["n_images_ok"],
            d["n_instances"],
        )


def check_training_splits(
    reports: dict[str, ValidationReport], data: str | Path | None, verbose: bool = True
) -> None:
    """Print each split's :meth:`~ValidationReport.split_summary` (``verbose``), then refuse a
    split with no usable image or a train split with no label row; warn of a val split without
    labels (every mAP would be 0).

    Raises:
        DataConfigError: From :meth:`ValidationReport.require_usable`.
    """
    if verbose:
        for split, report in reports.items():
            print(report.split_summary(split, data), flush=True)
    for split, report in reports.items():
        report.require_usable(split, data, labels=split == "train")
    val = reports.get("val")
    if verbose and val is not None and val.n_instances == 0:
        print("warning: the val split has no label row: every mAP will be 0", flush=True)


def check_image(path: str | Path) -> tuple[tuple[int, int] | None, str | None, str | None]:
    """Open and fully decode an image.

    JPEGs are decoded at reduced DCT scale (``draft``), which still reads the whole stream, so
    truncation is detected at a fraction of the full decode cost.

    Returns:
        ``((height, width), None, None)`` when usable, else ``(None, kind, message)``.
    """
    path = Path(path)
    try:
        size = path.stat().st_size
    except OSError as err:
        return None, "image_unreadable", f"{path}: cannot open image ({err.strerror})"
    if size == 0:
        return None, "image_empty", f"{path}: zero-byte image file; image skipped"
    try:
        with Image.open(path) as im:
            fmt, (w, h) = im.format, im.size
            im.verify()
        if fmt == "JPEG":
            with open(path, "rb") as f:
                f.seek(-2, 2)
                if f.read() != b"\xff\xd9":
                    return None, "image_truncated", f"{path}: truncated JPEG; image skipped"
        with Image.open(path) as im:
            rotated = im.getexif().get(_EXIF_ORIENTATION) in (5, 6, 7, 8)
            if fmt == "JPEG":
                im.draft("RGB", (max(w // 8, 1), max(h // 8, 1)))
            im.load()
        if rotated:  # OpenCV, which the loader uses, applies the EXIF rotation
            w, h = h, w
    except (UnidentifiedImageError, ImportError):  # ImportError: a lazily registered PIL
        # plugin (e.g. HEIF, which some packages add) is missing, so no reader knows the file
        return None, "image_unreadable", f"{path}: not an image file; image skipped"
    except OSError as err:
        kind = "image_truncated" if "truncated" in str(err) else "image_corrupt"
        return None, kind, f"{path}: corrupt image ({err}); image skipped"
    except Exception as err:  # PIL raises SyntaxError/ValueError on some broken headers
        return None, "image_corrupt", f"{path}: corrupt image ({err}); image skipped"
    if w < MIN_IMAGE_SIZE or h < MIN_IMAGE_SIZE:
        return None, "image_too_small", f"{path}: image {w}x{h} below {MIN_IMAGE_SIZE} px; skipped"
    return (h, w), None, None


def _parse_row(tokens: list[str]) -> tuple[str | None, str | None, np.ndarray | None]:
    """``(kind, message, None)`` for a row that cannot be a box or polygon, else the values."""
    n = len(tokens)
    if n in (1, 2, 4):
        expected = "expected 5 for a box or 1+2k, k>=3, for a polygon"
        return "label_columns", f"{n} columns ({expected})", None
    if n > 5 and n % 2 == 0:
        return (
            "label_polygon_odd",
            f"{n} columns: a polygon needs an even number of coordinates, got {n - 1}",
            None,
        )
    if n == 3:
        return "label_polygon_points", "polygon with 1 point (at least 3 needed)", None
    try:
        vals = np.array([float(t) for t in tokens], np.float64)
    except ValueError:
        bad = next(t for t in tokens if not _is_float(t))
        return "label_non_numeric", f"non-numeric value {bad!r}", None
    if not np.isfinite(vals).all():
        return "label_non_numeric", "non-finite value", None
    if vals[0] != int(vals[0]):
        return "label_non_numeric", f"non-integer class id {tokens[0]!r}", None
    return None, None, vals


def polygon_area(pts: np.ndarray) -> float:
    """Shoelace area of a ``[K, 2]`` polygon (in the units of ``pts`` squared)."""
    x, y = pts[:, 0].astype(np.float64), pts[:, 1].astype(np.float64)
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def check_polygon(coords: np.ndarray) -> tuple[str | None, str | None, np.ndarray | None]:
    """Check the normalised ``x1 y1 ... xn yn`` of one polygon row.

    Returns:
        ``(kind, message, None)`` for a bad polygon, else ``(None, None, points [K, 2])`` clipped
        to ``[0, 1]``.
    """
    pts = coords.reshape(-1, 2)
    n_distinct = len(np.unique(pts, axis=0))
    if n_distinct < 3:
        return (
            "label_polygon_points",
            f"polygon with {n_distinct} distinct point(s) (at least 3 needed)",
            None,
        )
    out = (coords < -POLYGON_TOLERANCE) | (coords > 1 + POLYGON_TOLERANCE)
    if out.any():
        return (
            "label_polygon_range",
            f"polygon coordinate {coords[out][0]:g} outside [0, 1] "
            f"(tolerance {POLYGON_TOLERANCE:g})",
            None,
        )
    pts = np.clip(pts, 0.0, 1.0)
    if polygon_area(pts) <= _AREA_EPS:
        return "label_polygon_area", "zero-area polygon", None
    return None, None, pts.astype(np.float32)


def _is_float(t: str) -> bool:
    try:
        float(t)
        return True
    except ValueError:
        return False


def check_rows(
    label_file: str, lines: list[int], rows: list[list[str]], nc: int, dedupe: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[np.ndarray | None], list[tuple[str, str]]]:
    """Check tokenised YOLO rows; each bad row gets exactly one issue (its first failure).

    Args:
        label_file: File name used in the messages.
        lines: 1-based line number of each row.
        rows: Whitespace-split tokens of each non-blank line.
        nc: Number of classes.
        dedupe: Drop repeated rows (off for ``labels_amodal`` files, whose rows follow the
            visible file one for one).

    Returns:
        ``(keep [R] bool, cls [R] int64, boxes [R,4] cxcywh, polygons (R entries, [K,2] or None),
        issues)``.
    """
    issues: list[tuple[str, str]] = []
    r = len(rows)
    keep = np.zeros(r, bool)
    cls = np.full(r, -1, np.int64)
    boxes = np.zeros((r, 4), np.float32)
    polys: list[np.ndarray | None] = [None] * r
    seen: set[tuple] = set()
    for i, (lineno, tokens) in enumerate(zip(lines, rows)):
        where = f"{label_file}:{lineno}"
        kind, problem, vals = _parse_row(tokens)
        if kind is not None:
            issues.append((kind, f"{where}: {problem}; row dropped"))
            continue
        c, coords = int(vals[0]), vals[1:]
        if c < 0:
            issues.append(("label_negative_class", f"{where}: negative class id {c}; row dropped"))
            continue
        if c >= nc:
            issues.append(("label_class_range", f"{where}: class id {c} >= nc={nc}; row dropped"))
            continue
        if len(coords) == 4:
            if (coords < -_EPS).any() or (coords > 1 + _EPS).any():
                bad = coords[(coords < -_EPS) | (coords > 1 + _EPS)][0]
                issues.append(
                    (
                        "label_out_of_range",
                        f"{where}: coordinate {bad:g} outside [0, 1]; row dropped",
                    )
                )
                continue
            box = np.clip(coords, 0.0, 1.0)
            if box[2] <= 0 or box[3] <= 0:
                issues.append(("label_zero_area", f"{where}: zero-area box; row dropped"))
                continue
        else:
            kind, problem, pts = check_polygon(coords)
            if kind is not None:
                issues.append((kind, f"{where}: {problem}; row dropped"))
                continue
            lo, hi = pts.min(0), pts.max(0)
            box = np.concatenate([(lo + hi) / 2, hi - lo])
            polys[i] = pts
        key = tuple(vals.tolist())
        if dedupe and key in seen:
            issues.append(("label_duplicate", f"{where}: duplicate row; row dropped"))
            continue
        seen.add(key)
        keep[i], cls[i], boxes[i] = True, c, box
    return keep, cls, boxes, polys, issues
