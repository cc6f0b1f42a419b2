"""Occlusion estimates on drawn scenes, fusion-weight calibration and the decision rule."""

import numpy as np
import pytest

from fruitnet.harvest.occlusion import (
    OcclusionParams,
    calibrate_occlusion,
    enclosing_circle,
    fuse_occlusion,
    occlusion_rate,
)
from fruitnet.harvest.perception import Action, decide

from .scenes import coarse_mask, make_scene


@pytest.mark.parametrize("occluder", [0.2, 0.35, 0.5])
def test_colour_and_mask_estimates_match_truth(occluder):
    s = make_scene(radius=45.0, occluder_frac=occluder, seed=1)
    res = occlusion_rate(s.image, s.box, s.visible)
    assert res.valid and res.circle_source == "median_of_3"  # contour, guided and image edges
    assert abs(res.mask - s.occlusion) < 0.02
    fit = occlusion_rate(s.image, s.box, s.visible, OcclusionParams(circle="fit"))
    assert fit.circle_source == "mask_fit" and abs(fit.mask - s.occlusion) < 0.02
    assert abs(res.colour - s.occlusion) < 0.04
    assert res.fused == pytest.approx(0.6 * res.colour + 0.4 * res.mask)


def test_colour_only_uses_the_image_circle_and_given_circle():
    s = make_scene(radius=45.0, occluder_frac=0.35, seed=1)
    res = occlusion_rate(s.image, s.box)
    assert res.circle_source == "fit" and res.mask is None and res.fused == res.colour
    assert abs(res.colour - s.occlusion) < 0.04
    given = occlusion_rate(s.image, s.box, circle=(*s.center, s.radius))
    assert given.circle_source == "given" and abs(given.colour - s.occlusion) < 0.03


def test_hue_ranges_are_parameters():
    s = make_scene(radius=40.0, colour=(150, 200, 40), occluder_frac=0.0)  # yellow-green, H≈38
    red = occlusion_rate(s.image, s.box, circle=(*s.center, s.radius))
    assert red.colour is None and "hue_ranges" in red.reason and not red.valid
    green = occlusion_rate(
        s.image, s.box, circle=(*s.center, s.radius), params=OcclusionParams(hue_ranges=((33, 45),))
    )
    assert green.colour == pytest.approx(0.001)  # unoccluded: negligible → 0.1 %


def test_corrections_and_negligible_rule():
    s = make_scene(radius=45.0, occluder_frac=0.35, seed=1)
    base = occlusion_rate(s.image, s.box, s.visible)
    seed_like = occlusion_rate(
        s.image, s.box, s.visible, params=OcclusionParams(alpha_r2=0.1, k=0.9, alpha_r1=0.02)
    )
    raw = base.mask
    assert seed_like.mask == pytest.approx(raw + 0.1 * (0.6 - raw))
    assert seed_like.colour == pytest.approx(1 - 0.9 * (1 - base.colour) + 0.02, abs=1e-9)
    clean = make_scene(radius=45.0, occluder_frac=0.0)
    assert occlusion_rate(clean.image, clean.box, clean.visible).fused == 0.001


def test_bad_input_is_invalid_with_reason(scene):
    assert "empty box" in occlusion_rate(scene.image, [5, 5, 5, 50]).reason
    assert "outside" in occlusion_rate(scene.image, [900, 900, 950, 950]).reason
    bad_mask = occlusion_rate(scene.image, scene.box, np.ones((4, 4), bool))
    assert not bad_mask.valid and "mask shape" in bad_mask.reason
    flat = np.full_like(scene.image, 100)
    res = occlusion_rate(flat, scene.box)
    assert not res.valid and res.fused is None and "no reference circle" in res.reason


def test_enclosing_circle_and_fusion():
    m = np.zeros((50, 50), bool)
    m[10:31, 10:31] = True
    cx, cy, r = enclosing_circle(m)
    assert (cx, cy) == pytest.approx((20, 20), abs=0.01) and r == pytest.approx(
        10 * 2**0.5 + 0.5, abs=0.02
    )
    assert enclosing_circle(np.zeros((5, 5), bool)) is None
    assert fuse_occlusion(0.2, None) == 0.2 and fuse_occlusion(None, 0.3) == 0.3
    assert fuse_occlusion(0.2, 0.4, (0.5, 0.5)) == pytest.approx(0.3)


def test_calibration_finds_the_best_weight():
    rng = np.random.default_rng(0)
    truth = rng.uniform(0.1, 0.9, 60)
    colour = truth + rng.normal(0, 0.15, 60)  # poor
    mask = truth + rng.normal(0, 0.03, 60)  # good
    cal = calibrate_occlusion(list(zip(colour, mask, truth)))
    assert cal.weights == (0.1, 0.9) and len(cal.grid) == 9 and cal.n_samples == 60
    brute = min(
        np.sqrt(np.mean((w * colour + (1 - w) * mask - truth) ** 2)) for w in np.arange(1, 10) / 10
    )
    assert cal.rmse == pytest.approx(brute)
    swapped = calibrate_occlusion(list(zip(mask, colour, truth)))
    assert swapped.weights == (0.9, 0.1)
    with pytest.raises(ValueError, match="both"):
        calibrate_occlusion([(None, 0.2, 0.3)])


@pytest.mark.parametrize(
    ("conf", "occ", "exploring", "action"),
    [
        (0.9, 0.1, False, Action.HARVEST),
        (0.5, 0.1, False, Action.EXPLORE),
        (0.9, 0.5, False, Action.EXPLORE),
        (0.6, 0.4, False, Action.HARVEST),  # thresholds are strict: < 0.6, > 0.4
        (0.7, None, False, Action.HARVEST),
        (0.79, 0.5, True, Action.EXPLORE),
        (0.8, 0.5, True, Action.STOP),
    ],
)
def test_active_perception_rule(conf, occ, exploring, action):
    d = decide(conf, occ, exploring)
    assert d.action is action and d.reason
    assert d.to_dict()["action"] == action.value


def test_fruit_hidden_by_another_fruit():
    # a second red disc in front: the colour estimate cannot see it (same hue), the mask can,
    # and the mask-contour circle must not lock on the occluder's concave arc
    s = make_scene(radius=40.0, center=(150.0, 120.0))
    yy, xx = np.mgrid[: s.image.shape[0], : s.image.shape[1]]
    front = (xx - 200.0) ** 2 + (yy - 120.0) ** 2 <= 35.0**2
    s.image[front] = (190, 30, 25)
    visible = s.amodal & ~front
    truth = 1 - visible.sum() / s.amodal.sum()
    for circle in ("median", "fit"):
        res = occlusion_rate(s.image, s.box, visible, OcclusionParams(circle=circle))
        assert res.circle_source == {"median": "median_of_3", "fit": "mask_fit"}[circle]
        assert abs(res.circle[2] - 40.0) < 0.7 and abs(res.mask - truth) < 0.02
    assert truth > 0.15 and res.colour < 0.01  # the documented blind spot of the colour method


def test_median_disc_outvotes_one_wrong_fit(monkeypatch):
    # a predicted mask's contour fit can lock on a much larger circle (a spill onto a leaf or a
    # neighbour); the element-wise median of the three fits keeps the two that agree
    import fruitnet.harvest.occlusion as occ
    from fruitnet.harvest.diameter import DiameterResult

    s = make_scene(radius=16.0, occluder_frac=0.3, seed=2)
    mask = coarse_mask(s.visible, shift=0)
    cx, cy = s.center
    fits = {"mask": (cx + 7.0, cy - 7.0, 24.0), "guided": (cx + 0.2, cy, 16.1),
            "edges": (cx, cy - 0.1, 15.9)}  # fmt: skip
    seen = []

    def fake(image, box, params=None, mask=None, cache=None, amodal=None):
        seen.append(params.source)
        x, y, r = fits[params.source]
        return DiameterResult(center_px=(x, y), radius_px=r, diameter_px=2 * r, valid=True)

    monkeypatch.setattr(occ, "estimate_diameter", fake)
    res = occlusion_rate(s.image, s.box, mask)
    assert sorted(seen) == ["edges", "guided", "mask"] and res.circle_source == "median_of_3"
    assert res.circle == pytest.approx((cx + 0.2, cy - 0.1, 16.1))
    fits["guided"] = None  # an invalid fit drops out: the median of the other two
    fake_invalid = fake

    def some_invalid(image, box, params=None, mask=None, cache=None, amodal=None):
        if fits[params.source] is None:
            return DiameterResult(reason="no circle")
        return fake_invalid(image, box, params, mask)

    monkeypatch.setattr(occ, "estimate_diameter", some_invalid)
    res = occlusion_rate(s.image, s.box, mask)
    assert res.circle_source == "median_of_2"
    assert res.circle == pytest.approx((cx + 3.5, cy - 3.55, 19.95))


def test_amodal_mask_confirms_the_disc_outline_and_picks_the_value():
    s = make_scene(radius=24.0, colour=(200, 190, 40), occluder_frac=0.45, seed=4)
    mask = coarse_mask(s.visible, shift=0)
    amodal = np.roll(s.amodal, 1, 0)  # a predicted amodal mask, a pixel off
    res = occlusion_rate(s.image, s.box, mask, amodal=amodal)
    assert res.source == "amodal_disc" and res.value == res.mask
    assert res.circle_source == "median_of_3" and abs(res.value - s.occlusion) < 0.03
    truth_ratio = 1 - (mask & amodal).sum() / amodal.sum()
    assert res.amodal == pytest.approx(truth_ratio)
    ratio = occlusion_rate(
        s.image, s.box, mask, OcclusionParams(amodal_value="ratio"), amodal=amodal
    )
    assert ratio.source == "amodal" and ratio.value == res.amodal and ratio.mask == res.mask
    # a disc given from outside was not fitted on the confirmed outline: the ratio is the value
    given = occlusion_rate(s.image, s.box, mask, circle=res.circle, amodal=amodal)
    assert given.source == "amodal" and given.value == res.amodal and given.mask == res.mask
    with pytest.raises(ValueError, match="amodal_value"):
        OcclusionParams(amodal_value="union")
