"""Training augmentation built on albumentations, configured by Ultralytics-style hyper-parameters.

Order, as Ultralytics applies it: (mosaic of 4 on a 2s×2s canvas | letterbox to s×s) → random
affine (degrees, translate, scale, shear; on the mosaic canvas followed by a centre crop to s×s)
→ flips → HSV gains → the papers' photometric set (Gaussian noise, salt-and-pepper, blur, CLAHE,
brightness/contrast: Zhuang et al., Horticulturae 2026; Zhu et al., Biomimetics 2024), each with
its own probability, 0 = off.

Boxes travel as pixel ``x1, y1, x2, y2`` (albumentations ``pascal_voc``) with an index label so
that instance masks can follow them; boxes are clipped to the image and dropped when less than
10% of their area or 2 px of width/height remains (Ultralytics' box_candidates).
"""

from __future__ import annotations

import os
import random
from typing import Any

import cv2
import numpy as np

from fruitnet.config import defaults
from fruitnet.data.letterbox import PAD_VALUE


def _import_albumentations():
    """albumentations asks PyPI for a newer version at import unless NO_ALBUMENTATIONS_UPDATE is
    set; robots and CI run offline. The variable is set for the import only and then restored,
    so importing fruitnet leaves the environment as it was."""
    previous = os.environ.get("NO_ALBUMENTATIONS_UPDATE")
    os.environ["NO_ALBUMENTATIONS_UPDATE"] = "1"
    try:
        import albumentations
    finally:
        if previous is None:
            del os.environ["NO_ALBUMENTATIONS_UPDATE"]
        else:
            os.environ["NO_ALBUMENTATIONS_UPDATE"] = previous
    return albumentations


A = _import_albumentations()

#: The ``augment`` section of ``configs/defaults.yaml``: Ultralytics' defaults plus the papers'
#: photometric set (probabilities, 0 = off; see ``docs/papers.md``).
DEFAULT_AUGMENT: dict[str, float] = defaults("augment")


class HSVGain(A.ImageOnlyTransform):
    """Ultralytics HSV jitter: random gains ``1 ± (h, s, v)`` applied through look-up tables.

    Hue is multiplied modulo 180 (OpenCV's 8-bit hue range); saturation and value are clipped.
    Input and output are uint8 RGB.
    """

    def __init__(
        self, hgain: float = 0.015, sgain: float = 0.7, vgain: float = 0.4, p: float = 1.0
    ) -> None:
        super().__init__(p=p)
        self.gains = np.array([hgain, sgain, vgain], np.float64)

    def get_params(self) -> dict[str, Any]:
        return {"r": self.random_generator.uniform(-1, 1, 3) * self.gains + 1}

    def apply(self, img: np.ndarray, r: np.ndarray, **params: Any) -> np.ndarray:
        hue, sat, val = cv2.split(cv2.cvtColor(img, cv2.COLOR_RGB2HSV))
        x = np.arange(256, dtype=np.float64)
        lut_h = ((x * r[0]) % 180).astype(np.uint8)
        lut_s = np.clip(x * r[1], 0, 255).astype(np.uint8)
        lut_v = np.clip(x * r[2], 0, 255).astype(np.uint8)
        hsv = cv2.merge((cv2.LUT(hue, lut_h), cv2.LUT(sat, lut_s), cv2.LUT(val, lut_v)))
        return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)

    def get_transform_init_args_names(self) -> tuple[str, ...]:
        return ()


def merge_augment(augment: dict | None) -> dict[str, float]:
    """``DEFAULT_AUGMENT`` updated by ``augment``; unknown keys raise ``ValueError``."""
    hyp = dict(DEFAULT_AUGMENT)
    for key, value in (augment or {}).items():
        if key not in hyp:
            raise ValueError(f"unknown augmentation key {key!r}; known: {sorted(hyp)}")
        hyp[key] = float(value)
    return hyp


def _bbox_params() -> A.BboxParams:
    return A.BboxParams(
        format="pascal_voc",
        label_fields=["idx"],
        min_visibility=0.1,
        min_width=2,
        min_height=2,
        clip=True,
        filter_invalid_bboxes=True,
    )


def _affine(hyp: dict, translate: float) -> A.BasicTransform:
    return A.Affine(
        scale=(1 - hyp["scale"], 1 + hyp["scale"]),
        translate_percent=(-translate, translate),
        rotate=(-hyp["degrees"], hyp["degrees"]),
        shear=(-hyp["shear"], hyp["shear"]),
        border_mode=cv2.BORDER_CONSTANT,
        fill=PAD_VALUE,
        fill_mask=0,
        keep_ratio=True,  # one isotropic scale, as Ultralytics (a tuple alone samples x and y)
        p=1.0,
    )


def photometric_transforms(hyp: dict) -> list[A.BasicTransform]:
    """HSV gains and the papers' photometric set; a probability of 0 leaves a transform out."""
    out: list[A.BasicTransform] = []
    if hyp["hsv_h"] or hyp["hsv_s"] or hyp["hsv_v"]:
        out.append(HSVGain(hyp["hsv_h"], hyp["hsv_s"], hyp["hsv_v"], p=1.0))
    if hyp["brightness_contrast"]:
        out.append(A.RandomBrightnessContrast(0.2, 0.2, p=hyp["brightness_contrast"]))
    if hyp["clahe"]:
        out.append(A.CLAHE(clip_limit=(1.0, 3.0), tile_grid_size=(8, 8), p=hyp["clahe"]))
    if hyp["blur"]:
        out.append(A.GaussianBlur(blur_limit=(3, 7), sigma_limit=(0.5, 2.0), p=hyp["blur"]))
    if hyp["gaussian_noise"]:
        out.append(A.GaussNoise(std_range=(0.02, 0.08), p=hyp["gaussian_noise"]))
    if hyp["salt_pepper"]:
        out.append(A.SaltAndPepper(amount=(0.005, 0.02), p=hyp["salt_pepper"]))
    return out


def geometric_transforms(hyp: dict, size: int, mosaic: bool) -> list[A.BasicTransform]:
    """Random affine (+ centre crop of the 2s mosaic canvas) and flips."""
    out: list[A.BasicTransform] = []
    geometric = hyp["degrees"] or hyp["translate"] or hyp["scale"] or hyp["shear"]
    if mosaic:
        # The canvas is 2s wide: a translation of t·s is t/2 of the canvas.
        out.append(_affine(hyp, hyp["translate"] / 2))
        out.append(A.CenterCrop(size, size, p=1.0))
    elif geometric:
        out.append(_affine(hyp, hyp["translate"]))
    if hyp["fliplr"]:
        out.append(A.HorizontalFlip(p=hyp["fliplr"]))
    if hyp["flipud"]:
        out.append(A.VerticalFlip(p=hyp["flipud"]))
    return out


def build_transform(hyp: dict, size: int, mosaic: bool, photometric: bool = True) -> A.Compose:
    """The albumentations pipeline applied after mosaic/letterbox.

    Args:
        hyp: Merged hyper-parameters (:func:`merge_augment`).
        size: Network input size s (square).
        mosaic: Whether the input is a 2s×2s mosaic canvas.
        photometric: Include HSV and the photometric set.

    Returns:
        A Compose taking ``image``, ``bboxes`` (pixel xyxy), ``idx`` and optional ``masks``.
    """
    steps = geometric_transforms(hyp, size, mosaic)
    geometric = bool(steps)
    if photometric:
        steps += photometric_transforms(hyp)
    return A.Compose(steps, bbox_params=_bbox_params() if geometric else None)


def moves_boxes(transform: A.Compose) -> bool:
    """Whether a pipeline from :func:`build_transform` has geometric steps (takes ``bboxes``)."""
    return "bboxes" in transform.processors


def reseed(transform: A.BaseCompose | A.BasicTransform, rng: np.random.Generator) -> None:
    """Give the pipeline and each of its transforms its own seed drawn from ``rng``.

    ``Compose.set_random_seed`` hands one seed to every child, which would make e.g. the two
    flips draw the same random number; seeding each child separately keeps them independent.
    """
    seed = int(rng.integers(2**31))
    transform.random_generator = np.random.default_rng(seed)
    transform.py_random = random.Random(seed)
    for child in getattr(transform, "transforms", []):
        reseed(child, rng)
