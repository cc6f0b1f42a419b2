"""Fruit diameter from a detection box (Zhu et al., Biomimetics 2024, Sect. 2.5: "YOLOv5-RACF").

Pipeline: ROI (box plus a margin) → channel(s) (Lab L*, a*, b* pooled by default; grey as in the
paper on request) → CLAHE → Gaussian blur → Canny → edge points (:mod:`fruitnet.harvest.edges`) →
vectorised RANSAC circle → sigmoid-weighted refinement → least-squares refit
(:mod:`fruitnet.harvest.circlefit`). With ``source="mask"`` and a fruit mask, the mask's contour
replaces the image edges (outward normals, and the mask must lie inside the circle).

Millimetres: ``D_mm = D_px · Z_c / f`` with ``f`` the mean focal length and ``Z_c`` the depth of
the fruit *centre*. A depth camera sees the surface, which on the line of sight through the centre
is ``R = D/2`` nearer than the centre; using the surface depth (as the paper does) under-reports the
diameter by ``D / (2 Z)`` (about 8 % for an 80 mm apple at 0.5 m). With the sphere model every
valid depth pixel at normalised radius ``ρ = |p - c| / r`` inside the fitted circle gives its own
estimate (orthographic approximation: surface ``Z = Z_c - R √(1 - ρ²)`` and ``R = r Z_c / f``):

    Z_c = Z(p) / (1 - (r / f) · √(1 - ρ²))

and fruitnet takes their median over ``ρ < depth_radius`` (robust to holes and to leaves in
front). ``depth_reference="surface"`` keeps the paper's behaviour (median surface depth).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

import numpy as np

from fruitnet.harvest.camera import Intrinsics, valid_depth
from fruitnet.harvest.circlefit import ransac_circle, sigmoid_refine
from fruitnet.harvest.edges import (
    EdgeParams,
    EdgePoints,
    confirmed_edges,
    extract_edges,
    guided_edges,
    mask_edges,
)
from fruitnet.harvest.inputs import as_uint8_image, check_fields, drop_non_finite

__all__ = [
    "DiameterParams",
    "DiameterResult",
    "clip_box",
    "contour_coverage",
    "estimate_diameter",
    "fruit_depth",
    "roi_window",
]


@dataclass
class DiameterParams:
    """Parameters of :func:`estimate_diameter` (the constructor refuses NaN, inf and out-of-range
    values with a ``ValueError`` naming the field).

    Attributes:
        margin: ROI margin around the box, as a fraction of the box side.
        edges: Edge-extraction parameters.
        iterations: RANSAC hypotheses (Zhu et al., Biomimetics 2024: 1000).
        epsilon: RANSAC inlier band in pixels (``|d - r| < ε``), also the sigmoid's ``ε``.
        alpha: Sigmoid steepness ``α`` per pixel.
        refine_rounds: Sigmoid re-weighting rounds.
        use_normals: Require edge normals to point radially (rejects straight occluder edges).
        radius_range: Accepted radius as a fraction of the box's longer side ``[lo, hi]``.
        min_points: Fewest edge points to attempt a fit.
        min_inlier_ratio: Contour coverage (see ``DiameterResult.inlier_ratio``) below which the
            fit is invalid.
        max_score_points: Points used to score hypotheses (all are used for the refit).
        center_slack: Circle centres may lie this fraction of the box side outside the box.
        seed: RNG seed (fixed for reproducible results).
        source: ``"edges"`` (image edges, as Zhu et al.) or ``"mask"`` (the contour of the fruit
            mask when one is passed; its occluder boundaries are rejected by RANSAC like any
            other outlier) or ``"guided"`` (the image edges within ``guide_band`` pixels of the
            mask's boundary, oriented by it: :func:`~fruitnet.harvest.edges.guided_edges`; the
            mask's contour must lie inside the circle). Without a mask, ``"edges"``.
        guide_band: See ``source="guided"``.
        amodal_band: With an ``amodal`` mask passed to :func:`estimate_diameter` (and
            ``source="mask"`` or ``"guided"``), the points more than this many pixels inside it
            are left out of the fit (:func:`~fruitnet.harvest.edges.confirmed_edges`).
        mask_outside: With ``source="mask"`` or ``"guided"``, the largest fraction of the mask
            contour allowed outside a candidate circle (a visible mask lies inside its fruit's
            disc).
        mask_radius_max: ``radius_range`` upper bound for mask contours (and guided edges).
        mask_center_slack: ``center_slack`` for mask contours (and guided edges).
        mask_min_inlier_ratio: ``min_inlier_ratio`` for mask contours (and guided edges).
        depth_reference: ``"centre"`` (sphere-corrected, default) or ``"surface"`` (Zhu et al.).
        depth_radius: Normalised radius of the disc whose depths are used, in ``(0, 1]``.
        min_depth_pixels: Fewest valid depth pixels needed for a millimetre value.
    """

    margin: float = 0.1
    edges: EdgeParams = field(default_factory=EdgeParams)
    iterations: int = 1000
    epsilon: float = 1.5
    alpha: float = 2.0
    refine_rounds: int = 3
    use_normals: bool = True
    radius_range: tuple[float, float] = (0.2, 0.8)
    min_points: int = 12
    min_inlier_ratio: float = 0.25
    max_score_points: int = 128
    center_slack: float = 0.25
    seed: int = 0
    source: str = "edges"
    guide_band: float = 2.5
    amodal_band: float = 2.0
    mask_outside: float = 0.05
    mask_radius_max: float = 1.2
    mask_center_slack: float = 0.75
    mask_min_inlier_ratio: float = 0.1
    depth_reference: str = "centre"
    depth_radius: float = 0.7
    min_depth_pixels: int = 5

    def __post_init__(self) -> None:
        check_fields(
            self,
            finite=("min_inlier_ratio", "center_slack", "mask_outside", "mask_min_inlier_ratio"),
            positive=("epsilon", "mask_radius_max", "guide_band", "amodal_band"),
            non_negative=("margin", "alpha", "radius_range", "mask_center_slack"),
            integers={
                "iterations": 1,
                "refine_rounds": 0,
                "min_points": 3,
                "max_score_points": 1,
                "min_depth_pixels": 1,
            },
        )
        if not 0 < self.depth_radius <= 1:  # NaN fails too
            raise ValueError(
                f"DiameterParams: depth_radius must be in (0, 1], got {self.depth_radius}"
            )
        if len(self.radius_range) != 2 or self.radius_range[0] > self.radius_range[1]:
            raise ValueError(
                f"DiameterParams: radius_range must be (lo, hi), got {self.radius_range}"
            )
        if self.source not in ("edges", "mask", "guided"):
            raise ValueError(
                f"DiameterParams: source must be 'edges', 'mask' or 'guided', got {self.source!r}"
            )
        if self.depth_reference not in ("centre", "surface"):
            raise ValueError(
                "DiameterParams: depth_reference must be 'centre' or 'surface', "
                f"got {self.depth_reference!r}"
            )


@dataclass
class DiameterResult:
    """Diameter of one fruit.

    Attributes:
        center_px: Circle centre ``(u, v)`` in image pixels (``None`` if no circle).
        radius_px: Circle radius in pixels.
        diameter_px: ``2 · radius_px``.
        diameter_mm: Diameter in millimetres (``None`` without depth/intrinsics).
        depth_mm: Depth ``Z`` used for the conversion (fruit centre unless
            ``depth_reference="surface"``).
        inlier_ratio: Fraction of the circle's circumference (72 sectors of 5°) holding refined
            inliers: 1 when the whole contour was seen, about ``1 - occluded arc``.
        n_points: Edge points found in the ROI.
        channel: Channel the edges were taken from.
        valid: True when a plausible circle was fitted (every number of a valid result is
            finite; a millimetre value that cannot be is ``None``, with ``mm_reason``).
        reason: Why the circle is invalid (empty when valid).
        mm_reason: Why ``diameter_mm`` is missing (empty when present or not asked).
    """

    center_px: tuple[float, float] | None = None
    radius_px: float | None = None
    diameter_px: float | None = None
    diameter_mm: float | None = None
    depth_mm: float | None = None
    inlier_ratio: float = 0.0
    n_points: int = 0
    channel: str = ""
    valid: bool = False
    reason: str = ""
    mm_reason: str = ""

    def to_dict(self) -> dict:
        """JSON-ready mapping."""
        return asdict(self)


def roi_window(box: np.ndarray, shape: tuple[int, ...], margin: float) -> tuple[int, int, int, int]:
    """Integer ``x1, y1, x2, y2`` of the region the diameter is measured in: the box grown by
    ``margin`` of its longer side on every side, clipped to the image."""
    h, w = shape[:2]
    pad = margin * max(box[2] - box[0], box[3] - box[1])
    x1, y1 = int(max(np.floor(box[0] - pad), 0)), int(max(np.floor(box[1] - pad), 0))
    x2, y2 = int(min(np.ceil(box[2] + pad), w)), int(min(np.ceil(box[3] + pad), h))
    return x1, y1, x2, y2


def clip_box(box: np.ndarray, shape: tuple[int, ...]) -> tuple[np.ndarray | None, str]:
    """Check a box against an image shape.

    Returns:
        ``(box, "")`` with the finite float box, or ``(None, reason)`` when it is malformed, empty
        or entirely outside the image.
    """
    b = np.asarray(box, np.float64).reshape(-1)
    if b.size != 4 or not np.all(np.isfinite(b)):
        return None, "box must be 4 finite numbers x1, y1, x2, y2"
    with np.errstate(over="ignore"):
        size = b[2:] - b[:2]
    if not np.isfinite(size).all():
        return None, "box too large: its size overflows float64"
    if size[0] < 1 or size[1] < 1:
        return None, "empty box"
    h, w = shape[:2]
    if b[2] <= 0 or b[3] <= 0 or b[0] >= w or b[1] >= h:
        return None, "box outside the image"
    return b, ""


def estimate_diameter(
    image: np.ndarray,
    box: np.ndarray,
    depth: np.ndarray | None = None,
    intrinsics: Intrinsics | None = None,
    params: DiameterParams | None = None,
    mask: np.ndarray | None = None,
    depth_mask: np.ndarray | None = None,
    cache: dict | None = None,
    amodal: np.ndarray | None = None,
) -> DiameterResult:
    """Fit the fruit's circular contour inside ``box`` and measure its diameter.

    Args:
        image: ``[H, W, 3]`` RGB frame (or ``[H, W]`` grey): uint8; uint16 (full range, scaled
            to uint8) and float (``[0, 1]`` or ``[0, 255]``) are converted, see
            :func:`~fruitnet.harvest.inputs.as_uint8_image`. Other dtypes, NaN/inf or values out
            of range give an invalid result with the reason.
        box: ``x1, y1, x2, y2`` in image pixels.
        depth: Optional ``[H, W]`` depth map in mm aligned with ``image`` (0/NaN/inf = hole).
        intrinsics: Camera intrinsics, needed for millimetres.
        params: Method parameters.
        mask: Optional ``[H, W]`` bool visible-fruit mask; restricts the depth pixels used for
            millimetres to the fruit (see :func:`fruit_depth`), and gives the contour to fit
            with ``params.source="mask"``.
        depth_mask: Optional ``[H, W]`` bool mask restricting the depth pixels instead of
            ``mask`` (fit the contour of an amodal mask, take depth on the visible one).
        cache: Optional dict shared by calls on the same ``image``, ``mask`` and ``amodal``
            (several circles of one fruit, e.g. with different ``params.source``): the ROI's
            image edges and mask contour are then extracted once, and a call repeating an
            earlier one's box and ``params`` reuses its circle instead of fitting it again.
        amodal: Optional ``[H, W]`` bool amodal (full-extent) mask of the fruit ``mask`` shows,
            with ``params.source="mask"`` or ``"guided"``: only the points of the visible outline
            it confirms as the fruit's own edge are fitted, not those where an occluder cuts the
            fruit (:func:`~fruitnet.harvest.edges.confirmed_edges`, ``params.amodal_band``); all
            of them when fewer than ``params.min_points`` are confirmed or no circle fits those.
            The fitted circle must still hold the whole visible contour.

    Returns:
        A :class:`DiameterResult`; invalid (with a reason) instead of raising on bad input.
    """
    p = params or DiameterParams()
    image, why = as_uint8_image(image)
    if image is None:
        return DiameterResult(reason=why)
    b, why = clip_box(box, image.shape)
    if b is None:
        return DiameterResult(reason=why)
    h, w = image.shape[:2]
    x1, y1, x2, y2 = roi_window(b, image.shape, p.margin)
    if x2 - x1 < 4 or y2 - y1 < 4:
        return DiameterResult(reason="box too small inside the image")
    use_mask = p.source != "edges" and mask is not None and np.shape(mask)[:2] == (h, w)
    with_amodal = use_mask and amodal is not None and np.shape(amodal)[:2] == (h, w)
    cache = {} if cache is None else cache
    # the circle depends on the ROI, the box, the parameters and which masks take part: a call
    # repeating an earlier one on this cache (the pipeline's diameter, then the occlusion's
    # reference disc) reuses its circle
    key = ("circle", tuple(float(v) for v in b), repr(p), use_mask,
           id(amodal) if with_amodal else None)  # fmt: skip
    if key not in cache:
        cache[key] = _circle(image, b, (x1, y1, x2, y2), p, mask if use_mask else None,
                             amodal if with_amodal else None, cache)  # fmt: skip
    result = replace(cache[key])
    if result.valid and depth is not None:
        on_fruit = mask if depth_mask is None else depth_mask
        _add_millimetres(result, np.asarray(depth), image.shape[:2], intrinsics, p, on_fruit)
    return result


def _circle(
    image: np.ndarray,
    b: np.ndarray,
    window: tuple[int, int, int, int],
    p: DiameterParams,
    mask: np.ndarray | None,
    amodal: np.ndarray | None,
    cache: dict,
) -> DiameterResult:
    """The circle fit of :func:`estimate_diameter` on the ROI ``window`` (no millimetres):
    image edges without ``mask``, else the mask's contour or the edges it guides, the points
    ``amodal`` confirms first when given."""
    h, w = image.shape[:2]
    x1, y1, x2, y2 = window

    def image_edges() -> EdgePoints:
        key = ("edges", window, repr(p.edges))
        if key not in cache:
            cache[key] = extract_edges(np.ascontiguousarray(image[y1:y2, x1:x2]), p.edges)
        return cache[key]

    def contour() -> EdgePoints:
        key = ("mask", window)
        if key not in cache:
            cache[key] = mask_edges(np.asarray(mask, bool)[y1:y2, x1:x2])
        return cache[key]

    if mask is not None and p.source == "mask":
        edges = contour()
    elif mask is not None:
        roi_mask = np.asarray(mask, bool)[y1:y2, x1:x2]
        edges = guided_edges(None, roi_mask, band=p.guide_band, edges=image_edges(),
                             contour=contour())  # fmt: skip
    else:
        edges = image_edges()
    result = DiameterResult()
    if amodal is not None:
        pad = int(np.ceil(p.amodal_band)) + 2  # the amodal boundary just beyond the ROI counts
        ax1, ay1, ax2, ay2 = max(x1 - pad, 0), max(y1 - pad, 0), min(x2 + pad, w), min(y2 + pad, h)
        roi_amodal = np.asarray(amodal, bool)[ay1:ay2, ax1:ax2]
        confirmed = confirmed_edges(edges, roi_amodal, p.amodal_band, (x1 - ax1, y1 - ay1))
        if len(confirmed.points) >= p.min_points:
            result = DiameterResult(n_points=len(confirmed.points), channel=confirmed.channel)
            _fit_circle(result, confirmed, b, (x1, y1), p)
    if not result.valid:  # no amodal mask, or no circle on the points it confirms
        result = DiameterResult(n_points=len(edges.points), channel=edges.channel)
        _fit_circle(result, edges, b, (x1, y1), p)
    if result.valid and drop_non_finite(result, ("center_px", "radius_px", "diameter_px")):
        result.valid, result.reason = False, "the fitted circle is not finite"
    return result


def _fit_circle(
    result: DiameterResult,
    edges: EdgePoints,
    b: np.ndarray,
    offset: tuple[int, int],
    p: DiameterParams,
) -> None:
    """RANSAC → sigmoid refinement → plausibility checks, filling ``result`` in place."""
    n, (x1, y1) = len(edges.points), offset
    side = max(b[2] - b[0], b[3] - b[1])
    if n < p.min_points:
        result.reason = f"too few edge points ({n} < {p.min_points})"
        return
    on_mask = edges.signed  # a mask's contour, or image edges oriented by a mask
    # a clean mask contour, checked by enclosure, may fit a fruit hidden well beyond its box
    r_lo, r_hi = (
        p.radius_range[0] * side,
        (p.mask_radius_max if on_mask else p.radius_range[1]) * side,
    )
    slack = max(p.center_slack, p.mask_center_slack) if on_mask else p.center_slack
    min_cover = p.mask_min_inlier_ratio if on_mask else p.min_inlier_ratio
    reach = slack * side  # the centre of a partly hidden fruit can leave its box
    fit = ransac_circle(
        edges.points,
        p.epsilon,
        p.iterations,
        (r_lo, r_hi),
        edges.normals if p.use_normals else None,
        max_score_points=p.max_score_points,
        center_region=(b[0] - x1 - reach, b[1] - y1 - reach, b[2] - x1 + reach, b[3] - y1 + reach),
        rng=np.random.default_rng(p.seed),
        signed=edges.signed,
        max_outside=p.mask_outside if on_mask else None,
        outside_points=edges.enclose,
    )
    if fit is None or fit.inliers.sum() < 3:
        result.reason = "no circle found among the edge points"
        return
    # refine on the points near the RANSAC circle (and radially oriented, with normals)
    diff = edges.points - fit.center
    d = np.maximum(np.hypot(diff[:, 0], diff[:, 1]), 1e-9)
    near = np.abs(d - fit.radius) < 4 * p.epsilon
    if p.use_normals:
        dot = (diff * edges.normals).sum(1)
        near &= (dot if edges.signed else np.abs(dot)) >= 0.8 * d
    pts = edges.points[near]
    center, radius, kept = sigmoid_refine(
        pts, fit.center, fit.radius, p.alpha, p.epsilon, p.refine_rounds
    )
    center = center + (x1, y1)
    result.center_px = (float(center[0]), float(center[1]))
    result.radius_px = float(radius)
    result.diameter_px = 2.0 * float(radius)
    result.inlier_ratio = contour_coverage(pts[kept] + (x1, y1), center)
    if not (r_lo <= radius <= r_hi):
        result.reason = f"fitted radius {radius:.1f} px implausible for a {side:.0f} px box"
    elif not (
        b[0] - reach <= center[0] + 0.5 <= b[2] + reach
        and b[1] - reach <= center[1] + 0.5 <= b[3] + reach
    ):
        result.reason = "fitted circle centre far outside the box"
    elif result.inlier_ratio < min_cover:
        result.reason = (
            f"too little of the contour supports the circle (inlier ratio "
            f"{result.inlier_ratio:.2f} < {min_cover})"
        )
    else:
        result.valid = True


def contour_coverage(points: np.ndarray, center: np.ndarray, bins: int = 72) -> float:
    """Fraction of ``bins`` equal angular sectors around ``center`` holding at least one point."""
    if not len(points):
        return 0.0
    ang = np.arctan2(points[:, 1] - center[1], points[:, 0] - center[0])
    idx = np.floor((ang + np.pi) / (2 * np.pi) * bins).astype(int) % bins
    return float(np.unique(idx).size / bins)


def fruit_depth(
    depth: np.ndarray,
    center: tuple[float, float],
    radius: float,
    focal: float | None,
    reference: str = "centre",
    depth_radius: float = 0.7,
    min_pixels: int = 5,
    mask: np.ndarray | None = None,
) -> float | None:
    """Depth of a round fruit from the depth pixels inside its fitted circle.

    Args:
        depth: ``[H, W]`` depth in mm.
        center: Circle centre ``(u, v)`` in pixels.
        radius: Circle radius in pixels.
        focal: Focal length in pixels (needed for ``reference="centre"``).
        reference: ``"centre"`` (sphere-corrected centre depth, see the module docstring) or
            ``"surface"`` (median surface depth).
        depth_radius: Use pixels with ``ρ = |p - c| / r`` below this.
        min_pixels: Fewest valid pixels.
        mask: Optional ``[H, W]`` bool mask of the fruit's visible pixels; depth pixels outside it
            (leaves in front) are skipped unless fewer than ``min_pixels`` remain.

    Returns:
        Depth in mm or ``None`` when there are too few valid pixels.
    """
    if reference not in ("centre", "surface"):
        raise ValueError(f"depth reference must be 'centre' or 'surface', got {reference!r}")
    h, w = depth.shape[:2]
    reach = radius * depth_radius
    # clipped before int(), so that a huge reach covers the image instead of overflowing
    x1, x2 = int(max(np.floor(center[0] - reach), 0)), int(min(np.ceil(center[0] + reach) + 1, w))
    y1, y2 = int(max(np.floor(center[1] - reach), 0)), int(min(np.ceil(center[1] + reach) + 1, h))
    if x2 <= x1 or y2 <= y1:
        return None
    # depth is smooth: about 50 x 50 samples are plenty (a step beyond the image samples the
    # same single pixel, and keeps a huge reach from overflowing the index grid)
    step = max(1, int(min(reach // 24, max(h, w))))
    patch = np.asarray(depth[y1:y2:step, x1:x2:step], np.float64)
    yy, xx = np.ogrid[y1:y2:step, x1:x2:step]
    rho2 = ((xx - center[0]) ** 2 + (yy - center[1]) ** 2) / max(radius, 1e-9) ** 2
    within = depth_radius**2 if depth_radius < 1e150 else np.inf  # float ** overflow raises
    use = valid_depth(patch) & (rho2 < within)
    if mask is not None:
        on_fruit = use & np.asarray(mask[y1:y2:step, x1:x2:step], bool)
        if on_fruit.sum() >= min_pixels:
            use = on_fruit
    if use.sum() < min_pixels:
        return None
    z = patch[use]
    with np.errstate(over="ignore"):  # huge depths: the caller checks the result is finite
        if reference == "surface":
            return float(np.median(z))
        scale = 1.0 - (radius / focal) * np.sqrt(np.clip(1.0 - rho2[use], 0.0, 1.0))
        # scale <= 0 only when the fruit would span more than the camera's view (r >= f):
        # the sphere model has no centre depth there
        if (scale <= 0).any():
            return None
        return float(np.median(z / scale))


def _add_millimetres(
    result: DiameterResult,
    depth: np.ndarray,
    shape: tuple[int, int],
    intrinsics: Intrinsics | None,
    p: DiameterParams,
    mask: np.ndarray | None,
) -> None:
    if intrinsics is None:
        result.mm_reason = "millimetres need camera intrinsics"
        return
    if depth.ndim != 2 or depth.shape != tuple(shape):
        result.mm_reason = f"depth shape {depth.shape} does not match the image {tuple(shape)}"
        return
    z = fruit_depth(
        depth,
        result.center_px,
        result.radius_px,
        intrinsics.focal,
        p.depth_reference,
        p.depth_radius,
        p.min_depth_pixels,
        mask if mask is not None and np.shape(mask)[:2] == tuple(shape) else None,
    )
    if z is None:
        result.mm_reason = "no valid depth on the fruit"
        return
    if not (np.isfinite(z) and z > 0):
        result.mm_reason = f"fruit depth {z} mm is not a positive finite number"
        return
    diameter_mm = result.diameter_px * z / intrinsics.focal
    if not (np.isfinite(diameter_mm) and diameter_mm > 0):
        result.mm_reason = f"diameter {diameter_mm} mm is not a positive finite number"
        return
    result.depth_mm, result.diameter_mm = z, diameter_mm
