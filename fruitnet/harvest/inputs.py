"""Input checks shared by the harvest post-processors: frames to uint8, finite numbers.

A robot acts on what the harvest functions return, so each of them returns finite numbers or
says why it cannot (an invalid result with a reason), and the constructors of their inputs
(parameters, intrinsics, transforms) refuse NaN and infinity with a ``ValueError`` naming the
field. These helpers keep each of those checks to one line; they cost a dtype test or an
``np.isfinite`` over a few numbers.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

__all__ = ["as_uint8_image", "check_fields", "drop_non_finite", "is_finite"]

_RANGES = "[0, 1] or [0, 255]"


def as_uint8_image(image: np.ndarray, rgb: bool = False) -> tuple[np.ndarray | None, str]:
    """A frame as uint8 for OpenCV, or ``(None, reason)`` when it cannot be read as one.

    Conversions: uint8 is returned as is (no copy); uint16 is read as full-range 16-bit
    (65535 = white) and scaled by ``1 / 257`` (rounded); a float image must be finite and lie in
    ``[0, 1]`` (scaled by 255; any image whose maximum is at most 1 is read this way) or
    ``[0, 255]`` (kept), then rounded. Other dtypes (bool, signed integers, ...) are refused.

    Args:
        image: ``[H, W, 3]`` RGB frame, or ``[H, W]`` grey.
        rgb: Refuse grey frames.

    Returns:
        ``(uint8 image, "")`` or ``(None, reason)``.
    """
    img = np.asarray(image)
    grey_ok = "" if rgb else " or [H, W] grey"
    if not (img.ndim == 3 and img.shape[2] == 3) and not (img.ndim == 2 and not rgb):
        return None, f"image shape {img.shape}: expected [H, W, 3] RGB{grey_ok}"
    if img.dtype == np.uint8:
        return img, ""
    if img.dtype == np.uint16:
        return ((img.astype(np.uint32) + 128) // 257).astype(np.uint8), ""
    if not np.issubdtype(img.dtype, np.floating):
        return None, (
            f"image dtype {img.dtype} is not supported: use uint8, uint16 or float in {_RANGES}"
        )
    if img.size == 0:
        return img.astype(np.uint8), ""
    if not np.isfinite(img).all():
        return None, "image holds NaN or inf values (not finite)"
    lo, hi = float(img.min()), float(img.max())
    if lo < 0 or hi > 255:
        return None, f"float image values must lie in {_RANGES}, found {lo:g} .. {hi:g}"
    scale = 255.0 if hi <= 1.0 else 1.0
    return np.rint(img.astype(np.float64) * scale).astype(np.uint8), ""


def is_finite(value) -> bool:
    """True when ``value`` (a number or an array-like of numbers) holds no NaN or infinity."""
    if isinstance(value, (float, int)):  # the common case, 50x faster than numpy
        return math.isfinite(value)
    if isinstance(value, (tuple, list)) and all(isinstance(v, (float, int)) for v in value):
        return all(math.isfinite(v) for v in value)
    try:
        return bool(np.isfinite(np.asarray(value, np.float64)).all())
    except (TypeError, ValueError):
        return False


def _numbers(value) -> list[float]:
    """The numbers of a scalar or a (nested) sequence, flattened."""
    if isinstance(value, (tuple, list)):
        return [x for v in value for x in _numbers(v)]
    return [float(value)]


def drop_non_finite(obj, names: Iterable[str]) -> list[str]:
    """Set every attribute of ``names`` holding a non-finite number to ``None``.

    Returns:
        The names that were dropped (for the result's reason).
    """
    dropped = []
    for name in names:
        value = getattr(obj, name)
        if value is not None and not isinstance(value, (bool, str)) and not is_finite(value):
            setattr(obj, name, None)
            dropped.append(name)
    return dropped


def check_fields(
    obj,
    finite: Iterable[str] = (),
    positive: Iterable[str] = (),
    non_negative: Iterable[str] = (),
    unit: Iterable[str] = (),
    integers: dict[str, int] | None = None,
) -> None:
    """Validate numeric dataclass fields in ``__post_init__``.

    Args:
        obj: The dataclass instance; errors name its class and the field.
        finite: Fields that must be finite (scalars or tuples; ``None`` passes).
        positive: Finite and ``> 0``.
        non_negative: Finite and ``>= 0``.
        unit: Finite and within ``[0, 1]``.
        integers: Field → smallest allowed value, for integer fields.

    Raises:
        ValueError: naming the class, the field, what it must be and the value given.
    """
    owner = type(obj).__name__
    rules = [
        (finite, "a finite number", lambda v: True),
        (positive, "a finite number > 0", lambda v: v > 0),
        (non_negative, "a finite number >= 0", lambda v: v >= 0),
        (unit, "a finite number in [0, 1]", lambda v: 0 <= v <= 1),
    ]
    for names, what, ok in rules:
        for name in names:
            value = getattr(obj, name)
            if value is None:
                continue
            try:
                values = _numbers(value)
            except (TypeError, ValueError):
                values = [math.nan]
            if not all(math.isfinite(v) and ok(v) for v in values):
                raise ValueError(f"{owner}: {name} must be {what}, got {value!r}")
    for name, low in (integers or {}).items():
        value = getattr(obj, name)
        if not (is_integer(value) and value >= low):
            raise ValueError(f"{owner}: {name} must be an integer >= {low}, got {value!r}")


def is_integer(value) -> bool:
    """True for an integer, or a finite float with an integral value (e.g. ``640.0`` from JSON)."""
    if isinstance(value, (bool, np.bool_)):
        return False
    if isinstance(value, (int, np.integer)):
        return True
    try:
        v = float(value)
    except (TypeError, ValueError):
        return False
    return math.isfinite(v) and v == int(v)
