"""Circle fitting: closed-form circumcircles, vectorised RANSAC, sigmoid refinement."""

import numpy as np

from fruitnet.harvest.circlefit import (
    circumcircles,
    fit_circle_geometric,
    fit_circle_kasa,
    ransac_circle,
    sigmoid_refine,
    sigmoid_weights,
)


def _circle_points(cx, cy, r, n, arc=2 * np.pi, noise=0.0, seed=0):
    rng = np.random.default_rng(seed)
    t = rng.uniform(0, arc, n)
    pts = np.stack([cx + r * np.cos(t), cy + r * np.sin(t)], 1)
    return pts + rng.normal(0, noise, pts.shape), np.stack([np.cos(t), np.sin(t)], 1)


def test_circumcircles_exact_and_collinear():
    p1 = np.array([[0.0, 0.0], [0.0, 0.0]])
    p2 = np.array([[2.0, 0.0], [1.0, 1.0]])
    p3 = np.array([[0.0, 2.0], [2.0, 2.0]])  # second triple is collinear
    centers, radii, ok = circumcircles(p1, p2, p3)
    np.testing.assert_allclose(centers[0], [1.0, 1.0])
    np.testing.assert_allclose(radii[0], np.sqrt(2))
    assert ok.tolist() == [True, False]


def test_ransac_ignores_half_outliers():
    pts, normals = _circle_points(40.0, 30.0, 20.0, 200, noise=0.3)
    rng = np.random.default_rng(1)
    outliers = rng.uniform(0, 80, (200, 2))
    fit = ransac_circle(np.concatenate([pts, outliers]), epsilon=1.0)
    np.testing.assert_allclose(fit.center, [40, 30], atol=0.5)
    assert abs(fit.radius - 20) < 0.5
    assert fit.inliers[:200].mean() > 0.9 and fit.inliers[200:].mean() < 0.1


def test_ransac_normals_reject_a_straight_edge():
    arc, normals = _circle_points(50.0, 50.0, 25.0, 120, arc=np.pi)
    # a long straight occluder edge with normals along x: many points, but not radial
    line = np.stack([np.full(200, 60.0), np.linspace(20, 80, 200)], 1)
    pts = np.concatenate([arc, line])
    nrm = np.concatenate([normals, np.tile([1.0, 0.0], (200, 1))])
    fit = ransac_circle(pts, epsilon=1.0, radius_range=(10, 40), normals=nrm)
    assert abs(fit.radius - 25) < 0.5
    assert not fit.inliers[120:].any()


def test_ransac_is_reproducible_and_handles_too_few_points():
    pts, _ = _circle_points(0, 0, 10, 50, noise=0.5)
    a = ransac_circle(pts, rng=np.random.default_rng(3))
    b = ransac_circle(pts, rng=np.random.default_rng(3))
    assert a.radius == b.radius
    assert ransac_circle(pts[:2]) is None


def test_kasa_and_geometric_fits():
    pts, _ = _circle_points(5.0, -3.0, 12.0, 60)
    c, r = fit_circle_kasa(pts)
    np.testing.assert_allclose(c, [5, -3], atol=1e-9)
    assert abs(r - 12) < 1e-9
    c2, r2 = fit_circle_geometric(pts, c + 0.7, r - 0.5)
    np.testing.assert_allclose(c2, [5, -3], atol=1e-6)
    assert abs(r2 - 12) < 1e-6
    assert fit_circle_kasa(pts[:2]) is None


def test_sigmoid_weights_symmetric_and_refine_drops_far_points():
    pts = np.array([[11.0, 0.0], [9.0, 0.0], [10.0, 0.0], [14.0, 0.0]])
    y = sigmoid_weights(pts, np.zeros(2), 10.0, alpha=2.0, epsilon=1.5)
    assert abs(y[0] - y[1]) < 1e-12  # |d - r| only, both sides alike
    assert y[2] > y[0] > 0.5 > y[3]
    arc, _ = _circle_points(0, 0, 30, 100, noise=0.2)
    far = np.array([[0.0, 20.0], [5.0, 24.0]])  # inside the circle, far from it
    c, r, kept = sigmoid_refine(np.concatenate([arc, far]), np.array([0.5, -0.4]), 29.0)
    assert abs(r - 30) < 0.1 and not kept[-2:].any()


def test_signed_normals_and_enclosure_for_mask_contours():
    # contour of a disc (r 20 at the origin) bitten by a bigger disc (r 15 at x = 25): the
    # bite is a concave arc whose outward normals point at the biting circle's centre
    outer, n_outer = _circle_points(0.0, 0.0, 20.0, 400)
    keep = np.hypot(outer[:, 0] - 25, outer[:, 1]) > 15
    t = np.linspace(0, 2 * np.pi, 400)
    bite = np.stack([25 + 15 * np.cos(t), 15 * np.sin(t)], 1)
    inside = np.hypot(bite[:, 0], bite[:, 1]) < 20
    bite_n = -np.stack([np.cos(t), np.sin(t)], 1)  # outward for the bitten mask
    pts = np.concatenate([outer[keep], bite[inside]])
    nrm = np.concatenate([n_outer[keep], bite_n[inside]])
    fit = ransac_circle(pts, 1.0, normals=nrm, signed=True, max_outside=0.05)
    assert abs(fit.radius - 20) < 0.5 and np.hypot(*fit.center) < 0.5
    # a circle through the bite alone leaves most of the contour outside: rejected
    only_bite = ransac_circle(pts, 1.0, radius_range=(10, 17), normals=nrm, max_outside=0.05)
    assert only_bite is None


def test_enclosure_is_measured_on_outside_points_when_given():
    arc, n_arc = _circle_points(0.0, 0.0, 20.0, 200)
    held = _circle_points(0.0, 0.0, 18.0, 100)[0]  # a mask contour inside the circle
    fit = ransac_circle(arc, 1.0, normals=n_arc, signed=True, max_outside=0.05,
                        outside_points=held)  # fmt: skip
    assert abs(fit.radius - 20) < 0.3
    # a contour that reaches beyond every circle through the points rules them all out
    wide = _circle_points(0.0, 0.0, 24.0, 100)[0]
    assert ransac_circle(arc, 1.0, radius_range=(0, 22), max_outside=0.05,
                         outside_points=wide) is None  # fmt: skip
    # the points themselves would pass: the constraint reads outside_points, not points
    assert ransac_circle(arc, 1.0, radius_range=(0, 22), max_outside=0.05) is not None
