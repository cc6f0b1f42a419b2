"""Grid-dataset collection: labels consistent with the scores, reproducible, resumable."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from fruitnet.active.collect import collect
from fruitnet.active.grid import ViewGrid, direction_label


@pytest.fixture
def gather(fake_sim_class):
    def go(out, n=3, seed=0, forbidden=None, **kw):
        def factory(cfg):
            return fake_sim_class(image_size=cfg["image_size"], forbidden=forbidden)

        return collect(out, n, seed, workers=1, progress=False, sim_config={"image_size": 64},
                       sim_factory=factory, **kw)  # fmt: skip

    return go


def labels(folder, n):
    return [json.loads((folder / "labels" / f"{i:06d}.json").read_text()) for i in range(n)]


def test_collect_writes_contract_b(gather, tmp_path):
    path = gather(tmp_path / "nbv", n=4, seed=2, score_size=32)
    manifest = json.loads(path.read_text())
    assert path.name == "dataset.json"
    assert {k: manifest[k] for k in ("version", "n", "seed", "image_size", "score")} == {
        "version": 1, "n": 4, "seed": 2, "image_size": 64, "score": "visibility"}  # fmt: skip
    assert manifest["grid"] == {"shape": [5, 5, 3], "spacing_mm": 30.0}
    assert manifest["sim"] == {"image_size": 64} and manifest["score_size"] == 32
    assert not (tmp_path / "nbv" / "collect.json").exists()  # only while collecting
    offsets = ViewGrid().offsets
    for label in labels(tmp_path / "nbv", 4):
        scores = np.array(label["scores"])
        best = label["best_index"]
        assert scores.shape == (75,) and np.isfinite(scores).all()
        assert label["best_score"] == scores[best] >= np.max(scores) - 1e-3
        assert label["start_score"] == scores[37]
        np.testing.assert_array_equal(label["best_offset_mm"], offsets[best])
        steps = np.reshape(label["direction_mm"], (3, 3))
        np.testing.assert_allclose(steps.sum(0), label["best_offset_mm"])
        assert np.abs(steps).max() <= 30
        assert label["direction_mm"] == direction_label(label["best_offset_mm"]).tolist()
        # the start view triggered exploration: low visibility or high occlusion
        assert label["visible_fraction"] < 0.6 or label["occlusion"] > 0.4
        x1, y1, x2, y2 = label["target_box"]
        assert 0 <= x1 < x2 <= 64 and 0 <= y1 < y2 <= 64
        image = cv2.imread(str(tmp_path / "nbv" / label["image"]))
        assert image.shape == (64, 64, 3)  # the start view at full size
        assert label["best_score"] > label["start_score"]  # the fake's clear view is in reach


def test_same_seed_same_dataset_resume_and_refusal(gather, tmp_path):
    gather(tmp_path / "a", n=3, seed=7)
    gather(tmp_path / "b", n=3, seed=7)
    assert labels(tmp_path / "a", 3) == labels(tmp_path / "b", 3)
    gather(tmp_path / "c", n=3, seed=8)
    assert labels(tmp_path / "a", 3) != labels(tmp_path / "c", 3)
    # resume: finished samples are kept, only the missing one is collected
    (tmp_path / "a" / "labels" / "000001.json").unlink()
    manifest = json.loads(gather(tmp_path / "a", n=4, seed=7).read_text())
    assert manifest["n"] == 4 and manifest["collected"] == 2
    assert labels(tmp_path / "a", 3) == labels(tmp_path / "b", 3)
    with pytest.raises(ValueError, match="other settings .*seed"):
        gather(tmp_path / "a", n=4, seed=9)
    with pytest.raises(ValueError, match="needs a detector"):
        gather(tmp_path / "d", score="confidence")
    with pytest.raises(ValueError, match="--n must be >= 1"):
        gather(tmp_path / "d", n=0)
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match="is a file"):
        gather(tmp_path / "file")


def test_start_rule_is_recorded_refused_on_resume_and_old_manifests_resume(gather, tmp_path):
    path = gather(tmp_path / "u", n=3, seed=4, start="unsatisfied")
    assert json.loads(path.read_text())["trigger"]["start"] == "unsatisfied"
    for label in labels(tmp_path / "u", 3):  # short of the stop rule (visible 0.8, occl. 0.4)
        assert label["visible_fraction"] < 0.8 or label["occlusion"] > 0.4
    with pytest.raises(ValueError, match="other settings .*trigger"):
        gather(tmp_path / "u", n=4, seed=4)  # the seed's rule is another dataset
    with pytest.raises(ValueError, match="start must be one of"):
        gather(tmp_path / "v", start="everything")
    # a folder from before the start rule was recorded is the seed's rule and resumes
    path = gather(tmp_path / "old", n=2, seed=4)
    manifest = json.loads(path.read_text())
    del manifest["trigger"]["start"]
    path.write_text(json.dumps(manifest))
    assert json.loads(gather(tmp_path / "old", n=3, seed=4).read_text())["collected"] == 1


def test_unreachable_views_score_nan_and_are_never_the_label(gather, tmp_path):
    # no viewpoint more than 20 mm to the right of the target's x (fruit k at x = 0.2 k)
    gather(tmp_path / "r", n=3, forbidden=lambda pose: (pose.position[0] + 0.1) % 0.2 > 0.12)
    offsets = ViewGrid().offsets
    for label in labels(tmp_path / "r", 3):
        scores = np.array(label["scores"])
        assert np.isnan(scores).any() and np.isfinite(scores[37])
        assert np.isfinite(label["best_score"]) and label["best_offset_mm"][0] <= 0
        assert (offsets[np.isnan(scores)][:, 0] > 0).all()


@pytest.mark.slow
def test_real_simulator_two_workers_give_the_same_samples(tmp_path):
    one = collect(tmp_path / "one", 2, 0, workers=1, progress=False)
    two = collect(tmp_path / "two", 2, 0, workers=2, progress=False)
    assert labels(one.parent, 2) == labels(two.parent, 2)
    for label in labels(one.parent, 2):
        assert np.isfinite(label["scores"]).all() and 0 <= label["start_score"] <= 1
