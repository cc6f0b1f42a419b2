"""benchmarks/seg_harvest_accuracy.py on a tiny generated dataset, with ground-truth masks."""

import importlib.util
import json
from pathlib import Path
from types import SimpleNamespace

import pytest

from fruitnet.data.synthetic import generate_dataset

BENCH = Path(__file__).resolve().parents[2] / "benchmarks"


@pytest.fixture(scope="module")
def bench():
    mp = pytest.MonkeyPatch()
    mp.syspath_prepend(str(BENCH))  # the script imports its siblings (common, harvest_accuracy)
    spec = importlib.util.spec_from_file_location(
        "seg_harvest_accuracy", BENCH / "seg_harvest_accuracy.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    yield module
    mp.undo()


def test_oracle_masks_give_exact_amodal_and_close_visible_occlusion(bench, tmp_path, capsys):
    generate_dataset(tmp_path / "d", train=0, val=3, imgsz=192, seed=1, workers=1)
    out = tmp_path / "r.json"
    argv = ["--data", str(tmp_path / "d"), "--oracle", "--circle", "median,fit", "--json", str(out)]
    assert bench.main(argv) == 0
    models = json.loads(out.read_text())["models"]
    # every mask model once per reference disc, a box model once
    assert "oracle-visible (circle=fit)" in models and "oracle-box (circle=fit)" not in models
    fit = models["oracle-visible (circle=fit)"]
    assert fit["occlusion"]["all"]["occlusion"]["rmse"] < 0.1 and fit["post_ms_per_fruit"] > 0
    amodal, visible, box = models["oracle-amodal"], models["oracle-visible"], models["oracle-box"]
    assert amodal["matched"] == amodal["gt_fruits"] > 5  # GT boxes match themselves
    # the ratio of exact masks is exact; the value acted on is the amodal-confirmed disc's
    assert amodal["occlusion"]["all"]["amodal"]["rmse"] < 1e-4
    assert amodal["occlusion"]["all"]["occlusion"]["rmse"] < 0.1
    assert set(amodal["sources"]) == {"amodal_disc"} and set(visible["sources"]) == {"mask"}
    assert visible["with_occlusion"] == amodal["with_occlusion"] == 1.0
    assert visible["occlusion"]["all"]["occlusion"]["rmse"] < 0.1
    assert visible["circle_fit_vs_amodal"]["all"]["circle_fit"]["n"] == 0
    assert amodal["circle_fit_vs_amodal"]["all"]["circle_fit"]["n"] == amodal["matched"]
    assert box["occlusion"]["all"]["mask"]["n"] == 0 and "colour" in box["sources"]
    text = capsys.readouterr().out
    assert "| oracle-amodal | amodal |" in text and "## Occlusion RMSE" in text


def test_matching_is_greedy_by_score(bench):
    recs = [SimpleNamespace(box=[0, 0, 10, 10], confidence=s) for s in (0.5, 0.9)]
    fruits = [{"visible_box": [0, 0, 10, 11]}, {"visible_box": [50, 50, 60, 60]}]
    assert bench.match(recs, fruits, 0.5) == [(1, 0)]  # the surer one takes the fruit
    assert bench.match(recs, fruits, 0.95) == []


def test_calibrate_fits_on_another_set_and_saves_the_calibrator(bench, tmp_path):
    pytest.importorskip("sklearn")
    from fruitnet.harvest.occlusion_calibrator import FEATURES, OcclusionCalibrator

    generate_dataset(tmp_path / "cal", train=0, val=12, imgsz=192, seed=2, workers=1)
    names = bench.dataset_names(tmp_path / "cal")
    args = SimpleNamespace(calibrate=tmp_path / "cal", circle=["median"], split="val", n=None,
                           iou=0.5, data=None, save_calibrators=tmp_path / "cals")  # fmt: skip
    cal = bench.calibrate("oracle visible", "visible", bench.oracle("visible", names), args)
    assert cal.features == FEATURES and cal.meta["samples"] >= 50
    saved = OcclusionCalibrator.load(tmp_path / "cals" / "oracle_visible.json")
    assert saved.meta == cal.meta
