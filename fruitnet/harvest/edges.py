"""Edge points of a fruit ROI: channel choice → CLAHE → Gaussian blur → Canny → sub-pixel points.

This is the image half of the diameter method of Zhu et al. (Biomimetics 2024, YOLOv5-RACF,
Sect. 2.5). Two additions over the paper, both switchable. The channel: the paper uses grey, but
red fruit and green leaves have almost the same luminance, so the default ``"multi"`` runs the
chain on each of three opponent channels (grey, red-green, yellow-blue: :func:`opponent_channels`)
and pools their edge points (on the synthetic orchard this cuts the median diameter error of grey
alone by about 3x); ``"auto"`` instead picks the one channel of grey / a* / b* that best separates
the box centre from its border. And sub-pixel edge positions (parabolic peak of the gradient
magnitude along the gradient), which remove the half-pixel quantisation of Canny. Canny's
thresholds default to a percentile of the ROI's own gradient magnitudes, so they adapt to contrast.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from fruitnet.harvest.inputs import check_fields

__all__ = [
    "EdgeParams",
    "EdgePoints",
    "confirmed_edges",
    "extract_edges",
    "guided_edges",
    "mask_edges",
    "opponent_channels",
    "roi_channel",
]

_CHANNELS = ("gray", "lab_a", "lab_b")


@dataclass
class EdgeParams:
    """Parameters of :func:`extract_edges` (NaN, inf and out-of-range values are refused with a
    ``ValueError`` naming the field).

    Attributes:
        channel: ``"multi"`` (grey and two colour-opponent channels pooled), ``"gray"``
            (Zhu et al.), ``"lab_a"``, ``"lab_b"`` or ``"auto"`` (the best single one of those).
        clahe_clip: CLAHE clip limit.
        clahe_tiles: CLAHE tile grid (per side).
        blur_kernel: Gaussian kernel size (odd).
        blur_sigma: Gaussian sigma (0: from the kernel size).
        canny_low: Canny low threshold; ``None`` → ``low_ratio · canny_high``.
        canny_high: Canny high threshold (L2 Sobel-3 magnitude); ``None`` → the
            ``high_percentile`` of the ROI's gradient magnitudes, at least ``min_high``.
        high_percentile: See ``canny_high``.
        min_high: Floor of the automatic high threshold (keeps flat ROIs edge-free).
        noise_factor: The automatic high threshold is also at least this times the median
            gradient magnitude (the noise level of a mostly flat ROI).
        low_ratio: See ``canny_low``.
        subpixel: Refine edge positions along the gradient.
        subpixel_max_size: ...but only in ROIs whose longer side is at most this many pixels:
            beyond, Canny's half-pixel quantisation is well under 1 % of the diameter and
            averages out over the many contour points, so the refinement is not worth its time.
    """

    channel: str = "multi"
    clahe_clip: float = 2.0
    clahe_tiles: int = 4
    blur_kernel: int = 5
    blur_sigma: float = 0.0
    canny_low: float | None = None
    canny_high: float | None = None
    high_percentile: float = 90.0
    min_high: float = 40.0
    noise_factor: float = 3.0
    low_ratio: float = 0.4
    subpixel: bool = True
    subpixel_max_size: int = 80

    def __post_init__(self) -> None:
        check_fields(
            self,
            finite=("min_high", "noise_factor"),
            positive=("clahe_clip",),
            non_negative=("blur_sigma", "canny_low", "canny_high", "low_ratio"),
            integers={"clahe_tiles": 1, "blur_kernel": 1, "subpixel_max_size": 0},
        )
        if not 0 <= self.high_percentile <= 100:  # NaN fails too
            raise ValueError(
                f"EdgeParams: high_percentile must be in [0, 100], got {self.high_percentile}"
            )
        if self.channel not in ("multi", *_CHANNELS, "auto"):
            raise ValueError(
                f"EdgeParams: channel must be one of {('multi', *_CHANNELS, 'auto')}, "
                f"got {self.channel!r}"
            )


@dataclass
class EdgePoints:
    """Edge points of one ROI, in ROI pixel coordinates.

    Attributes:
        points: ``[N, 2]`` float64 ``(x, y)``.
        normals: ``[N, 2]`` unit gradient directions.
        channel: The channel used (``"mask"`` for a mask contour).
        signed: True when ``normals`` point outwards (mask contours, and image edges oriented
            by a mask); image gradients alone have no known polarity (a fruit may be brighter
            or darker than its background).
        enclose: ``[M, 2]`` points a fitted circle must enclose (the contour of the mask that
            guided the points, :func:`guided_edges`), else ``None``.
    """

    points: np.ndarray
    normals: np.ndarray
    channel: str
    signed: bool = False
    enclose: np.ndarray | None = None


# grey, red-green and yellow-blue opponents (offset to mid-grey): Lab's axes without its gamma
# and cube root. One cv2.transform, no lookup tables: in the loop over fruits cvtColor(RGB2LAB)
# cost about a millisecond per ROI, against microseconds for this.
_OPPONENT = np.array(
    [[0.299, 0.587, 0.114, 0.0], [0.5, -0.5, 0.0, 128.0], [0.25, 0.25, -0.5, 128.0]], np.float32
)


def opponent_channels(roi_rgb: np.ndarray) -> np.ndarray:
    """``[h, w, 3]`` uint8: grey, ``128 + (R - G) / 2`` and ``128 + ((R + G) / 2 - B) / 2``."""
    return cv2.transform(np.ascontiguousarray(roi_rgb), _OPPONENT)


def roi_channel(roi_rgb: np.ndarray, channel: str = "auto") -> tuple[np.ndarray, str]:
    """One uint8 channel of an RGB ROI; ``"auto"`` maximises centre-vs-border contrast."""
    if channel not in (*_CHANNELS, "auto"):
        raise ValueError(f"channel must be one of {(*_CHANNELS, 'auto')}, got {channel!r}")
    if roi_rgb.ndim == 2:
        return roi_rgb.astype(np.uint8), "gray"
    if channel == "gray":
        return cv2.cvtColor(roi_rgb, cv2.COLOR_RGB2GRAY), "gray"
    lab = cv2.cvtColor(roi_rgb, cv2.COLOR_RGB2LAB)
    if channel == "lab_a":
        return np.ascontiguousarray(lab[..., 1]), "lab_a"
    if channel == "lab_b":
        return np.ascontiguousarray(lab[..., 2]), "lab_b"
    candidates = {
        "gray": cv2.cvtColor(roi_rgb, cv2.COLOR_RGB2GRAY),
        "lab_a": np.ascontiguousarray(lab[..., 1]),
        "lab_b": np.ascontiguousarray(lab[..., 2]),
    }
    h, w = roi_rgb.shape[:2]
    yy, xx = np.ogrid[:h, :w]
    rr = ((xx - (w - 1) / 2) / max(w / 2, 1)) ** 2 + ((yy - (h - 1) / 2) / max(h / 2, 1)) ** 2
    inner, outer = rr < 0.35, rr > 1.0
    if not inner.any() or not outer.any():
        return candidates["gray"], "gray"
    best, best_score = "gray", -1.0
    for name, img in candidates.items():
        a, b = img[inner].astype(np.float32), img[outer].astype(np.float32)
        score = abs(a.mean() - b.mean()) / (np.sqrt(0.5 * (a.var() + b.var())) + 4.0)
        if score > best_score:
            best, best_score = name, score
    return candidates[best], best


def extract_edges(roi_rgb: np.ndarray, params: EdgeParams | None = None) -> EdgePoints:
    """Edge points of an RGB ROI (``[h, w, 3]`` uint8)."""
    p = params or EdgeParams()
    if p.channel == "multi" and roi_rgb.ndim == 3:
        pts, normals = _multi_edges(opponent_channels(roi_rgb), p)
        # a boundary seen in several channels keeps one point per channel: the repeats act as
        # votes for it in RANSAC (pooling unique pixels instead makes the fits worse)
        return EdgePoints(pts, normals, "multi")
    chan, used = roi_channel(roi_rgb, "auto" if p.channel == "multi" else p.channel)
    pts, normals = _multi_edges(chan[..., None], p)
    return EdgePoints(pts, normals, used)


# Sobel-3 L2 gradient magnitudes of uint8 channels stay below 4 · 255 · √2 ≈ 1443: a Canny
# threshold above that finds no edge either way, and clamping keeps OpenCV's integer
# (squared) thresholds from overflowing for huge parameter values
_MAX_THRESHOLD = 2048.0


def _high_threshold(magnitude: np.ndarray, p: EdgeParams) -> float:
    """Canny high threshold: ``high_percentile`` of the magnitudes, at least ``noise_factor``
    times their median and ``min_high`` (percentiles from an integer histogram, which is an
    order of magnitude faster than a partition)."""
    if p.canny_high is not None:
        return float(p.canny_high)
    cdf = np.cumsum(np.bincount(magnitude.astype(np.int32).reshape(-1)))
    median = float(np.searchsorted(cdf, 0.5 * cdf[-1])) + 0.5  # bin centres
    pct = float(np.searchsorted(cdf, p.high_percentile / 100 * cdf[-1])) + 0.5
    return max(pct, p.noise_factor * median, p.min_high)


def _multi_edges(chans: np.ndarray, p: EdgeParams) -> tuple[np.ndarray, np.ndarray]:
    """CLAHE → blur → Canny on each channel of uint8 ``chans`` ``[h, w, n]``; points pooled.

    Each channel gets its own CLAHE and Canny thresholds; blur and Sobel run once on all
    channels, and one numpy pass handles every point (normals, sub-pixel shift).

    Returns:
        Points ``[N, 2]`` (``x, y``) and unit gradient normals ``[N, 2]``.
    """
    h, w, n = chans.shape
    tiles = max(1, min(p.clahe_tiles, h // 8, w // 8))
    # a clip limit of 256 already clips nothing (limit · tile area / 256 bins >= tile area);
    # beyond, OpenCV's integer limit would overflow
    clahe = cv2.createCLAHE(clipLimit=min(p.clahe_clip, 256.0), tileGridSize=(tiles, tiles))
    k = p.blur_kernel | 1
    eq = cv2.merge([clahe.apply(np.ascontiguousarray(chans[..., i])) for i in range(n)])
    blur = cv2.GaussianBlur(eq, (k, k), p.blur_sigma)
    dx = cv2.Sobel(blur, cv2.CV_16S, 1, 0, ksize=3).reshape(h, w, n)
    dy = cv2.Sobel(blur, cv2.CV_16S, 0, 1, ksize=3).reshape(h, w, n)
    gx, gy = dx.astype(np.float32), dy.astype(np.float32)
    magnitude = np.sqrt(gx * gx + gy * gy)
    found = []
    for c in range(n):
        high = min(_high_threshold(magnitude[..., c], p), _MAX_THRESHOLD)
        low = min(p.low_ratio * high if p.canny_low is None else p.canny_low, _MAX_THRESHOLD)
        edges = cv2.Canny(
            np.ascontiguousarray(dx[..., c]),
            np.ascontiguousarray(dy[..., c]),
            low,
            high,
            L2gradient=True,
        )
        nz = cv2.findNonZero(edges)
        if nz is not None:
            nz = nz.reshape(-1, 2)
            found.append(np.column_stack([nz, np.full(len(nz), c)]))
    if not found:
        return np.zeros((0, 2)), np.zeros((0, 2))
    xs, ys, cs = np.concatenate(found).T
    ex, ey = gx[ys, xs, cs].astype(np.float64), gy[ys, xs, cs].astype(np.float64)
    norm = np.maximum(np.hypot(ex, ey), 1e-9)
    normals = np.stack([ex / norm, ey / norm], axis=1)
    pts = np.stack([xs, ys], axis=1).astype(np.float64)
    if p.subpixel and max(h, w) <= p.subpixel_max_size:
        # sample each point's own channel: the three magnitude planes side by side, each padded
        # by one replicated column (what BORDER_REPLICATE gives a single plane)
        planes = [np.pad(magnitude[..., c], ((0, 0), (1, 1)), mode="edge") for c in range(n)]
        offset = np.stack([cs * (w + 2) + 1, np.zeros_like(cs)], axis=1)
        pts = _subpixel(pts + offset, normals, np.concatenate(planes, axis=1)) - offset
    return pts, normals


def _subpixel(pts: np.ndarray, normals: np.ndarray, magnitude: np.ndarray) -> np.ndarray:
    """Shift each point to the parabolic peak of the gradient magnitude along its normal."""
    samples = np.concatenate([pts - normals, pts, pts + normals]).astype(np.float32)
    # maps of 3 rows (not one row of 3N): OpenCV's remap needs fewer than 32767 columns
    vals = cv2.remap(
        magnitude,
        samples[:, 0].reshape(3, -1),
        samples[:, 1].reshape(3, -1),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    ).reshape(3, -1)
    m0, m1, m2 = vals.astype(np.float64)
    denom = m0 - 2 * m1 + m2
    offset = np.where(denom < -1e-9, 0.5 * (m0 - m2) / np.where(denom < -1e-9, denom, -1.0), 0)
    return pts + np.clip(offset, -0.5, 0.5)[:, None] * normals


def mask_edges(mask: np.ndarray) -> EdgePoints:
    """Boundary points of a bool mask with outward normals, on the mask's pixel-square edge.

    Contour pixels are the outermost pixel centres of the mask, half a pixel inside its edge, so
    each is pushed half a pixel along its outward normal (from the gradient of the blurred mask).
    """
    m = np.ascontiguousarray(mask, np.uint8)
    if m.shape[0] < 3 or m.shape[1] < 3 or not m.any():
        return EdgePoints(np.zeros((0, 2)), np.zeros((0, 2)), "mask", signed=True)
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    pts = np.concatenate([c.reshape(-1, 2) for c in contours]).astype(np.float64)
    soft = cv2.GaussianBlur(m.astype(np.float32), (5, 5), 1.0)
    xs, ys = pts[:, 0].astype(int), pts[:, 1].astype(int)
    gx = cv2.Sobel(soft, cv2.CV_32F, 1, 0, ksize=3)[ys, xs].astype(np.float64)
    gy = cv2.Sobel(soft, cv2.CV_32F, 0, 1, ksize=3)[ys, xs].astype(np.float64)
    norm = np.hypot(gx, gy)
    keep = norm > 1e-6
    normals = -np.stack([gx[keep], gy[keep]], axis=1) / norm[keep, None]  # outward
    return EdgePoints(pts[keep] + 0.5 * normals, normals, "mask", signed=True)


def guided_edges(
    roi_rgb: np.ndarray | None,
    mask: np.ndarray,
    params: EdgeParams | None = None,
    band: float = 2.5,
    edges: EdgePoints | None = None,
    contour: EdgePoints | None = None,
) -> EdgePoints:
    """Image edge points near the contour of a (predicted) fruit mask, oriented outwards.

    A predicted mask finds the fruit but draws its outline smoothly, a pixel or two off (its
    prototypes are a quarter of the input's resolution); the image's own edges are exact but
    include leaf veins, texture and neighbouring fruit. Kept here: the Canny points of
    :func:`extract_edges` within ``band`` pixels of the mask's boundary (its signed distance),
    each normal flipped to point out of the mask (so the signed RANSAC test of mask contours
    applies), and the mask's contour as :attr:`EdgePoints.enclose` (a fitted circle must hold
    the mask, not the edge points, which include background edges just outside it).
    ``channel`` is ``"guided:<channel of the image edges>"``. ``edges`` (:func:`extract_edges`
    of the ROI) and ``contour`` (:func:`mask_edges` of the mask), when already computed, are
    reused; ``roi_rgb`` is then not read.
    """
    m = np.ascontiguousarray(mask, np.uint8)
    edges = extract_edges(roi_rgb, params) if edges is None else edges
    contour = mask_edges(m) if contour is None else contour
    empty = EdgePoints(np.zeros((0, 2)), np.zeros((0, 2)), f"guided:{edges.channel}", True)
    if not len(edges.points) or not len(contour.points):
        return empty
    dist = cv2.distanceTransform(1 - m, cv2.DIST_L2, 5) - cv2.distanceTransform(m, cv2.DIST_L2, 5)
    dist = cv2.GaussianBlur(dist, (5, 5), 1.0)  # > 0 outside the mask
    gx = cv2.Sobel(dist, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(dist, cv2.CV_32F, 0, 1, ksize=3)
    xs = np.clip(np.rint(edges.points[:, 0]).astype(int), 0, m.shape[1] - 1)
    ys = np.clip(np.rint(edges.points[:, 1]).astype(int), 0, m.shape[0] - 1)
    out = np.stack([gx[ys, xs], gy[ys, xs]], axis=1).astype(np.float64)
    keep = (np.abs(dist[ys, xs]) <= band) & (np.hypot(out[:, 0], out[:, 1]) > 1e-6)
    normals = edges.normals[keep] * np.sign((edges.normals[keep] * out[keep]).sum(1))[:, None]
    return EdgePoints(
        edges.points[keep], normals, empty.channel, signed=True, enclose=contour.points
    )


def confirmed_edges(
    edges: EdgePoints, amodal: np.ndarray, band: float = 2.0, origin: tuple[int, int] = (0, 0)
) -> EdgePoints:
    """The points of a visible outline that a (predicted) amodal mask confirms as the fruit's edge.

    Where a fruit is hidden, its visible mask ends on the occluder's edge, inside the fruit's
    full (amodal) extent; where it is seen, the visible outline is the fruit's own edge and runs
    along the amodal mask's boundary. The amodal mask's boundary is itself a few pixels off (it
    is guessed behind the occluder) but it tells the two apart: kept are the points of ``edges``
    no deeper than ``band`` pixels inside ``amodal`` (distance to its nearest pixel outside).
    ``amodal`` covers the points' ROI, whose ``(0, 0)`` is its pixel ``origin`` ``(x, y)``: give
    it a few pixels beyond the ROI so its boundary there is known; beyond the array it is taken to
    go on (an image's frame is not a fruit's edge). :attr:`EdgePoints.enclose` keeps the whole
    outline (``edges.enclose``, or for a mask contour all its points), so a circle fitted on the
    kept points must still hold the visible mask.
    """
    m = np.ascontiguousarray(amodal, np.uint8)
    enclose = edges.points if edges.enclose is None else edges.enclose
    if not len(edges.points) or not m.any() or m.all():
        return EdgePoints(edges.points, edges.normals, edges.channel, edges.signed, enclose)
    depth = cv2.distanceTransform(m, cv2.DIST_L2, 5)
    xs = np.clip(np.rint(edges.points[:, 0] + origin[0]).astype(int), 0, m.shape[1] - 1)
    ys = np.clip(np.rint(edges.points[:, 1] + origin[1]).astype(int), 0, m.shape[0] - 1)
    keep = depth[ys, xs] <= band
    return EdgePoints(edges.points[keep], edges.normals[keep], edges.channel, edges.signed, enclose)
