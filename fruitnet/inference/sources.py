"""Run a :class:`~fruitnet.inference.predictor.Predictor` over an image, a folder or a video.

Writes annotated copies and ``predictions.json`` into an output folder: for images
``{"image": name, "shape": [h, w], "detections": [...]}`` per image (a mask model's detections
carry ``"mask"``, and ``"amodal_mask"``, as COCO RLE), and under ``"skipped"`` the
unreadable images left out; for a video an annotated ``.mp4`` (``cv2.VideoWriter``) and
``{"frame": i, "detections": [...]}`` per frame.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from fruitnet.data.images import find_images, read_image
from fruitnet.errors import ImageError
from fruitnet.inference.predictor import PredictError, Predictor
from fruitnet.plots.masks import draw_masks
from fruitnet.structures.detections import Detections

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm")
PALETTE = ((56, 56, 255), (151, 157, 255), (31, 112, 255), (29, 178, 255), (49, 210, 207))  # BGR


def annotate(image_bgr: np.ndarray, det: Detections) -> np.ndarray:
    """A copy of a BGR image with boxes and ``name score`` labels drawn, and the instance masks
    when ``det`` has them (:func:`fruitnet.plots.masks.draw_masks`: filled visible masks, dashed
    amodal outlines)."""
    thick = max(1, round(sum(image_bgr.shape[:2]) / 600))
    if det.masks is not None and len(det):
        colours = [PALETTE[int(c) % len(PALETTE)] for c in det.classes]
        out = draw_masks(image_bgr, det.masks, colours, amodal_masks=det.amodal_masks,
                         thickness=thick)  # fmt: skip
    else:
        out = image_bgr.copy()
    for (x1, y1, x2, y2), score, cls in zip(det.boxes, det.scores, det.classes):
        colour = PALETTE[int(cls) % len(PALETTE)]
        p1, p2 = (int(x1), int(y1)), (int(x2), int(y2))
        cv2.rectangle(out, p1, p2, colour, thick, cv2.LINE_AA)
        label = f"{det.names.get(int(cls), int(cls))} {score:.2f}"
        scale = 0.4 * thick
        (tw, th), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
        top = max(p1[1], th + 3)
        cv2.rectangle(out, (p1[0], top - th - 3), (p1[0] + tw, top), colour, -1)
        cv2.putText(out, label, (p1[0], top - 2), cv2.FONT_HERSHEY_SIMPLEX, scale,
                    (255, 255, 255), 1, cv2.LINE_AA)  # fmt: skip
    return out


def list_sources(source: str | Path) -> tuple[str, list[Path]]:
    """Classify a source: ``("images", files)`` or ``("video", [file])``.

    Raises:
        PredictError: A missing path.
        FileNotFoundError: A folder without images.
    """
    path = Path(source)
    if not path.exists():
        raise PredictError(f"{path}: source not found")
    if path.is_dir():
        return "images", find_images(path)
    if path.suffix.lower() in VIDEO_SUFFIXES:
        return "video", [path]
    return "images", [path]


def _frames(path: Path) -> Iterator[tuple[np.ndarray, float]]:
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise PredictError(f"{path}: cannot open video")
    fps = cap.get(cv2.CAP_PROP_FPS) or 25.0
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            yield frame, fps
    finally:
        cap.release()


def predict_video(predictor: Predictor, path: Path, out_dir: Path) -> dict[str, Any]:
    """Annotated ``<stem>.mp4`` plus per-frame records."""
    writer, frames = None, []
    target = out_dir / f"{path.stem}.mp4"
    try:
        for i, (frame, fps) in enumerate(_frames(path)):
            det = predictor.predict(frame, bgr=True)
            if writer is None:
                h, w = frame.shape[:2]
                writer = cv2.VideoWriter(str(target), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
            writer.write(annotate(frame, det))
            frames.append({"frame": i, "detections": det.to_records(rle=True)})
    finally:
        if writer is not None:
            writer.release()
    if not frames:
        raise PredictError(f"{path}: no decodable frames")
    return {"video": path.name, "output": target.name, "frames": frames}


def predict_source(
    predictor: Predictor, source: str | Path, out_dir: str | Path, save_images: bool = True
) -> dict[str, Any]:
    """Predict on an image file, a folder of images or a video; write results to ``out_dir``.

    An unreadable image in a folder is skipped: one ``warning:`` line on stderr names it, and
    ``"skipped"`` in the result lists ``{"image": name, "error": reason}`` for each; the rest are
    predicted as usual.

    Returns:
        What was written to ``out_dir/predictions.json``.

    Raises:
        PredictError: An unreadable video, an unreadable image given as the source, or a folder
            none of whose images can be read (one line naming the file); nothing is written then.
    """
    kind, files = list_sources(source)
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise PredictError(
            f"{out_dir}: cannot create the output folder ({err.strerror or err})"
        ) from None
    if kind == "video":
        result = predict_video(predictor, files[0], out_dir)
    else:
        result = _predict_images(predictor, Path(source), files, out_dir, save_images)
    result["names"] = {int(k): v for k, v in predictor.names.items()}
    (out_dir / "predictions.json").write_text(json.dumps(result, indent=1))
    return result


def _predict_images(
    predictor: Predictor, source: Path, files: list[Path], out_dir: Path, save_images: bool
) -> dict[str, Any]:
    records: list[dict[str, Any]] = []
    skipped: list[dict[str, str]] = []
    for f in files:
        try:
            img = read_image(f)
        except ImageError as err:
            if len(files) == 1:
                raise PredictError(str(err)) from None
            skipped.append({"image": f.name, "error": str(err)})
            if records:  # until one image is read, a folder of only bad files is one error
                print(f"warning: skipped {err}", file=sys.stderr)
            continue
        if not records:
            for s in skipped:
                print(f"warning: skipped {s['error']}", file=sys.stderr)
        det = predictor.predict(img, bgr=True)
        if save_images:
            cv2.imwrite(str(out_dir / f"{f.stem}.jpg"), annotate(img, det))
        records.append(
            {"image": f.name, "shape": list(img.shape[:2]), "detections": det.to_records(rle=True)}
        )
    if not records:
        raise PredictError(
            f"{source}: none of the {len(files)} images could be read (first: "
            f"{skipped[0]['error']})"
        )
    return {"images": records, "skipped": skipped}
