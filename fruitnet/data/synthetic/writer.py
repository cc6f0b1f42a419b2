"""Write a synthetic orchard as a YOLO dataset, in parallel and deterministically.

Layout under ``out``: ``images/{split}/NNNNNN.jpg`` (JPEG quality 95, or png),
``labels/{split}/NNNNNN.txt`` (visible boxes of labelled objects), ``depth/{split}/NNNNNN.png``
(uint16 mm), ``gt/{split}/NNNNNN.json``, ``camera.json`` and ``data.yaml``. Image i of a split is
rendered from ``default_rng([seed, split_code, i])`` alone, so the output is identical whatever
the number of workers.

With ``segments=True`` the same frames (identical images, depth and gt) get segmentation labels
instead: ``labels/{split}/NNNNNN.txt`` rows ``cls x1 y1 ... xn yn`` of the visible masks,
``labels_amodal/{split}/NNNNNN.txt`` the amodal polygon of each instance, line for line, and a
COCO ``annotations/instances_{split}.json`` (exact RLE masks; :mod:`polygons` says why).
"""

from __future__ import annotations

import json
import os
from multiprocessing import get_context
from pathlib import Path

import cv2
import numpy as np
import yaml

from fruitnet.data.synthetic.camera import camera_for_size
from fruitnet.data.synthetic.groundtruth import build_ground_truth, yolo_lines
from fruitnet.data.synthetic.polygons import segment_labels
from fruitnet.data.synthetic.render import render
from fruitnet.data.synthetic.scene import CLASSES, sample_scene

SPLIT_CODES = {"train": 0, "val": 1, "test": 2}
#: Bumped whenever the rendered output changes; a cached default dataset of another revision
#: is regenerated.
GENERATOR_REVISION = 4
#: Bumped whenever the segmentation labels change (polygons, COCO fields); recorded as
#: ``seg_revision`` in a segmentation dataset's ``data.yaml``.
SEG_REVISION = 2


def render_scene(
    rng: np.random.Generator | int, imgsz: int = 320, kind: str = "apple"
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Render one frame.

    Args:
        rng: A generator, or an int seed.
        imgsz: Square image size.
        kind: ``apple`` or ``tomato``.

    Returns:
        ``(image_rgb uint8 [S, S, 3], depth uint16 [S, S] mm, ground-truth dict)``; the dict's
        ``image``/``depth`` paths are ``None`` until written.
    """
    if not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng(rng)
    scene = sample_scene(rng, camera_for_size(imgsz), kind)
    frame = render(scene)
    return frame.image, frame.depth, build_ground_truth(scene, frame)


def _write_one(task: tuple) -> tuple[str, int, dict | None]:
    out, split, index, imgsz, seed, kind, ext, segments = task
    cv2.setNumThreads(1)
    rng = np.random.default_rng([seed, SPLIT_CODES[split], index])
    image, depth, gt = render_scene(rng, imgsz, kind)
    stem = f"{index:06d}"
    gt["image"] = f"images/{split}/{stem}.{ext}"
    gt["depth"] = f"depth/{split}/{stem}.png"
    params = [cv2.IMWRITE_JPEG_QUALITY, 95] if ext == "jpg" else []
    cv2.imwrite(str(out / gt["image"]), cv2.cvtColor(image, cv2.COLOR_RGB2BGR), params)
    cv2.imwrite(str(out / gt["depth"]), depth)
    coco = None
    if segments:
        lines, amodal_lines, anns = segment_labels(gt)
        (out / "labels_amodal" / split / f"{stem}.txt").write_text(_text(amodal_lines))
        image = {"file_name": gt["image"], "width": gt["width"], "height": gt["height"]}
        coco = {"image": image, "annotations": anns}
    else:
        lines = yolo_lines(gt)
    (out / "labels" / split / f"{stem}.txt").write_text(_text(lines))
    (out / "gt" / split / f"{stem}.json").write_text(json.dumps(gt, separators=(",", ":")))
    return split, index, coco


def _text(rows: list[str]) -> str:
    return "".join(f"{r}\n" for r in rows)


def _write_coco(path: Path, frames: list[dict], kind: str, meta: dict) -> None:
    """One COCO instances json of a split's frames (in frame order); ids start at 1."""
    images, annotations = [], []
    for image_id, frame in enumerate(frames, start=1):
        images.append({"id": image_id, **frame["image"]})
        for ann in frame["annotations"]:
            annotations.append({"id": len(annotations) + 1, "image_id": image_id, **ann})
    categories = [
        {"id": i + 1, "name": name, "supercategory": kind} for i, name in enumerate(CLASSES[kind])
    ]
    info = {"description": f"fruitnet synthetic orchard ({kind})", **meta}
    data = {"info": info, "images": images, "annotations": annotations, "categories": categories}
    path.write_text(json.dumps(data, separators=(",", ":")))


def _index(result: tuple) -> int:
    return result[1]


def _remove_stale(folder: Path) -> None:
    """Delete the frames ``NNNNNN.*`` of an earlier run: all are rewritten, and a larger earlier
    run or one in the other image format must not leave extra frames behind."""
    for f in folder.iterdir():
        if f.is_file() and f.stem.isdigit() and len(f.stem) == 6:
            f.unlink()


def generate_dataset(
    out: str | os.PathLike,
    train: int = 400,
    val: int = 100,
    imgsz: int = 320,
    seed: int = 0,
    kind: str = "apple",
    workers: int | None = None,
    image_format: str = "jpg",
    test: int = 0,
    segments: bool = False,
) -> Path:
    """Render a synthetic orchard dataset.

    Args:
        out: Output folder (created).
        train: Training images.
        val: Validation images.
        imgsz: Square image size.
        seed: Base seed; the same seed gives byte-identical labels and identical images.
        kind: ``apple`` (class ``apple``) or ``tomato`` (``tomato_ripe``, ``tomato_unripe``,
            ``calyx``).
        workers: Processes (default: CPU count, at most 8; 0 or 1 = in this process).
        image_format: ``jpg`` or ``png``.
        test: Test images (0 = no test split).
        segments: Write segmentation labels (visible polygons in ``labels/``, amodal ones in
            ``labels_amodal/``, COCO json in ``annotations/``) instead of boxes; the images, depth
            and gt files are those of the box dataset of the same seed.

    Returns:
        Path of the written ``data.yaml``.
    """
    if kind not in CLASSES:
        raise ValueError(f"unknown kind {kind!r}; expected one of {sorted(CLASSES)}")
    if image_format not in ("jpg", "png"):
        raise ValueError(f"image_format must be 'jpg' or 'png', got {image_format!r}")
    out = Path(out)
    counts = {"train": train, "val": val, "test": test}
    tasks = []
    for split, n in counts.items():
        if n <= 0 and split == "test":
            continue
        for sub in ("images", "labels", "depth", "gt", "labels_amodal"):
            if sub != "labels_amodal" or segments:
                (out / sub / split).mkdir(parents=True, exist_ok=True)
            if (out / sub / split).is_dir():  # box labels must not sit beside stale polygons
                _remove_stale(out / sub / split)
        (out / "annotations" / f"instances_{split}.json").unlink(missing_ok=True)
        tasks += [(out, split, i, imgsz, seed, kind, image_format, segments) for i in range(n)]
    workers = min(os.cpu_count() or 1, 8) if workers is None else workers
    if workers > 1 and len(tasks) > 1:
        with get_context("fork").Pool(workers) as pool:
            results = list(pool.imap_unordered(_write_one, tasks, chunksize=8))
    else:
        results = [_write_one(t) for t in tasks]
    meta = {"kind": kind, "seed": seed, "imgsz": imgsz, "revision": GENERATOR_REVISION}
    if segments:
        (out / "annotations").mkdir(exist_ok=True)
        meta["seg_revision"] = SEG_REVISION
        for split in counts:
            frames = [c for _, _, c in sorted((r for r in results if r[0] == split), key=_index)]
            if frames:
                _write_coco(out / "annotations" / f"instances_{split}.json", frames, kind, meta)
    cam = camera_for_size(imgsz)
    (out / "camera.json").write_text(json.dumps(cam.to_dict(), indent=2))
    # No ``path`` key: the root is the YAML's folder for fruitnet and for Ultralytics alike
    # (Ultralytics resolves a relative ``path`` against its datasets dir, not the YAML).
    data = {"train": "images/train", "val": "images/val"}
    if test > 0:
        data["test"] = "images/test"
    data["names"] = dict(enumerate(CLASSES[kind]))
    data["synthetic"] = {
        "kind": kind,
        "seed": seed,
        "imgsz": imgsz,
        "counts": counts,
        "revision": GENERATOR_REVISION,
    }
    if segments:
        data["synthetic"].update(segments=True, seg_revision=SEG_REVISION)
    yaml_path = out / "data.yaml"
    yaml_path.write_text(yaml.safe_dump(data, sort_keys=False))
    return yaml_path
