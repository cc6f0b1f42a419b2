"""Fruit ripeness from colour (Mei et al., Agriculture 2025, Sect. 5.1) or from class names.

Colour: Mei et al. label a fruit ripe when its mean red value exceeds 128. fruitnet also gives a
hue score in ``[0, 1]``: the circular mean hue of the fruit's saturated pixels (OpenCV hue, 0..180,
doubled to degrees) mapped linearly from green (``unripe_hue``, score 0) to red (hue 0, score 1),
so orange/yellow land in between. Fruit pixels are the mask when given, otherwise the ellipse
inscribed in the box shrunk by ``inner`` (to stay off the background), keeping pixels with
``S, V ≥ min_saturation, min_value`` (leaves' dark shadows and specular highlights drop out).

Classes: a class name containing ``"unripe"`` (or ``"immature"``/``"green"``) gives 0, one
containing ``"ripe"`` (or ``"mature"``) gives 1; anything else gives no class-based value.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np

from fruitnet.harvest.diameter import clip_box
from fruitnet.harvest.inputs import as_uint8_image, check_fields

__all__ = ["RipenessParams", "RipenessResult", "class_ripeness", "colour_ripeness"]


@dataclass
class RipenessParams:
    """Parameters of :func:`colour_ripeness` (NaN, inf and out-of-range values are refused with a
    ``ValueError`` naming the field).

    Attributes:
        red_threshold: Mean R above which the fruit is ripe (Mei et al., Agriculture 2025: 128).
        unripe_hue: OpenCV hue scoring 0 (60 = green).
        inner: Scale of the box-inscribed ellipse used without a mask.
        min_saturation: Pixels below this saturation are ignored for the hue score.
        min_value: Pixels below this value are ignored for the hue score.
        min_pixels: Fewest pixels needed.
    """

    red_threshold: float = 128.0
    unripe_hue: float = 60.0
    inner: float = 0.8
    min_saturation: int = 50
    min_value: int = 50
    min_pixels: int = 10

    def __post_init__(self) -> None:
        check_fields(
            self,
            finite=("red_threshold",),
            positive=("unripe_hue", "inner"),
            integers={"min_saturation": 0, "min_value": 0, "min_pixels": 1},
        )


@dataclass
class RipenessResult:
    """Ripeness of one fruit.

    Attributes:
        mean_rgb: Mean ``(R, G, B)`` of the fruit pixels.
        ripe_red_rule: ``mean R > red_threshold`` (Mei et al., Agriculture 2025).
        hue_score: Hue score in ``[0, 1]`` (1 = red), ``None`` without saturated pixels.
        class_score: 1 / 0 from a ripe / unripe class name, ``None`` otherwise.
        score: ``class_score`` when available, else ``hue_score``.
        valid: True when the colour statistics exist.
        reason: Why something is missing.
    """

    mean_rgb: tuple[float, float, float] | None = None
    ripe_red_rule: bool | None = None
    hue_score: float | None = None
    class_score: float | None = None
    score: float | None = None
    valid: bool = False
    reason: str = ""

    def to_dict(self) -> dict:
        """JSON-ready mapping."""
        return asdict(self)


def class_ripeness(name: str | None) -> float | None:
    """1.0 for a ripe class name, 0.0 for an unripe one, ``None`` when the name says neither
    (or is not a string)."""
    if not name or not isinstance(name, str):
        return None
    n = name.lower()
    if any(word in n for word in ("unripe", "immature", "green")):
        return 0.0
    if "ripe" in n or "mature" in n:
        return 1.0
    return None


def colour_ripeness(
    image: np.ndarray,
    box: np.ndarray,
    mask: np.ndarray | None = None,
    class_name: str | None = None,
    params: RipenessParams | None = None,
) -> RipenessResult:
    """Colour (and class) ripeness of the fruit in ``box`` of an RGB ``image``.

    Args:
        image: ``[H, W, 3]`` RGB frame: uint8; uint16 (full range, scaled to uint8) and float
            (``[0, 1]`` or ``[0, 255]``) are converted, see
            :func:`~fruitnet.harvest.inputs.as_uint8_image`. Grey frames, other dtypes, NaN/inf
            or values out of range give an invalid result with the reason.
        box: ``x1, y1, x2, y2`` in image pixels.
        mask: Optional ``[H, W]`` bool fruit mask (default: the ellipse inscribed in the box).
        class_name: Optional class name (see :func:`class_ripeness`).
        params: Method parameters.

    Returns:
        A :class:`RipenessResult`, invalid with a reason on bad input.
    """
    p = params or RipenessParams()
    out = RipenessResult(class_score=class_ripeness(class_name))
    out.score = out.class_score
    image, why = as_uint8_image(image, rgb=True)
    if image is None:
        out.reason = f"ripeness needs an RGB image: {why}"
        return out
    b, why = clip_box(box, image.shape)
    if b is None:
        out.reason = why
        return out
    if mask is not None and np.shape(mask)[:2] != image.shape[:2]:
        out.reason = f"mask shape {np.shape(mask)} does not match the image {image.shape[:2]}"
        return out
    h, w = image.shape[:2]
    x1, y1 = int(max(np.floor(b[0]), 0)), int(max(np.floor(b[1]), 0))
    x2, y2 = int(min(np.ceil(b[2]), w)), int(min(np.ceil(b[3]), h))
    roi = image[y1:y2, x1:x2]
    if mask is not None:
        region = np.asarray(mask, bool)[y1:y2, x1:x2]
    else:
        yy, xx = np.ogrid[y1:y2, x1:x2]
        cx, cy = (b[0] + b[2]) / 2 - 0.5, (b[1] + b[3]) / 2 - 0.5
        ax, ay = p.inner * (b[2] - b[0]) / 2, p.inner * (b[3] - b[1]) / 2
        region = ((xx - cx) / ax) ** 2 + ((yy - cy) / ay) ** 2 <= 1
    if region.sum() < p.min_pixels:
        out.reason = "too few fruit pixels for colour ripeness"
        return out
    pixels = roi[region].astype(np.float64)
    out.mean_rgb = tuple(float(v) for v in pixels.mean(0))
    out.ripe_red_rule = bool(out.mean_rgb[0] > p.red_threshold)
    out.valid = True
    hsv = cv2.cvtColor(np.ascontiguousarray(roi), cv2.COLOR_RGB2HSV)[region]
    keep = (hsv[:, 1] >= p.min_saturation) & (hsv[:, 2] >= p.min_value)
    if keep.sum() < p.min_pixels:
        out.reason = "too few saturated pixels for the hue score"
    else:
        angle = np.radians(hsv[keep, 0].astype(np.float64) * 2.0)
        mean_hue = np.degrees(np.arctan2(np.sin(angle).mean(), np.cos(angle).mean())) / 2.0
        out.hue_score = float(np.clip(1.0 - abs(mean_hue) / p.unripe_hue, 0.0, 1.0))
    if out.score is None:
        out.score = out.hue_score
    return out
