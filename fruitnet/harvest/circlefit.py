"""Circle fitting on 2-D points: vectorised RANSAC, sigmoid refinement and least squares.

Zhu et al. (Biomimetics 2024, YOLOv5-RACF, Sect. 2.5) fit the apple contour with RANSAC over
3-point circle solves (1000 iterations, inlier ``|d - r| < ε``) and then refine with a sigmoid
weight ``Y = 1 / (1 + e^{α(d - r)})``, keeping points with ``Y > 0.5``. Read literally that
weight keeps every point *inside* the circle (``d < r``) however far from the contour it lies, so
fruitnet applies it to the residual magnitude, which is what the text describes ("assigns
different weights to fitting points and outliers"):

    Y_i = 1 / (1 + exp(α · (|d_i - r| - ε)))

``Y_i > 0.5`` exactly when ``|d_i - r| < ε``; the kept points are refitted by weighted
least squares with weights ``Y_i`` (algebraic Kåsa fit), the weights are recomputed from the new
circle a few times, and a final Gauss-Newton refit on the geometric distance removes the algebraic
fit's bias.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "CircleFit",
    "fit_circle_geometric",
    "fit_circle_kasa",
    "ransac_circle",
    "sigmoid_refine",
]


@dataclass
class CircleFit:
    """A fitted circle.

    Attributes:
        center: ``(x, y)`` centre.
        radius: Radius.
        inliers: Bool ``[N]`` mask of the points within ``ε`` of the circle.
        score: RANSAC support (inlier count of the best hypothesis).
    """

    center: np.ndarray
    radius: float
    inliers: np.ndarray
    score: int


def circumcircles(
    p1: np.ndarray, p2: np.ndarray, p3: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Circles through point triples ``[H, 2]`` each, solved in closed form for all at once.

    Equivalent to Zhu et al.'s (Biomimetics 2024) ``A X = B`` with ``A = [x y 1]``, ``B = x² + y²``.

    Returns:
        ``centers [H, 2]``, ``radii [H]`` and a bool ``ok [H]`` (False for collinear triples).
    """
    ax, ay = p1[:, 0], p1[:, 1]
    # translate to p1 for conditioning: the circle through (0,0), b, c
    bx, by = p2[:, 0] - ax, p2[:, 1] - ay
    cx, cy = p3[:, 0] - ax, p3[:, 1] - ay
    d = 2.0 * (bx * cy - by * cx)
    b2, c2 = bx * bx + by * by, cx * cx + cy * cy
    ok = np.abs(d) > 1e-9 * np.maximum(b2 + c2, 1e-12)
    d = np.where(ok, d, 1.0)
    ux = (cy * b2 - by * c2) / d
    uy = (bx * c2 - cx * b2) / d
    centers = np.stack([ux + ax, uy + ay], axis=1)
    return centers, np.sqrt(ux * ux + uy * uy), ok


def ransac_circle(
    points: np.ndarray,
    epsilon: float = 1.5,
    iterations: int = 1000,
    radius_range: tuple[float, float] = (0.0, np.inf),
    normals: np.ndarray | None = None,
    normal_cos: float = 0.8,
    max_score_points: int = 400,
    center_region: tuple[float, float, float, float] | None = None,
    rng: np.random.Generator | None = None,
    signed: bool = False,
    max_outside: float | None = None,
    outside_points: np.ndarray | None = None,
) -> CircleFit | None:
    """RANSAC circle with every hypothesis scored at once (no per-hypothesis Python loop).

    Args:
        points: ``[N, 2]`` points.
        epsilon: Inlier band ``|d - r| < ε``.
        iterations: Number of 3-point hypotheses.
        radius_range: Hypotheses with a radius outside ``[lo, hi]`` are discarded.
        normals: Optional ``[N, 2]`` unit edge normals (image gradient directions). When given,
            a point only supports a circle when its normal is within ``acos(normal_cos)`` of the
            radial direction, which rejects straight occluder edges crossing the circle.
        normal_cos: Cosine threshold for ``normals``.
        max_score_points: Hypotheses are scored on at most this many points (evenly strided);
            the inlier mask of the winner is computed on all points.
        center_region: Optional ``x1, y1, x2, y2``; hypotheses centred outside are discarded.
        rng: Random generator (default: seeded 0, so results are reproducible).
        signed: ``normals`` point *outwards* (a mask contour): a supporting point's normal must
            point away from the centre. This rejects the concave arcs a mask gets where another
            round fruit hides it, which unsigned normals would accept.
        max_outside: When set, hypotheses leaving more than this fraction of the points farther
            than ``r + ε`` from their centre are discarded. For the contour of a visible mask,
            which must lie inside the fruit's disc, this rejects the small circles a leaf's
            convex edge and a stretch of fruit contour can make.
        outside_points: ``[M, 2]`` points ``max_outside`` is measured on instead of ``points``
            (image edges near a predicted mask fit the circle, the mask's own contour must lie
            inside it).

    Returns:
        The best :class:`CircleFit`, or ``None`` when there are fewer than 3 points or no valid
        hypothesis.
    """
    pts = np.asarray(points, np.float64).reshape(-1, 2)
    n = len(pts)
    if n < 3:
        return None
    rng = np.random.default_rng(0) if rng is None else rng
    idx = rng.integers(0, n, size=(iterations, 3))
    centers, radii, ok = circumcircles(pts[idx[:, 0]], pts[idx[:, 1]], pts[idx[:, 2]])
    distinct = (idx[:, 0] != idx[:, 1]) & (idx[:, 1] != idx[:, 2]) & (idx[:, 0] != idx[:, 2])
    ok &= distinct & (radii >= radius_range[0]) & (radii <= radius_range[1])
    if center_region is not None:
        x1, y1, x2, y2 = center_region
        cx, cy = centers[:, 0], centers[:, 1]
        ok &= (cx >= x1) & (cx <= x2) & (cy >= y1) & (cy <= y2)
    if not ok.any():
        return None
    centers, radii = centers[ok], radii[ok]
    step = max(1, int(np.ceil(n / max_score_points)))
    sub_normals = None if normals is None else normals[::step]
    sub = pts[::step]
    if max_outside is None:
        score = _support(sub, centers, radii, epsilon, sub_normals, normal_cos, signed).sum(1)
    else:
        if outside_points is None or not len(outside_points):
            support, outside = _support(
                sub, centers, radii, epsilon, sub_normals, normal_cos, signed, with_outside=True
            )
        else:
            support = _support(sub, centers, radii, epsilon, sub_normals, normal_cos, signed)
            enclosed = np.asarray(outside_points, np.float64).reshape(-1, 2)
            enclosed = enclosed[:: max(1, int(np.ceil(len(enclosed) / max_score_points)))]
            outside = _support(enclosed, centers, radii, epsilon, None, 0.0, with_outside=True)[1]
        score = np.where(outside.mean(1) <= max_outside, support.sum(1), -1)
        if score.max() < 0:
            return None
    best = int(np.argmax(score))
    inliers = _support(
        pts, centers[best : best + 1], radii[best : best + 1], epsilon, normals, normal_cos, signed
    )[0]
    return CircleFit(centers[best].copy(), float(radii[best]), inliers, int(score[best]))


def _support(
    pts: np.ndarray,
    centers: np.ndarray,
    radii: np.ndarray,
    epsilon: float,
    normals: np.ndarray | None,
    normal_cos: float,
    signed: bool = False,
    with_outside: bool = False,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Bool ``[H, N]``: point ``n`` lies within ``ε`` of circle ``h`` (and is radially oriented).

    With ``with_outside`` also returns the bool ``[H, N]`` of points beyond ``r + ε``.

    Squared distances come from one matrix product (``|p|² - 2 c·p + |c|²``) and the tests are
    done on squares, so no square root is taken over the ``[H, N]`` grid. Coordinates are taken
    relative to the points' mean to keep the float32 products accurate.
    """
    mean = pts.mean(0)
    p = (pts - mean).astype(np.float32)
    c = (centers - mean).astype(np.float32)
    d2 = c @ (-2.0 * p.T)  # in-place from here on: the [H, N] grid is the hot path
    d2 += (p * p).sum(1)[None, :]
    d2 += (c * c).sum(1)[:, None]
    lo = np.maximum(radii - epsilon, 0.0).astype(np.float32) ** 2
    hi = (radii + epsilon).astype(np.float32) ** 2
    near = d2 > lo[:, None]
    near &= d2 < hi[:, None]
    if normals is not None:
        nrm = np.asarray(normals, np.float32)
        dot = c @ (-nrm.T)
        dot += (p * nrm).sum(1)[None, :]  # (p - c) · n
        if signed:
            near &= dot > 0
        np.multiply(dot, dot, out=dot)
        near &= dot >= np.float32(normal_cos**2) * d2
    if with_outside:
        return near, d2 >= hi[:, None]
    return near


def fit_circle_kasa(
    points: np.ndarray, weights: np.ndarray | None = None
) -> tuple[np.ndarray, float] | None:
    """Algebraic (Kåsa) least-squares circle: minimise ``Σ w (x² + y² + D x + E y + F)²``.

    Returns:
        ``(center, radius)`` or ``None`` for fewer than 3 points or a degenerate system.
    """
    pts = np.asarray(points, np.float64).reshape(-1, 2)
    if len(pts) < 3:
        return None
    w = np.ones(len(pts)) if weights is None else np.asarray(weights, np.float64)
    mean = (pts * w[:, None]).sum(0) / w.sum()
    x, y = (pts - mean).T
    a = np.stack([x, y, np.ones_like(x)], axis=1)
    b = -(x * x + y * y)
    sol = _weighted_solve(a, b, w)
    if sol is None:
        return None
    cx, cy = -sol[0] / 2, -sol[1] / 2
    r2 = cx * cx + cy * cy - sol[2]
    if not r2 > 0:
        return None
    return np.array([cx, cy]) + mean, float(np.sqrt(r2))


def _weighted_solve(a: np.ndarray, b: np.ndarray, w: np.ndarray) -> np.ndarray | None:
    """Weighted least squares through the 3×3 normal equations (``None`` if singular)."""
    aw = a * w[:, None]
    ata = aw.T @ a
    if abs(np.linalg.det(ata)) < 1e-12 * max(np.abs(ata).max(), 1e-12) ** 3:
        return None
    return np.linalg.solve(ata, aw.T @ b)


def fit_circle_geometric(
    points: np.ndarray,
    center: np.ndarray,
    radius: float,
    weights: np.ndarray | None = None,
    steps: int = 5,
) -> tuple[np.ndarray, float]:
    """Gauss-Newton on the geometric residual ``d_i - r`` from an initial circle."""
    pts = np.asarray(points, np.float64).reshape(-1, 2)
    w = np.ones(len(pts)) if weights is None else np.asarray(weights, np.float64)
    c, r = np.asarray(center, np.float64).copy(), float(radius)
    for _ in range(steps):
        diff = pts - c
        d = np.maximum(np.hypot(diff[:, 0], diff[:, 1]), 1e-12)
        jac = np.stack([-diff[:, 0] / d, -diff[:, 1] / d, -np.ones_like(d)], axis=1)
        delta = _weighted_solve(jac, -(d - r), w)
        if delta is None:
            break
        c, r = c + delta[:2], r + delta[2]
        if np.abs(delta).max() < 1e-4:
            break
    return c, float(abs(r))


def sigmoid_weights(
    points: np.ndarray, center: np.ndarray, radius: float, alpha: float, epsilon: float
) -> np.ndarray:
    """``Y = 1 / (1 + exp(α (|d - r| - ε)))`` for every point (see the module docstring)."""
    d = np.hypot(points[:, 0] - center[0], points[:, 1] - center[1])
    z = np.clip(alpha * (np.abs(d - radius) - epsilon), -50, 50)
    return 1.0 / (1.0 + np.exp(z))


def sigmoid_refine(
    points: np.ndarray,
    center: np.ndarray,
    radius: float,
    alpha: float = 2.0,
    epsilon: float = 1.5,
    rounds: int = 3,
    geometric: bool = True,
) -> tuple[np.ndarray, float, np.ndarray]:
    """Re-weight points with :func:`sigmoid_weights`, keep ``Y > 0.5`` and refit, ``rounds`` times.

    Each round refits by weighted Kåsa least squares (one 3×3 solve); with ``geometric`` the last
    kept points are then refitted once by Gauss-Newton on the geometric distance, which removes
    the algebraic fit's small bias at a fraction of the cost of iterating it every round.

    Returns:
        ``(center, radius, kept)`` where ``kept`` is the bool mask of the last round. The input
        circle is returned unchanged if a round keeps fewer than 3 points.
    """
    pts = np.asarray(points, np.float64).reshape(-1, 2)
    c, r = np.asarray(center, np.float64), float(radius)
    kept = np.zeros(len(pts), bool)
    for _ in range(rounds):
        y = sigmoid_weights(pts, c, r, alpha, epsilon)
        keep = y > 0.5
        if keep.sum() < 3:
            break
        fit = fit_circle_kasa(pts[keep], y[keep])
        if fit is None:
            break
        kept, (c, r) = keep, fit
    if geometric and kept.sum() >= 3:
        y = sigmoid_weights(pts[kept], c, r, alpha, epsilon)
        c, r = fit_circle_geometric(pts[kept], c, r, y)
    return c, r, kept
