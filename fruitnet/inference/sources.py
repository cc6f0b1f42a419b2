"""Run a :class:`~fruitnet.inference.predictor.Predictor` over an image, a folder or a video.

Writes annotated copies and ``predictions.json`` into an output folder: for images
``{"image": name, "shape": [h, w], "detections": [...]}`` per image; for a video an annotated
``.mp4`` (``cv2.VideoWriter``) and ``{"frame": i, "detections": [...]}`` per frame.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from fruitnet.data.images import find_images, read_image
from fruitnet.inference.predictor import PredictError, Predictor
from fruitnet.structures.detections import Detections

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm")
PALETTE = ((56, 56, 255), (151, 157, 255), (31, 112, 255), (29, 178, 255), (49, 210, 207))  # BGR


def annotate(image_bgr: np.ndarray, det: Detections) -> np.ndarray:
    """A copy of a BGR image with boxes and ``name score`` labels drawn."""
    out = image_bgr.copy()
    thick = max(1, round(sum(out.shape[:2]) / 600))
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
            frames.append({"frame": i, "detections": det.to_records()})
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

    Returns:
        What was written to ``out_dir/predictions.json``.

    Raises:
        PredictError: An unreadable image or video (one-line message naming the file).
    """
    kind, files = list_sources(source)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if kind == "video":
        result = predict_video(predictor, files[0], out_dir)
    else:
        records = []
        for f in files:
            img = read_image(f)
            det = predictor.predict(img, bgr=True)
            if save_images:
                cv2.imwrite(str(out_dir / f"{f.stem}.jpg"), annotate(img, det))
            records.append(
                {"image": f.name, "shape": list(img.shape[:2]), "detections": det.to_records()}
            )
        result = {"images": records}
    result["names"] = {int(k): v for k, v in predictor.names.items()}
    (out_dir / "predictions.json").write_text(json.dumps(result, indent=1))
    return result
