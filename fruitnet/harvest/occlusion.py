"""Occlusion rate of a fruit (Zhang et al., Sensors 2026, Sect. 2.1.2) and its fusion weights.

Both estimates compare what is visible with a *reference disc*, the fruit's full (amodal) extent:
one passed in, else circles :func:`fruitnet.harvest.diameter.estimate_diameter` fits: with a
mask, the element-wise median of the fits on its contour, on the image edges along its contour
and on the image edges alone (``OcclusionParams.circle="median"``; a predicted mask's outline is
a pixel or two off, image edges hold texture and neighbours, and the two rarely fail on the same
fruit), without one the image-edge fit; when no circle can be fitted, the minimum enclosing
circle of the fruit pixels. Disc pixels are those of the image whose centres lie inside the
circle.

Colour estimate (the paper's eq. 1, ``ρ = min(1, 1 - k P_f / P_circle + α_r1)``): ``P_f`` is the
number of fruit-coloured disc pixels (HSV inside ``hue_ranges`` with ``S, V`` in range; OpenCV hue
is 0..180), ``P_circle`` the disc's pixel count::

    ρ_colour = clip(1 - k · P_f / P_circle + α_r1, 0, 1)

Mask estimate (the paper's eq. 2, ``ρ = p0 / (p0 + p1) + α_r2``): ``p1`` counts disc pixels inside
the instance mask, ``p0`` disc pixels outside it. The paper's deviation factor starts at 0.1, falls
as ρ grows and turns negative above a threshold; fruitnet reads it as linear in ρ::

    ρ_raw  = p0 / (p0 + p1)
    ρ_mask = clip(ρ_raw + α_r2 · (pivot - ρ_raw), 0, 1)      (paper: α_r2 = 0.1, pivot = 0.6)

The paper counts against the box, whose corners are never fruit, and leans on ``α_r2`` to correct
the result; counting against the disc makes ``ρ_raw`` the occlusion rate itself, so the default
here is ``α_r2 = 0`` (set 0.1 for the paper's behaviour). Each estimate and the fused value
below ``negligible`` (6 %) become ``negligible_value`` (0.1 %), as in the paper. Fused:
``w_c ρ_colour + w_m ρ_mask`` (0.6 / 0.4), or whichever estimate exists;
:func:`calibrate_occlusion` grid-searches ``w_c`` like the paper.

Amodal estimates: a segmentation model that also predicts the fruit's full (amodal) extent gives
the occlusion rate without any reference circle (:func:`amodal_occlusion`)::

    ρ_amodal = 1 - |visible ∩ amodal| / |amodal|

and it tells which stretches of the visible outline are the fruit's own edge (on the amodal
mask's boundary) and which an occluder cuts (inside it): the reference disc's fits then use only
the former (``estimate_diameter(amodal=...)``, :func:`~fruitnet.harvest.edges.confirmed_edges`)
and the mask estimate becomes ``ρ_mask`` against that disc. A predicted amodal mask's own outline
is guessed behind the occluder and its area errs by several per cent even on unhidden fruit,
where the visible and amodal masks should coincide; the disc's outline comes from the visible
mask and the image. So with an amodal mask the value to act on is, by default, this
amodal-confirmed disc estimate (``OcclusionParams.amodal_value="disc"``, source
``"amodal_disc"``), or ``ρ_amodal`` with ``amodal_value="ratio"`` (source ``"amodal"``).

The value a caller acts on (``OcclusionResult.value``, its ``source``) is one of those amodal
estimates when there is an amodal mask, else the mask estimate when there is a visible mask (the
colour rule is a box-only fallback: it needs the variety's ``hue_ranges`` and cannot see a fruit
hidden by another fruit; ``fuse_mask=True`` reports the paper's fusion instead), else the colour
estimate. With a mask the reference disc always exists (at worst the circle inscribed in the
box), so every fruit with a mask gets a value whatever its colour.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace

import cv2
import numpy as np

from fruitnet.harvest.diameter import DiameterParams, clip_box, estimate_diameter
from fruitnet.harvest.inputs import as_uint8_image, check_fields, is_finite

__all__ = [
    "OcclusionCalibration",
    "OcclusionParams",
    "OcclusionResult",
    "amodal_occlusion",
    "calibrate_occlusion",
    "enclosing_circle",
    "fruit_colour_mask",
    "fuse_occlusion",
    "occlusion_rate",
]

RED_HUES = ((0, 15), (165, 180))
CIRCLES = ("median", "fit", "enclosing")
AMODAL_VALUES = ("disc", "ratio")
# circle sources of the "median" reference disc: the mask's contour, the image edges it guides,
# the image edges alone (see DiameterParams.source)
MEDIAN_SOURCES = ("mask", "guided", "edges")


@dataclass
class OcclusionParams:
    """Parameters of :func:`occlusion_rate` (NaN, inf and out-of-range values are refused with a
    ``ValueError`` naming the field).

    Attributes:
        hue_ranges: Fruit hue intervals (OpenCV hue 0..180, inclusive); red by default, e.g.
            ``((20, 40),)`` for yellow or ``((35, 85),)`` for green fruit.
        s_range: Saturation interval.
        v_range: Value interval.
        k: Colour correction coefficient ``k``.
        alpha_r1: Colour correction offset ``α_r1``.
        alpha_r2: Mask deviation factor ``α_r2`` at ρ = 0 (Zhang et al.: 0.1).
        pivot: Occlusion rate at which the mask deviation factor changes sign (Zhang et al.: 0.6).
        weights: Fusion weights ``(w_colour, w_mask)``.
        negligible: Estimates below this are set to ``negligible_value``.
        negligible_value: See ``negligible``.
        circle: Reference disc when none is given: ``"median"`` (with a mask, the
            element-wise median of the circles fitted on the mask's contour, on the image
            edges along it and on the image edges alone, whichever are valid; without one, as
            ``"fit"``), ``"fit"`` (RANSAC circle on the mask contour when a mask is given, else
            on the image edges) or ``"enclosing"``; each falls back to the enclosing circle.
        diameter: Parameters of the circle fit.
        fuse_mask: With a visible mask (and no amodal mask), report the fused colour/mask
            value (Zhang et al.) as ``value`` instead of the mask estimate alone.
        amodal_value: With an amodal mask, the ``value``: ``"disc"`` (the visible mask against
            the reference disc fitted on the outline the amodal mask confirms, source
            ``"amodal_disc"``) or ``"ratio"`` (``1 - |visible ∩ amodal| / |amodal|``, source
            ``"amodal"``). See the module docstring.
    """

    hue_ranges: tuple[tuple[int, int], ...] = RED_HUES
    s_range: tuple[int, int] = (50, 255)
    v_range: tuple[int, int] = (50, 255)
    k: float = 1.0
    alpha_r1: float = 0.0
    alpha_r2: float = 0.0
    pivot: float = 0.6
    weights: tuple[float, float] = (0.6, 0.4)
    negligible: float = 0.06
    negligible_value: float = 0.001
    circle: str = "median"
    diameter: DiameterParams | None = None
    fuse_mask: bool = False
    amodal_value: str = "disc"

    def __post_init__(self) -> None:
        check_fields(
            self,
            finite=("k", "alpha_r1", "alpha_r2", "hue_ranges", "s_range", "v_range"),
            non_negative=("weights",),
            unit=("pivot", "negligible", "negligible_value"),
        )
        if len(self.weights) != 2 or not sum(self.weights) > 0:
            raise ValueError(
                f"OcclusionParams: weights must be two numbers >= 0 with a positive sum, "
                f"got {self.weights}"
            )
        if self.circle not in CIRCLES:
            raise ValueError(
                f"OcclusionParams.circle must be one of {CIRCLES}, got {self.circle!r}"
            )
        if self.amodal_value not in AMODAL_VALUES:
            raise ValueError(
                f"OcclusionParams.amodal_value must be one of {AMODAL_VALUES}, "
                f"got {self.amodal_value!r}"
            )


@dataclass
class OcclusionResult:
    """Occlusion estimates of one fruit.

    Attributes:
        colour: Colour/circle estimate (``None`` if unavailable).
        mask: Mask-statistics estimate (``None`` without a mask).
        fused: Fused colour/mask value (``None`` if neither estimate exists).
        amodal: ``1 - |visible ∩ amodal| / |amodal|`` (``None`` without both masks).
        value: The estimate to act on (see the module docstring).
        source: Which estimate ``value`` is: ``"amodal_disc"`` (``mask`` against a disc fitted
            on the outline the amodal mask confirms), ``"amodal"``, ``"mask"``, ``"fused"`` or
            ``"colour"`` (empty when there is none).
        circle: Reference disc ``(cx, cy, r)`` in image pixels.
        circle_source: ``"given"``, ``"median_of_<n>"`` (of ``n`` valid fits),
            ``"mask_fit"``, ``"fit"`` (image edges), ``"enclosing"`` or ``"box"`` (inscribed in
            the box: an empty mask).
        valid: True when ``value`` is set.
        reason: Why an estimate is missing (empty when both are present or not asked).
    """

    colour: float | None = None
    mask: float | None = None
    fused: float | None = None
    amodal: float | None = None
    value: float | None = None
    source: str = ""
    circle: tuple[float, float, float] | None = None
    circle_source: str = ""
    valid: bool = False
    reason: str = ""

    def to_dict(self) -> dict:
        """JSON-ready mapping."""
        return asdict(self)


def fruit_colour_mask(rgb: np.ndarray, params: OcclusionParams | None = None) -> np.ndarray:
    """Bool mask of fruit-coloured pixels (HSV thresholds of ``params``) of an RGB image.

    Raises:
        ValueError: when ``rgb`` cannot be read as an RGB frame (see
            :func:`~fruitnet.harvest.inputs.as_uint8_image`).
    """
    p = params or OcclusionParams()
    rgb, why = as_uint8_image(rgb, rgb=True)
    if rgb is None:
        raise ValueError(f"fruit_colour_mask: {why}")
    hsv = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2HSV)
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    keep = (s >= p.s_range[0]) & (s <= p.s_range[1]) & (v >= p.v_range[0]) & (v <= p.v_range[1])
    hue = np.zeros(h.shape, bool)
    for lo, hi in p.hue_ranges:
        hue |= (h >= lo) & (h <= hi)
    return keep & hue


def _negligible(value: float, p: OcclusionParams) -> float:
    return p.negligible_value if value < p.negligible else value


def fuse_occlusion(
    colour: float | None, mask: float | None, weights: tuple[float, float] = (0.6, 0.4)
) -> float | None:
    """Weighted fusion ``w_c colour + w_m mask`` (weights normalised); a lone estimate passes."""
    if colour is None:
        return mask
    if mask is None:
        return colour
    wc, wm = weights
    return float((wc * colour + wm * mask) / (wc + wm))


def amodal_occlusion(visible: np.ndarray, amodal: np.ndarray) -> float | None:
    """``1 - |visible ∩ amodal| / |amodal|`` of two bool masks of one shape (``None`` when
    ``amodal`` is empty). Visible pixels outside the amodal mask (a prediction may leave some)
    do not count as visible."""
    a = np.asarray(amodal, bool)
    area = int(a.sum())
    if area == 0:
        return None
    return float(1.0 - np.count_nonzero(np.asarray(visible, bool) & a) / area)


def _choose(result: OcclusionResult, has_mask: bool, p: OcclusionParams) -> None:
    """Fill ``value``/``source``/``valid`` from the estimates (see the module docstring)."""
    # the disc was fitted on the visible outline the amodal mask confirms (not given, and not
    # the enclosing circle of a mask no circle could be fitted on)
    fitted = result.circle_source.startswith("median_of_") or result.circle_source == "mask_fit"
    use_disc = fitted and result.mask is not None and p.amodal_value == "disc"
    if result.amodal is not None and use_disc:
        result.value, result.source = result.mask, "amodal_disc"
    elif result.amodal is not None:
        result.value, result.source = result.amodal, "amodal"
    elif has_mask and result.mask is not None and not (p.fuse_mask and result.colour is not None):
        result.value, result.source = result.mask, "mask"
    elif result.fused is not None:
        result.value = result.fused
        result.source = "colour" if result.mask is None else "fused"
    result.valid = result.value is not None


def occlusion_rate(
    image: np.ndarray,
    box: np.ndarray,
    mask: np.ndarray | None = None,
    params: OcclusionParams | None = None,
    circle: tuple[float, float, float] | None = None,
    amodal: np.ndarray | None = None,
    cache: dict | None = None,
) -> OcclusionResult:
    """Colour, mask and fused occlusion rates of the fruit in ``box``.

    Args:
        image: ``[H, W, 3]`` RGB frame: uint8; uint16 (full range, scaled to uint8) and float
            (``[0, 1]`` or ``[0, 255]``) are converted, see
            :func:`~fruitnet.harvest.inputs.as_uint8_image`. Grey frames, other dtypes, NaN/inf
            or values out of range give an invalid result with the reason.
        box: ``x1, y1, x2, y2`` in image pixels.
        mask: Optional ``[H, W]`` bool visible-instance mask of this fruit.
        params: Method parameters.
        circle: Optional reference disc ``(cx, cy, r)`` (e.g. from a diameter result).
        amodal: Optional ``[H, W]`` bool amodal (full-extent) mask of this fruit; with ``mask``
            it gives :attr:`OcclusionResult.amodal` and selects the outline the reference disc
            is fitted on (unless ``circle`` is given); the ``value`` is then one of the two
            (``params.amodal_value``).
        cache: Optional dict shared with the :func:`~fruitnet.harvest.diameter.estimate_diameter`
            calls already made on this fruit (same ``image``, ``mask`` and ``amodal``): a
            reference-disc fit they already made is reused, not repeated.

    Returns:
        An :class:`OcclusionResult` (invalid with a reason on bad input); its rates lie in
        ``[0, 1]``.
    """
    p = params or OcclusionParams()
    image, why = as_uint8_image(image, rgb=True)
    if image is None:
        return OcclusionResult(reason=f"occlusion needs an RGB image: {why}")
    b, why = clip_box(box, image.shape)
    if b is None:
        return OcclusionResult(reason=why)
    for name, m in (("mask", mask), ("amodal mask", amodal)):
        if m is not None and np.asarray(m).shape[:2] != image.shape[:2]:
            return OcclusionResult(
                reason=f"{name} shape {np.asarray(m).shape} does not match the image "
                f"{image.shape[:2]}"
            )
    h, w = image.shape[:2]
    x1, y1 = int(max(np.floor(b[0]), 0)), int(max(np.floor(b[1]), 0))
    x2, y2 = int(min(np.ceil(b[2]), w)), int(min(np.ceil(b[3]), h))
    colour_px = fruit_colour_mask(image[y1:y2, x1:x2], p)
    source = "given"
    if circle is None:
        circle, source = _reference_circle(
            image, b, colour_px, (x1, y1), mask, p, amodal, {} if cache is None else cache
        )
    if circle is None:
        return OcclusionResult(reason="no reference circle: no fruit edge or colour pixels")
    if np.size(circle) != 3 or not (is_finite(circle) and circle[2] > 0):
        return OcclusionResult(
            reason=f"invalid reference circle {circle}: need finite cx, cy, r > 0"
        )
    cx, cy, r = map(float, circle)
    # disc pixels, on the box ∪ disc window so both counts use one grid
    wx1, wy1 = int(max(np.floor(min(cx - r, x1)), 0)), int(max(np.floor(min(cy - r, y1)), 0))
    wx2, wy2 = int(min(np.ceil(max(cx + r, x2)) + 1, w)), int(min(np.ceil(max(cy + r, y2)) + 1, h))
    yy, xx = np.ogrid[wy1:wy2, wx1:wx2]
    disc = (xx - cx) ** 2 + (yy - cy) ** 2 <= r * r
    area = int(disc.sum())
    result = OcclusionResult(circle=(cx, cy, r), circle_source=source)
    if area == 0:
        result.reason = "reference circle lies outside the image"
        return result
    reasons = []
    fruit = fruit_colour_mask(image[wy1:wy2, wx1:wx2], p) & disc
    n_fruit = int(fruit.sum())
    if n_fruit == 0:
        reasons.append("no fruit-coloured pixels in the disc (check hue_ranges)")
    else:
        rho = 1.0 - p.k * n_fruit / area + p.alpha_r1
        result.colour = _negligible(float(np.clip(rho, 0.0, 1.0)), p)
    if mask is not None:
        visible = np.asarray(mask[wy1:wy2, wx1:wx2], bool)
        p1 = int((visible & disc).sum())
        raw = 1.0 - p1 / area  # p0 / (p0 + p1) with p0 + p1 = disc area
        rho = raw + p.alpha_r2 * (p.pivot - raw)
        result.mask = _negligible(float(np.clip(rho, 0.0, 1.0)), p)
    fused = fuse_occlusion(result.colour, result.mask, p.weights)
    if fused is not None:
        result.fused = _negligible(fused, p)
    if amodal is not None:
        if mask is None:
            reasons.append("an amodal mask needs the visible mask too")
        else:
            result.amodal = amodal_occlusion(mask, amodal)
            if result.amodal is None:
                reasons.append("empty amodal mask")
    _choose(result, mask is not None, p)
    result.reason = "; ".join(reasons)
    return result


def _reference_circle(
    image: np.ndarray,
    box: np.ndarray,
    colour_px: np.ndarray,
    offset: tuple[int, int],
    mask: np.ndarray | None,
    p: OcclusionParams,
    amodal: np.ndarray | None,
    cache: dict,
) -> tuple[tuple[float, float, float] | None, str]:
    if p.circle not in CIRCLES:
        raise ValueError(f"OcclusionParams.circle must be one of {CIRCLES}, got {p.circle!r}")
    base = p.diameter or DiameterParams()
    if p.circle == "median" and mask is not None:
        # a predicted mask's outline is a pixel or two off, the image edges have texture and
        # neighbours in them: each cue alone goes wrong on some fruits, rarely two at once
        # one cache: the ROI's image edges and mask contour are extracted once
        fits = [estimate_diameter(image, box, params=replace(base, source=s), mask=mask,
                                  cache=cache, amodal=amodal) for s in MEDIAN_SOURCES]  # fmt: skip
        circles = [(*f.center_px, f.radius_px) for f in fits if f.valid]
        if circles:
            cx, cy, r = np.median(np.asarray(circles, np.float64), axis=0)
            return (float(cx), float(cy), float(r)), f"median_of_{len(circles)}"
    elif p.circle != "enclosing":
        tries = [(replace(base, source="mask"), "mask_fit")] if mask is not None else []
        for params, source in tries + [(replace(base, source="edges"), "fit")]:
            fit = estimate_diameter(image, box, params=params, mask=mask, cache=cache,
                                    amodal=amodal)  # fmt: skip
            if fit.valid:
                return (*fit.center_px, fit.radius_px), source
    if mask is not None:
        x1, y1 = offset
        pixels = np.asarray(mask, bool)[y1 : y1 + colour_px.shape[0], x1 : x1 + colour_px.shape[1]]
    else:
        pixels = colour_px
    circle = enclosing_circle(pixels)
    if circle is None:
        if mask is None:
            return None, ""
        # an empty mask: the fruit the box shows is hidden, against the disc the box inscribes
        return ((box[0] + box[2]) / 2 - 0.5, (box[1] + box[3]) / 2 - 0.5,
                max(box[2] - box[0], box[3] - box[1]) / 2), "box"  # fmt: skip
    return (circle[0] + offset[0], circle[1] + offset[1], circle[2]), "enclosing"


def enclosing_circle(pixels: np.ndarray) -> tuple[float, float, float] | None:
    """``cv2.minEnclosingCircle`` of the largest connected blob of a bool mask (``None`` if empty).

    The radius grows by half a pixel so the circle covers the pixel squares, not their centres.
    """
    m = np.asarray(pixels, np.uint8)
    if not m.any():
        return None
    n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    contours, _ = cv2.findContours(
        (labels == largest).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE
    )
    (cx, cy), r = cv2.minEnclosingCircle(np.concatenate(contours))
    return float(cx), float(cy), float(r) + 0.5


@dataclass
class OcclusionCalibration:
    """Result of :func:`calibrate_occlusion`.

    Attributes:
        weights: Best ``(w_colour, w_mask)``.
        rmse: RMSE of the fused value with the best weights.
        grid: ``[(w_colour, rmse), ...]`` for every weight tried.
        n_samples: Samples used.
    """

    weights: tuple[float, float]
    rmse: float
    grid: list[tuple[float, float]]
    n_samples: int


def calibrate_occlusion(
    samples: Sequence[tuple[float, float, float]],
    step: float = 0.1,
    params: OcclusionParams | None = None,
) -> OcclusionCalibration:
    """Grid-search the fusion weights ``w_c : w_m`` from 0.1:0.9 to 0.9:0.1 (as Zhang et al. do).

    Args:
        samples: ``(colour, mask, true_rate)`` triples; samples missing an estimate (``None``)
            are skipped.
        step: Grid step of ``w_c``.
        params: Supplies the negligible-occlusion rule applied to the fused value.

    Returns:
        The weights with the lowest RMSE against ``true_rate``.

    Raises:
        ValueError: when no sample has both estimates, a sample holds a value that is not a
            finite rate (within ``[-1, 2]``, so noisy estimates pass), or ``step`` is not in
            ``[0.001, 2/3)`` (a grid of at least one weight, at most 1000).
    """
    p = params or OcclusionParams()
    if not (np.isfinite(step) and 1e-3 <= step < 2 / 3):
        raise ValueError(
            f"calibrate_occlusion: step must be in [0.001, 2/3) so the grid holds at least one "
            f"weight between 0 and 1, got {step}"
        )
    kept = []
    for i, s in enumerate(samples):
        if s[0] is None or s[1] is None:
            continue
        # noisy estimates may leave [0, 1] a little; far outside, a value is no rate at all
        if len(s) != 3 or not (is_finite(s) and all(-1 <= v <= 2 for v in s)):
            raise ValueError(
                f"calibrate_occlusion: sample {i} = {tuple(s)} must hold three finite occlusion "
                "rates (colour, mask, true), each in [-1, 2]"
            )
        kept.append(s)
    arr = np.array(kept, np.float64)
    if arr.size == 0:
        raise ValueError("calibrate_occlusion: need samples with both a colour and a mask estimate")
    colour, mask, truth = arr.T
    grid = []
    for wc in np.round(np.arange(step, 1.0 - step / 2, step), 10):
        fused = wc * colour + (1.0 - wc) * mask
        fused = np.where(fused < p.negligible, p.negligible_value, fused)
        grid.append((float(wc), float(np.sqrt(np.mean((fused - truth) ** 2)))))
    wc, rmse = min(grid, key=lambda g: g[1])
    return OcclusionCalibration((wc, round(1.0 - wc, 10)), rmse, grid, len(arr))
