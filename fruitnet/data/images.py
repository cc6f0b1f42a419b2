"""Image files: which suffixes count as images, listing them, and decoding one with a clear error.

The one list of image suffixes; dataset splits, prediction sources, INT8 calibration folders and
the harvest analysis all list and read images through these functions.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from fruitnet.errors import ImageError

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")


def is_image(path: str | os.PathLike) -> bool:
    """True when the file name ends in one of :data:`IMAGE_SUFFIXES` (any case)."""
    return Path(path).suffix.lower() in IMAGE_SUFFIXES


def folder_images(folder: str | os.PathLike, recursive: bool = True) -> list[Path]:
    """Image files in ``folder`` (and its sub-folders when ``recursive``), sorted; may be empty."""
    folder = Path(folder)
    entries = folder.rglob("*") if recursive else folder.iterdir()
    return sorted(p for p in entries if is_image(p) and p.is_file())


def find_images(
    source: str | os.PathLike, *, recursive: bool = False, limit: int | None = None
) -> list[Path]:
    """An image file as ``[source]``, or the images of a folder (:func:`folder_images`).

    Args:
        source: A file or a folder.
        recursive: Also list sub-folders.
        limit: Keep the first ``limit`` files (sorted by path).

    Raises:
        FileNotFoundError: ``source`` does not exist, or the folder holds no image.
    """
    path = Path(source)
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise FileNotFoundError(f"{path}: not found")
    files = folder_images(path, recursive)
    if not files:
        raise FileNotFoundError(f"{path}: no images ({', '.join(IMAGE_SUFFIXES)}) in folder")
    return files[:limit] if limit else files


def read_image(path: str | os.PathLike, rgb: bool = False) -> np.ndarray:
    """Decode an image file to a uint8 ``[H, W, 3]`` array, BGR (as OpenCV) or ``rgb``.

    Raises:
        ImageError: A missing file, or one that is not a decodable image.
    """
    path = Path(path)
    if not path.is_file():
        raise ImageError(f"{path}: image not found")
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ImageError(f"{path}: cannot decode image (not an image file or corrupt)")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB) if rgb else img
