"""Scan a split: list images, validate them and their labels, with the label cache.

Each source of a split (a folder, a ``.txt`` list or a COCO ``.json``) is scanned and cached on its
own; the records and reports of the sources are concatenated. The cache key covers the
``labels_amodal/`` files too, so adding, editing or removing one invalidates it.
"""

from __future__ import annotations

import os
from multiprocessing.pool import ThreadPool
from pathlib import Path

from fruitnet.data.cache import CACHE_SUFFIX, files_hash, load_cache, save_cache
from fruitnet.data.config import DataConfig, DataConfigError, image_to_label_path, list_images
from fruitnet.data.formats import (
    LabelRecord,
    amodal_label_path,
    read_coco_json,
    read_yolo_label,
)
from fruitnet.data.validate import ValidationReport, check_image


def _scan_workers() -> int:
    return max(1, min(8, os.cpu_count() or 1))


def _scan_images(
    im_files: list[str],
    label_files: list[Path | None],
    nc: int,
    report: ValidationReport,
    coco: dict[str, LabelRecord] | None = None,
) -> list[LabelRecord]:
    with ThreadPool(_scan_workers()) as pool:
        checked = pool.map(check_image, im_files, chunksize=16)
    records = []
    for im_file, label_file, (shape, kind, msg) in zip(im_files, label_files, checked):
        if shape is None:
            report.add(kind, msg)
            continue
        if coco is not None:
            rec = coco[im_file]
            if tuple(rec.shape) != tuple(shape):
                report.add(
                    "image_size_mismatch",
                    f"{im_file}: json says {rec.shape[1]}x"
                    f"{rec.shape[0]}, file is {shape[1]}x{shape[0]}; using the file size",
                )
                rec.shape = shape
            issues = []
        else:
            rec, issues = read_yolo_label(label_file, im_file, shape, nc)
        for kind_, msg_ in issues:
            report.add(kind_, msg_)
        records.append(rec)
    report.n_images += len(im_files)
    report.n_images_ok += len(records)
    report.n_instances += sum(len(r) for r in records)
    return records


def scan_source(
    source: Path,
    nc: int,
    names: dict[int, str] | None = None,
    cache: bool = True,
    image_roots: list[Path] | None = None,
) -> tuple[list[LabelRecord], ValidationReport, bool]:
    """Validate one source of a split.

    Args:
        source: Folder, ``.txt`` image list or COCO ``.json``.
        nc: Number of classes.
        names: Class names (used to map COCO categories by name).
        cache: Read/write the label cache.
        image_roots: Extra folders where COCO ``file_name`` values are looked up.

    Returns:
        ``(records, report, from_cache)``.
    """
    report = ValidationReport()
    coco = None
    if source.suffix == ".json":
        try:
            coco_records, coco_issues = read_coco_json(source, image_roots, names)
        except (ValueError, KeyError, TypeError) as err:
            raise DataConfigError(f"{source}: invalid COCO json ({err!s:.200})") from None
        coco = {r.im_file: r for r in coco_records}
        im_files = list(coco)
        label_files: list[Path | None] = [None] * len(im_files)
        hash_files = [source, *im_files]
        cache_file = source.with_name(source.stem + CACHE_SUFFIX)
    else:
        im_files = [str(p) for p in list_images([source])]
        if not im_files:
            raise DataConfigError(f"no images found in {source}")
        label_files = [image_to_label_path(Path(p)) for p in im_files]
        amodal_files = [amodal_label_path(p) for p in label_files]
        hash_files = im_files + [str(p) for p in label_files + amodal_files if p is not None]
        parent = label_files[0].parent
        cache_file = parent.with_name(parent.name + CACHE_SUFFIX)
    key = files_hash(hash_files, extra=f"nc={nc}|names={sorted((names or {}).items())}")
    if cache:
        payload = load_cache(cache_file, key)
        if payload is not None:
            records = [LabelRecord.from_dict(d) for d in payload["records"]]
            return records, ValidationReport.from_dict(payload["report"]), True
    if coco is not None:
        for kind, msg in coco_issues:
            report.add(kind, msg)
    records = _scan_images(im_files, label_files, nc, report, coco)
    if cache:
        save_cache(
            cache_file,
            key,
            {"records": [r.to_dict() for r in records], "report": report.to_dict()},
        )
    return records, report, False


def scan_split(
    sources: list[Path],
    nc: int,
    names: dict[int, str] | None = None,
    cache: bool = True,
    image_roots: list[Path] | None = None,
) -> tuple[list[LabelRecord], ValidationReport]:
    """Validate every source of a split; records and reports are concatenated.

    ``image_roots`` are where COCO ``file_name`` values are looked up first (the dataset root).
    """
    records: list[LabelRecord] = []
    total = ValidationReport()
    for source in sources:
        recs, rep, _ = scan_source(source, nc, names, cache, image_roots)
        records += recs
        total.counts.update(rep.counts)
        total.messages += rep.messages
        total.n_images += rep.n_images
        total.n_images_ok += rep.n_images_ok
        total.n_instances += rep.n_instances
    return records, total


def scan_data_split(
    cfg: DataConfig, split: str, cache: bool = True
) -> tuple[list[LabelRecord], ValidationReport]:
    """:func:`scan_split` of a data config's ``split`` (COCO file names looked up under the
    dataset root and its ``images/``)."""
    return scan_split(cfg.split(split), cfg.nc, cfg.names, cache=cache,
                      image_roots=[cfg.path, cfg.path / "images"])  # fmt: skip
