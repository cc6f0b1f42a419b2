"""Diameter of drawn shaded fruit discs, millimetres from sphere depth, and bad input."""

import numpy as np
import pytest

from fruitnet.harvest.diameter import DiameterParams, contour_coverage, estimate_diameter
from fruitnet.harvest.edges import confirmed_edges, guided_edges, mask_edges

from .scenes import coarse_mask, make_scene


@pytest.mark.parametrize("occluder", [0.0, 0.15, 0.3])
def test_diameter_px_within_one_percent(occluder):
    s = make_scene(radius=48.0, occluder_frac=occluder, seed=2)
    res = estimate_diameter(s.image, s.box)
    assert res.valid, res.reason
    assert abs(res.diameter_px - 2 * s.radius) / (2 * s.radius) < 0.01
    assert np.hypot(res.center_px[0] - s.center[0], res.center_px[1] - s.center[1]) < 0.75
    # coverage tracks the unoccluded arc
    hidden_arc = 2 * np.arccos(1 - 2 * occluder) / (2 * np.pi) if occluder else 0.0
    assert abs(res.inlier_ratio - (1 - hidden_arc)) < 0.12


def test_diameter_from_mask_contour():
    s = make_scene(radius=40.0, occluder_frac=0.3, seed=5)
    res = estimate_diameter(s.image, s.box, params=DiameterParams(source="mask"), mask=s.visible)
    assert res.valid and res.channel == "mask"
    assert abs(res.diameter_px - 2 * s.radius) < 0.6


def test_millimetres_use_the_centre_depth(scene):
    res = estimate_diameter(scene.image, scene.box, scene.depth, scene.camera)
    assert abs(res.depth_mm - scene.depth_center_mm) / scene.depth_center_mm < 0.01
    assert abs(res.diameter_mm - scene.diameter_mm) / scene.diameter_mm < 0.02
    # the surface depth of Zhu et al. (Biomimetics 2024) under-reports by about D / (2 Z)
    surf = estimate_diameter(
        scene.image, scene.box, scene.depth, scene.camera, DiameterParams(depth_reference="surface")
    )
    expected = scene.diameter_mm * (1 - 0.9 * scene.diameter_mm / 2 / scene.depth_center_mm)
    assert surf.diameter_mm < scene.diameter_mm * 0.95
    assert abs(surf.diameter_mm - expected) / scene.diameter_mm < 0.03


def test_leaf_in_front_does_not_pull_the_depth_with_a_mask():
    s = make_scene(radius=45.0, occluder_frac=0.6, seed=3)  # leaf covers the centre
    plain = estimate_diameter(s.image, s.box, s.depth, s.camera)
    masked = estimate_diameter(s.image, s.box, s.depth, s.camera, mask=s.visible)
    assert abs(masked.diameter_mm - s.diameter_mm) / s.diameter_mm < 0.02
    assert abs(plain.diameter_mm - s.diameter_mm) / s.diameter_mm > 0.05


def test_reproducible_with_fixed_seed(scene):
    a = estimate_diameter(scene.image, scene.box)
    b = estimate_diameter(scene.image, scene.box)
    assert a.diameter_px == b.diameter_px


@pytest.mark.parametrize(
    ("box", "reason"),
    [
        ([10, 10, 10, 40], "empty box"),
        ([400, 10, 450, 60], "outside"),
        ([np.nan, 0, 10, 10], "finite"),
        ([1, 2, 3], "4 finite"),
    ],
)
def test_bad_boxes_are_invalid_with_reason(scene, box, reason):
    res = estimate_diameter(scene.image, box)
    assert not res.valid and reason in res.reason and res.diameter_px is None


def test_no_edges_and_missing_depth_or_intrinsics(scene):
    flat = np.full_like(scene.image, 120)
    res = estimate_diameter(flat, scene.box)
    assert not res.valid and "edge points" in res.reason and res.diameter_px is None
    zero = np.zeros_like(scene.depth)
    res = estimate_diameter(scene.image, scene.box, zero, scene.camera)
    assert res.valid and res.diameter_mm is None and "no valid depth" in res.mm_reason
    res = estimate_diameter(scene.image, scene.box, scene.depth, None)
    assert res.valid and res.diameter_mm is None and "intrinsics" in res.mm_reason
    res = estimate_diameter(scene.image, scene.box, scene.depth[:10], scene.camera)
    assert res.diameter_mm is None and "does not match" in res.mm_reason


def test_contour_coverage():
    t = np.linspace(0, np.pi, 500)
    half = np.stack([np.cos(t), np.sin(t)], 1) * 10
    assert abs(contour_coverage(half, np.zeros(2)) - 0.5) < 0.03
    assert contour_coverage(np.zeros((0, 2)), np.zeros(2)) == 0.0


@pytest.mark.parametrize("occluder", [0.0, 0.3])
def test_guided_source_fits_the_image_edges_a_coarse_mask_points_at(occluder):
    s = make_scene(radius=16.0, occluder_frac=occluder, seed=1)
    mask = coarse_mask(s.visible)
    iou = (mask & s.visible).sum() / (mask | s.visible).sum()
    assert 0.8 < iou < 0.92  # as coarse as a yolov8n-seg mask of a 32 px fruit

    def fit(source):
        res = estimate_diameter(s.image, s.box, params=DiameterParams(source=source), mask=mask)
        assert res.valid, res.reason
        off = np.hypot(res.center_px[0] - s.center[0], res.center_px[1] - s.center[1])
        return res, off, abs(res.radius_px - s.radius)

    guided, g_off, g_dr = fit("guided")
    _, m_off, _ = fit("mask")
    assert guided.channel.startswith("guided:")
    assert g_off < 0.3 and g_dr < 0.3  # the image's edges, not the mask's outline
    assert m_off > 1.0  # the mask's own contour carries its offset


def test_guided_edges_keep_points_near_the_mask_and_point_out_of_it():
    s = make_scene(radius=20.0, seed=3)
    x1, y1, x2, y2 = (int(v) for v in s.box)
    roi, mask = s.image[y1 - 5 : y2 + 5, x1 - 5 : x2 + 5], coarse_mask(s.visible)
    mask = mask[y1 - 5 : y2 + 5, x1 - 5 : x2 + 5]
    edges = guided_edges(roi, mask, band=2.5)
    assert edges.signed and len(edges.points) > 40 and len(edges.enclose) > 40
    centre = np.array(s.center) - (x1 - 5, y1 - 5)
    radial = edges.points - centre
    dist = np.hypot(radial[:, 0], radial[:, 1])
    assert np.all(np.abs(dist - s.radius) < 3.5)  # within the band of the (shifted) outline
    assert np.mean((radial * edges.normals).sum(1) > 0.8 * dist) > 0.95  # outwards
    # no mask, no points
    assert len(guided_edges(roi, np.zeros_like(mask)).points) == 0


def test_a_shared_cache_extracts_once_and_changes_nothing(monkeypatch):
    import fruitnet.harvest.diameter as dia

    s = make_scene(radius=16.0, occluder_frac=0.3, seed=1)
    mask = coarse_mask(s.visible, shift=0)
    sources = ("mask", "guided", "edges")
    alone = [estimate_diameter(s.image, s.box, params=DiameterParams(source=k), mask=mask)
             for k in sources]  # fmt: skip
    calls = {"extract": 0, "mask": 0}
    for name, key in (("extract_edges", "extract"), ("mask_edges", "mask")):
        real = getattr(dia, name)

        def counted(*a, _real=real, _key=key, **k):
            calls[_key] += 1
            return _real(*a, **k)

        monkeypatch.setattr(dia, name, counted)
    cache: dict = {}
    shared = [estimate_diameter(s.image, s.box, params=DiameterParams(source=k), mask=mask,
                                cache=cache) for k in sources]  # fmt: skip
    assert calls == {"extract": 1, "mask": 1}
    for a, b in zip(alone, shared):
        assert a.valid and b.valid and a.channel == b.channel
        assert a.center_px == b.center_px and a.radius_px == b.radius_px


def test_a_repeated_call_on_a_shared_cache_reuses_its_circle(monkeypatch):
    import fruitnet.harvest.diameter as dia

    s = make_scene(radius=20.0, occluder_frac=0.3, seed=3)
    mask = coarse_mask(s.visible, shift=0)
    amodal = s.amodal.copy()
    fits = []
    real = dia._fit_circle
    monkeypatch.setattr(dia, "_fit_circle", lambda *a: (fits.append(1), real(*a))[1])
    params = DiameterParams(source="mask")
    alone = estimate_diameter(s.image, s.box, s.depth, s.camera, params, mask, amodal=amodal)
    n_alone = len(fits)
    cache: dict = {}
    first = estimate_diameter(s.image, s.box, s.depth, s.camera, params, mask, cache=cache,
                              amodal=amodal)  # fmt: skip
    again = estimate_diameter(s.image, s.box, params=params, mask=mask, cache=cache,
                              amodal=amodal)  # fmt: skip
    assert len(fits) == 2 * n_alone  # the second call on the cache fitted nothing
    assert alone.valid and first == alone
    assert again.center_px == alone.center_px and again.radius_px == alone.radius_px
    # millimetres are per call: the cached circle is not the first call's result
    assert first.diameter_mm is not None and again.diameter_mm is None and again is not first
    # a different box, other parameters or another amodal mask fit again
    shifted = np.asarray(s.box) + [1.0, 0.0, 1.0, 0.0]
    estimate_diameter(s.image, shifted, params=params, mask=mask, cache=cache, amodal=amodal)
    estimate_diameter(s.image, s.box, params=DiameterParams(source="mask", epsilon=2.0),
                      mask=mask, cache=cache, amodal=amodal)  # fmt: skip
    estimate_diameter(s.image, s.box, params=params, mask=mask, cache=cache, amodal=amodal.copy())
    assert len(fits) > 2 * n_alone + 2


def test_confirmed_edges_drop_the_outline_an_occluder_cuts():
    s = make_scene(radius=30.0, occluder_frac=0.4, seed=2)
    x1, y1, x2, y2 = (int(v) for v in s.box)
    roi = (slice(y1 - 4, y2 + 4), slice(x1 - 4, x2 + 4))
    contour = mask_edges(s.visible[roi])
    centre = np.array(s.center) - (x1 - 4, y1 - 4)
    leaf_x = s.center[0] + s.radius - 2 * s.radius * 0.4 - (x1 - 4)  # the cut, in ROI x
    kept = confirmed_edges(contour, s.amodal[roi], band=2.0)
    on_arc = np.abs(np.hypot(*(contour.points - centre).T) - s.radius) < 1.0
    on_cut = np.abs(contour.points[:, 0] - leaf_x) < 1.0
    assert on_cut.sum() > 20 and on_arc.sum() > 80
    r = np.hypot(*(kept.points - centre).T)
    assert np.all(np.abs(r - s.radius) < 2.5)  # only the fruit's own edge is left...
    assert len(kept.points) >= on_arc.sum() - 8  # ...nearly all of it (a corner may go)
    np.testing.assert_array_equal(kept.enclose, contour.points)  # the circle must hold it all
    # a coarse amodal mask, two pixels off, still tells the arc from the cut
    off = confirmed_edges(contour, np.roll(s.amodal, (2, -2), (0, 1))[roi], band=2.0)
    cut_kept = np.abs(off.points[:, 0] - leaf_x) < 1.0  # only where the cut meets the arc
    assert cut_kept.sum() < 0.2 * on_cut.sum() and len(off.points) > 0.5 * on_arc.sum()
    # an empty amodal mask confirms nothing away: all points stay
    assert len(confirmed_edges(contour, np.zeros_like(s.amodal[roi])).points) == len(contour.points)


@pytest.mark.parametrize("source", ["mask", "guided"])
def test_diameter_with_an_amodal_mask_fits_the_confirmed_outline(source):
    s = make_scene(radius=24.0, occluder_frac=0.45, seed=4)
    mask = coarse_mask(s.visible, shift=0)
    p = DiameterParams(source=source)
    plain = estimate_diameter(s.image, s.box, params=p, mask=mask)
    conf = estimate_diameter(s.image, s.box, params=p, mask=mask, amodal=s.amodal)
    assert plain.valid and conf.valid
    assert conf.n_points < plain.n_points  # the cut's points were left out
    assert abs(conf.radius_px - s.radius) < 1.0
    np.testing.assert_allclose(conf.center_px, s.center, atol=1.0)
    # an amodal mask that confirms too few points (all lie deep inside it): the whole outline
    huge = make_scene(radius=120.0, center=s.center).amodal
    again = estimate_diameter(s.image, s.box, params=p, mask=mask, amodal=huge)
    assert (again.center_px, again.radius_px, again.n_points) == (
        plain.center_px, plain.radius_px, plain.n_points
    )  # fmt: skip
    # the image edges alone take no mask, so no amodal mask either
    e = DiameterParams(source="edges")
    edges = estimate_diameter(s.image, s.box, params=e, mask=mask, amodal=s.amodal)
    assert edges.n_points == estimate_diameter(s.image, s.box, params=e).n_points
