"""OcclusionCalibrator: features, the fitted trees against scikit-learn, JSON, the pipeline."""

import json

import numpy as np
import pytest

from fruitnet.harvest.occlusion import occlusion_rate
from fruitnet.harvest.occlusion_calibrator import (
    AMODAL_FEATURES,
    FEATURES,
    OcclusionCalibrator,
    fit_occlusion_calibrator,
    occlusion_features,
)
from fruitnet.harvest.pipeline import HarvestPipeline
from fruitnet.structures.detections import Detections

from .scenes import coarse_mask, make_scene

sklearn = pytest.importorskip("sklearn")


def samples(n=400, seed=0, amodal=True):
    """Features whose truth is a non-linear function of them: the disc estimate is right only
    when the detector is confident, else the truth follows the ratio."""
    rng = np.random.default_rng(seed)
    names = AMODAL_FEATURES if amodal else FEATURES
    x = rng.uniform(0, 1, (n, len(names)))
    x[:, names.index("radius")] *= 40
    conf, disc = x[:, names.index("confidence")], x[:, names.index("disc")]
    other = x[:, names.index("ratio")] if amodal else x[:, names.index("visible_disc")]
    truth = np.where(conf > 0.5, disc, other)
    return [(dict(zip(names, row)), float(t)) for row, t in zip(x, truth)], x, truth


def test_the_trees_predict_as_scikit_learn_does_and_learn_the_rule():
    from sklearn.ensemble import GradientBoostingRegressor

    train, x, y = samples()
    cal = fit_occlusion_calibrator(train, n_estimators=60, meta={"model": "m"})
    assert cal.features == AMODAL_FEATURES and cal.amodal and cal.meta["model"] == "m"
    ref = GradientBoostingRegressor(
        n_estimators=60, max_depth=3, learning_rate=0.05, subsample=0.8, random_state=0
    ).fit(x, y)
    _, xt, yt = samples(200, seed=1)
    assert np.abs(cal.predict(xt) - np.clip(ref.predict(xt), 0, 1)).max() < 1e-12
    # it learned which estimate to follow: far better than either alone
    err = np.sqrt(np.mean((cal.predict(xt) - yt) ** 2))
    disc_err = np.sqrt(np.mean((xt[:, AMODAL_FEATURES.index("disc")] - yt) ** 2))
    assert err < 0.5 * disc_err
    # dict rows give the same values as matrix rows
    rows = [dict(zip(AMODAL_FEATURES, r)) for r in xt[:5]]
    assert np.array_equal(cal.predict(rows), cal.predict(xt[:5]))
    assert cal.predict(rows[0]).shape == (1,)


def test_visible_only_samples_fit_the_visible_feature_set():
    train, _, _ = samples(amodal=False)
    cal = fit_occlusion_calibrator(train, n_estimators=10)
    assert cal.features == FEATURES and not cal.amodal


def test_json_round_trip_and_refusals(tmp_path):
    cal = fit_occlusion_calibrator(samples()[0], n_estimators=20)
    path = cal.save(tmp_path / "cal.json")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cal.json"]  # no temp file left
    back = OcclusionCalibrator.load(path)
    _, xt, _ = samples(50, seed=3)
    assert np.array_equal(back.predict(xt), cal.predict(xt))
    assert back.meta == cal.meta
    d = json.loads(path.read_text())
    bad = dict(d, trees=dict(d["trees"], left=[[10**6] * len(r) for r in d["trees"]["left"]]))
    with pytest.raises(ValueError, match="inconsistent"):
        OcclusionCalibrator.from_dict(bad)
    with pytest.raises(ValueError, match="unknown feature set"):
        OcclusionCalibrator.from_dict(dict(d, features=["disc", "colour"]))
    (tmp_path / "junk.json").write_text("{not json")
    with pytest.raises(ValueError, match="junk.json"):
        OcclusionCalibrator.load(tmp_path / "junk.json")
    (tmp_path / "other.json").write_text(json.dumps({"format": "something else"}))
    with pytest.raises(ValueError, match="not an occlusion calibrator"):
        OcclusionCalibrator.load(tmp_path / "other.json")


def test_bad_samples_and_features_are_refused():
    train = samples()[0]
    with pytest.raises(ValueError, match="at least 50"):
        fit_occlusion_calibrator(train[:10])
    with pytest.raises(ValueError, match=r"sample 3 has true rate 1.5"):
        fit_occlusion_calibrator(train[:3] + [(train[3][0], 1.5)] + train[4:])
    with pytest.raises(ValueError, match="lacks features"):
        fit_occlusion_calibrator([({"disc": 0.1}, 0.1)] * 60, amodal=True)
    cal = fit_occlusion_calibrator(train, n_estimators=5)
    with pytest.raises(ValueError, match="missing"):
        cal.predict({"disc": 0.2})
    with pytest.raises(ValueError, match="finite"):
        cal.predict(np.full((1, len(AMODAL_FEATURES)), np.nan))


def test_features_of_a_fruit_in_the_frame_and_one_cut_by_it():
    s = make_scene(radius=30.0, occluder_frac=0.3, seed=2)
    mask = coarse_mask(s.visible, shift=0)
    occ = occlusion_rate(s.image, s.box, mask, amodal=s.amodal)
    f = occlusion_features(occ, s.box, s.image.shape, 0.8, 0.7, mask, s.amodal)
    assert set(f) == set(AMODAL_FEATURES)
    assert f["inside"] == pytest.approx(1.0, abs=0.02) and f["touch"] == 0
    assert f["confidence"] == 0.8 and f["inlier"] == 0.7 and f["disc"] == occ.mask
    assert f["radius"] == pytest.approx(30.0, abs=1.5)
    assert f["visible_disc"] == pytest.approx(1 - s.occlusion, abs=0.06)
    assert f["amodal_disc"] == pytest.approx(1.0, abs=0.06)
    assert f["side_r"] == pytest.approx(1.0, abs=0.05)  # the box's height: the full diameter
    assert occlusion_features(occ, s.box, s.image.shape, 0.8, 0.7, mask) is not None
    # the same fruit with its left half beyond the image's left border
    cut = make_scene(radius=30.0, center=(2.4, 120.6), seed=2)
    occ = occlusion_rate(cut.image, cut.box, cut.visible)
    f = occlusion_features(occ, cut.box, cut.image.shape, 0.8, 0.5, cut.visible)
    assert f["inside"] == pytest.approx(0.55, abs=0.05) and f["touch"] == 1
    assert "ratio" not in f
    # no mask estimate, no features
    assert occlusion_features(occlusion_rate(cut.image, cut.box), cut.box, cut.image.shape,
                              0.8, 0.5, cut.visible) is None  # fmt: skip


def detections(scene, amodal=True):
    ys, xs = np.nonzero(scene.visible)
    box = [xs.min(), ys.min(), xs.max() + 1.0, ys.max() + 1.0]
    det = Detections([box], [0.9], [0], {0: "apple"}, scene.visible[None], scene.visible.shape)
    det.amodal_masks = scene.amodal[None] if amodal else None
    return det


def test_the_pipeline_reports_features_and_applies_a_calibrator(tmp_path):
    s = make_scene(radius=30.0, colour=(110, 190, 50), occluder_frac=0.35, seed=4)
    det = detections(s)
    (plain,) = HarvestPipeline(lambda im: det, s.camera)(s.image, s.depth)
    assert plain.occlusion_source == "amodal_disc" and set(plain.occlusion_features) == set(
        AMODAL_FEATURES
    )
    assert plain.occlusion_features["confidence"] == pytest.approx(0.9)
    cal = fit_occlusion_calibrator(samples()[0], n_estimators=30)
    path = cal.save(tmp_path / "cal.json")
    (rec,) = HarvestPipeline(lambda im: det, s.camera, occlusion_calibrator=path)(s.image, s.depth)
    assert rec.occlusion_source == "calibrated"
    assert rec.occlusion == pytest.approx(float(cal.predict(plain.occlusion_features)[0]))
    assert rec.occlusion_mask == plain.occlusion_mask  # the estimates it read stay
    assert json.dumps(rec.to_dict())
    # an amodal calibrator and a visible-mask model: left as it was, with a note
    vis = detections(s, amodal=False)
    (rec,) = HarvestPipeline(lambda im: vis, s.camera, occlusion_calibrator=cal)(s.image, s.depth)
    assert rec.occlusion_source == "mask" and "needs an amodal mask" in " ".join(rec.notes)
    assert set(rec.occlusion_features) == set(FEATURES)
