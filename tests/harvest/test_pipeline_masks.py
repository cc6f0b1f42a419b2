"""HarvestPipeline with instance masks: visible-mask and amodal occlusion, mask-contour diameter."""

import numpy as np
import pytest

from fruitnet.harvest.occlusion import OcclusionParams, amodal_occlusion
from fruitnet.harvest.pipeline import HarvestPipeline
from fruitnet.structures.detections import Detections

from .scenes import make_scene

YELLOW, GREEN, RED = (230, 200, 60), (110, 190, 50), (200, 35, 30)


def visible_box(mask):
    """Pixel-edge box of a mask: what a detector trained on visible boxes predicts."""
    ys, xs = np.nonzero(mask)
    return [xs.min(), ys.min(), xs.max() + 1.0, ys.max() + 1.0]


def detections(scene, masks=True, amodal=False, visible=None):
    vis = scene.visible if visible is None else visible
    det = Detections(
        [visible_box(vis) if vis.any() else scene.box],
        [0.9],
        [0],
        {0: "apple"},
        vis[None] if masks else None,
        vis.shape,
    )
    # assigned after construction so the test runs before and after Detections has the field
    det.amodal_masks = scene.amodal[None] if amodal else None
    return det


def run(scene, det, **kw):
    (rec,) = HarvestPipeline(lambda im: det, scene.camera, **kw)(scene.image, scene.depth)
    return rec


def disc_leaf(scene, cx, cy, r, colour=(30, 125, 50)):
    """Cover the fruit with a round occluder (a leaf, or a fruit in front); returns the truth."""
    yy, xx = np.mgrid[: scene.image.shape[0], : scene.image.shape[1]]
    leaf = (xx - cx) ** 2 + (yy - cy) ** 2 <= r * r
    scene.image[leaf] = colour
    scene.depth[leaf] = 300
    scene.visible &= ~leaf
    return scene.occlusion


@pytest.mark.parametrize("colour", [YELLOW, GREEN])
@pytest.mark.parametrize("occluder", [0.0, 0.25, 0.45, 0.6])
def test_yellow_and_green_fruit_with_a_mask_get_occlusion(colour, occluder):
    s = make_scene(radius=45.0, colour=colour, occluder_frac=occluder, seed=2)
    rec = run(s, detections(s))
    assert rec.occlusion_colour is None  # default red hues: the colour rule sees nothing
    assert rec.occlusion_source == "mask" and rec.occlusion == rec.occlusion_mask
    truth = s.occlusion if s.occlusion >= 0.06 else 0.001  # the paper's negligible rule
    assert abs(rec.occlusion - truth) < 0.05
    # the circle comes from the mask's true outline, not the straight cut of the leaf
    assert abs(rec.diameter_px - 90.0) < 2.0 and abs(rec.diameter_mm - 80.0) < 3.0


@pytest.mark.parametrize("colour", [YELLOW, GREEN])
def test_round_occluders_do_not_bend_the_circle(colour):
    s = make_scene(radius=45.0, center=(150.0, 120.0), colour=colour, seed=3)
    leaf = disc_leaf(s, 188.0, 100.0, 32.0)  # convex leaf edge cutting into the fruit
    s2 = make_scene(radius=40.0, center=(150.0, 120.0), colour=colour, seed=4)
    front = disc_leaf(s2, 195.0, 125.0, 35.0, colour=colour)  # a fruit of the same colour
    for scene, truth, d in ((s, leaf, 90.0), (s2, front, 80.0)):
        rec = run(scene, detections(scene))
        assert truth > 0.15 and abs(rec.occlusion - truth) < 0.05
        assert abs(rec.diameter_px - d) < 2.0


def test_amodal_masks_give_the_exact_occlusion_and_the_full_outline():
    s = make_scene(radius=45.0, colour=YELLOW, occluder_frac=0.65, seed=5)
    det = detections(s, amodal=True)
    rec = run(s, det, occlusion=OcclusionParams(amodal_value="ratio"))
    truth = 1.0 - s.visible.sum() / s.amodal.sum()
    assert rec.occlusion_source == "amodal"
    assert rec.occlusion == pytest.approx(truth, abs=1e-4)  # records round to 4 decimals
    assert rec.occlusion_amodal == rec.occlusion
    assert rec.occlusion_mask is not None and abs(rec.occlusion_mask - truth) < 0.05
    # by default the value is the visible mask against the disc the amodal mask confirms
    default = run(s, det)
    assert default.occlusion_source == "amodal_disc"
    assert default.occlusion == rec.occlusion_mask and default.occlusion_amodal == rec.occlusion
    # the box is the visible part only; the visible outline the amodal mask confirms still
    # gives the whole disc, and millimetres take depth on the visible pixels (the leaf in front
    # is 80 mm nearer)
    assert rec.box[2] - rec.box[0] < 50
    assert abs(rec.diameter_px - 90.0) < 1.5 and abs(rec.diameter_mm - 80.0) < 1.6
    np.testing.assert_allclose(rec.center_px, s.center, atol=1.0)


def test_a_spilled_amodal_mask_does_not_set_the_diameter():
    # a predicted amodal mask guesses the hidden outline and may spill well past the fruit; the
    # diameter comes from the visible outline (the amodal mask only says which part to trust)
    s = make_scene(radius=45.0, colour=YELLOW, occluder_frac=0.4, seed=5)
    det = detections(s, amodal=True)
    yy, xx = np.mgrid[: s.image.shape[0], : s.image.shape[1]]
    spilled = (xx - s.center[0]) ** 2 + (yy - s.center[1]) ** 2 <= (1.3 * s.radius) ** 2
    det.amodal_masks = spilled[None]
    rec = run(s, det)
    assert abs(rec.diameter_px - 90.0) < 1.5  # the spilled contour's circle would be 117 px
    assert rec.occlusion_source == "amodal_disc" and abs(rec.occlusion - s.occlusion) < 0.03
    assert rec.occlusion_amodal > s.occlusion + 0.2  # the ratio takes the spill at face value


def test_amodal_occlusion_counts_only_visible_pixels_inside_the_amodal_mask():
    amodal = np.zeros((10, 10), bool)
    amodal[2:6, 2:7] = True  # 20 px
    visible = np.zeros_like(amodal)
    visible[2:4, 2:7] = True  # 10 px inside
    visible[8:, :] = True  # predicted outside the amodal mask: not the fruit
    assert amodal_occlusion(visible, amodal) == pytest.approx(0.5)
    assert amodal_occlusion(visible, np.zeros_like(amodal)) is None


def test_box_only_models_still_use_the_colour_rule():
    s = make_scene(radius=45.0, colour=RED, occluder_frac=0.35, seed=1)
    rec = run(s, detections(s, masks=False))
    assert rec.occlusion_source == "colour" and rec.occlusion_mask is None
    assert rec.occlusion == rec.occlusion_colour and abs(rec.occlusion - s.occlusion) < 0.05
    y = make_scene(radius=45.0, colour=YELLOW, occluder_frac=0.35, seed=1)
    assert run(y, detections(y, masks=False)).occlusion is None  # red hues see no yellow
    yellow_hues = OcclusionParams(hue_ranges=((15, 35),))
    rec = run(y, detections(y, masks=False), occlusion=yellow_hues)
    assert rec.occlusion_source == "colour" and abs(rec.occlusion - y.occlusion) < 0.05


def test_fusion_on_request_and_empty_masks():
    s = make_scene(radius=45.0, colour=RED, occluder_frac=0.35, seed=1)
    rec = run(s, detections(s))
    assert rec.occlusion_source == "mask" and rec.occlusion_colour is not None
    fused = run(s, detections(s), occlusion=OcclusionParams(fuse_mask=True))
    assert fused.occlusion_source == "fused"
    assert fused.occlusion == pytest.approx(
        0.6 * fused.occlusion_colour + 0.4 * fused.occlusion_mask, abs=1e-4
    )
    # an empty visible mask: nothing of the fruit is visible, still a value
    empty = run(s, detections(s, visible=np.zeros_like(s.visible)))
    assert empty.occlusion == 1.0 and empty.occlusion_source == "mask"
    # an empty amodal mask: the visible mask's estimate, with a note
    det = detections(s)
    det.amodal_masks = np.zeros_like(s.amodal)[None]
    rec = run(s, det)
    assert rec.occlusion_source == "mask" and any("empty amodal" in n for n in rec.notes)


def test_the_diameter_is_fitted_on_the_mask_not_the_image():
    # a fruit the colour of the leaves, no image edge to fit: the mask contour still is
    s = make_scene(radius=45.0, colour=GREEN, occluder_frac=0.3, seed=6)
    s.image[:] = (60, 120, 50)
    assert run(s, detections(s, masks=False)).diameter_px is None
    rec = run(s, detections(s))
    assert abs(rec.diameter_px - 90.0) < 2.0 and abs(rec.occlusion - s.occlusion) < 0.05


def test_a_coarse_predicted_mask_gets_its_diameter_from_the_image_edges():
    """A predicted mask's outline is blocky (quarter-resolution prototypes): by default the
    diameter comes from the image edges within the mask, the contour fit only on request."""
    import cv2

    s = make_scene(radius=45.0, colour=YELLOW, seed=7)
    small = cv2.resize(
        s.visible.astype(np.uint8), None, fx=0.25, fy=0.25, interpolation=cv2.INTER_AREA
    )
    h, w = s.visible.shape
    coarse = cv2.resize(small, (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)
    coarse = cv2.erode(coarse.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    det = detections(s, visible=coarse)
    edges, contour = run(s, det), run(s, det, mask_diameter="contour")
    assert abs(edges.diameter_px - 90.0) < 1.0
    assert abs(edges.diameter_px - 90.0) < abs(contour.diameter_px - 90.0)
    assert edges.occlusion is not None and contour.occlusion == edges.occlusion
    with pytest.raises(ValueError, match="mask_diameter"):
        HarvestPipeline(lambda im: det, s.camera, mask_diameter="hough")


def test_use_amodal_false_reads_an_amodal_model_as_a_visible_one():
    s = make_scene(radius=45.0, colour=GREEN, occluder_frac=0.4, seed=5)
    det = detections(s, amodal=True)
    with_amodal = run(s, det)
    without = run(s, det, use_amodal=False)
    assert (
        with_amodal.occlusion_source == "amodal_disc" and with_amodal.occlusion_amodal is not None
    )
    assert without.occlusion_source == "mask" and without.occlusion_amodal is None
    assert abs(without.occlusion - s.occlusion) < 0.05


@pytest.mark.parametrize("amodal", [False, True])
def test_the_occlusion_reuses_the_diameters_circle(monkeypatch, amodal):
    import fruitnet.harvest.diameter as dia
    import fruitnet.harvest.occlusion as occ

    s = make_scene(radius=30.0, colour=GREEN, occluder_frac=0.3, seed=5)
    det = detections(s, amodal=amodal)
    fits = []
    real = dia._fit_circle
    monkeypatch.setattr(dia, "_fit_circle", lambda *a: (fits.append(1), real(*a))[1])
    rec = run(s, det)
    shared = len(fits)
    # the same pipeline with the occlusion's fits on a cache of their own: one more fit
    plain = occ.occlusion_rate
    monkeypatch.setattr(occ, "occlusion_rate", lambda *a: plain(*a[:6]))
    monkeypatch.setattr("fruitnet.harvest.pipeline.occlusion_rate", lambda *a: plain(*a[:6]))
    fits.clear()
    alone = run(s, det)
    assert len(fits) == shared + 1
    assert rec.occlusion == alone.occlusion and rec.diameter_px == alone.diameter_px
    assert rec.occlusion_source == ("amodal_disc" if amodal else "mask")
