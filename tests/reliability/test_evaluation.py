"""Validation and COCO evaluation under bad input: a clear refusal, never a wrong number."""

from __future__ import annotations

import copy
import json
import math
import warnings
from pathlib import Path

import pytest
import torch

import fruitnet
from fruitnet.cli import main
from fruitnet.config import ConfigError
from fruitnet.data import build_dataloader, build_dataset, generate_dataset, load_data_config
from fruitnet.errors import DataConfigError
from fruitnet.evaluation.coco_eval import evaluate_coco
from fruitnet.evaluation.validator import Validator, validate
from fruitnet.models.checkpoint import save_checkpoint

pytestmark = pytest.mark.usefixtures("one_torch_thread")

#: Strides 8 and 16 with an Upsample and a Concat, so an input size that is not a multiple of 16
#: breaks the Concat.
TINY = {
    "nc": 1,
    "backbone": [
        [-1, 1, "Conv", [16, 3, 2]],
        [-1, 1, "Conv", [16, 3, 2]],
        [-1, 1, "Conv", [16, 3, 2]],
        [-1, 1, "Conv", [32, 3, 2]],
    ],
    "head": [
        [-1, 1, "nn.Upsample", [None, 2, "nearest"]],
        [[-1, 2], 1, "Concat", [1]],
        [-1, 1, "Conv", [16, 3, 1]],
        [[6, 3], 1, "Detect", ["nc"]],
    ],
}


@pytest.fixture(scope="module")
def apples(tmp_path_factory) -> Path:
    """A one-class dataset (``apple``) with two validation images."""
    return generate_dataset(tmp_path_factory.mktemp("apples"), train=1, val=2, imgsz=64, workers=0)


@pytest.fixture(scope="module")
def tomatoes(tmp_path_factory) -> Path:
    """A three-class dataset (``tomato_ripe``, ``tomato_unripe``, ``calyx``)."""
    root = tmp_path_factory.mktemp("tomatoes")
    return generate_dataset(root, train=1, val=2, imgsz=64, kind="tomato", workers=0)


@pytest.fixture(scope="module")
def weights(tmp_path_factory) -> Path:
    torch.manual_seed(0)
    model = fruitnet.build_model(TINY, names=["apple"])
    path = tmp_path_factory.mktemp("weights") / "w.pt"
    return save_checkpoint(path, {"model_yaml": model.config(), "state_dict": model.state_dict(),
                                  "names": model.names, "imgsz": 64})  # fmt: skip


# ------------------------------------------------------------------ model and data class counts


def test_model_and_dataset_class_counts_must_agree(weights, tomatoes, apples):
    model = fruitnet.build_model(TINY, names=["apple"])
    with pytest.raises(DataConfigError) as err:
        validate(model, data=tomatoes, imgsz=64, batch=2)
    text = str(err.value)
    assert text.startswith(f"{tomatoes}: ")
    assert "the model has 1 class (apple)" in text, text
    assert "the dataset has 3 classes (tomato_ripe, tomato_unripe, calyx)" in text, text
    assert "\n" not in text
    assert validate(model, data=apples, imgsz=64, batch=2)["n_images"] == 2  # the right pair


def test_class_count_mismatch_on_the_command_line(weights, tomatoes, capsys):
    assert main(["val", "--weights", str(weights), "--data", str(tomatoes)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "1 class (apple)" in err[0] and "3 classes" in err[0], err


# ------------------------------------------------------------------------ imgsz and thresholds


def test_imgsz_not_a_multiple_of_the_stride_is_rounded_up(weights, apples, capsys):
    metrics = validate(weights, data=apples, imgsz=50, batch=2)
    assert metrics["n_images"] == 2
    assert "imgsz 50 is not a multiple of the model stride 16; using 64" in capsys.readouterr().err
    same = validate(weights, data=apples, imgsz=64, batch=2)
    assert metrics["map50_95"] == same["map50_95"] and metrics["n_gt"] == same["n_gt"]


@pytest.mark.parametrize("imgsz", [0, -64, 100_000])
def test_imgsz_out_of_range_is_refused(weights, apples, imgsz):
    with pytest.raises(ConfigError, match=rf"imgsz must be an integer in \[1, 8192\], got {imgsz}"):
        validate(weights, data=apples, imgsz=imgsz, batch=2)


@pytest.mark.parametrize(
    "flag, value, message",
    [
        ("--conf", "2", "val: conf must be a number in [0, 1], got 2.0"),
        ("--conf", "nan", "val: conf must be a number in [0, 1], got nan"),
        ("--iou", "-1", "val: iou must be a number in [0, 1], got -1.0"),
    ],
)
def test_bad_thresholds_on_the_command_line(weights, apples, capsys, flag, value, message):
    argv = ["val", "--weights", str(weights), "--data", str(apples), flag, value]
    assert main(argv) == 2
    assert capsys.readouterr().err.strip().splitlines() == [f"error: {message}"]


def test_validator_refuses_bad_thresholds(apples):
    dataset = build_dataset(load_data_config(apples), "val", imgsz=64, training=False)
    loader = build_dataloader(dataset, batch_size=2, workers=0, shuffle=False)
    for kwargs in ({"conf": math.nan}, {"iou": 1.5}, {"max_det": 0}):
        with pytest.raises(ConfigError, match=f"val: {next(iter(kwargs))} must be"):
            Validator(loader, {0: "apple"}, **kwargs)
    assert Validator(loader, {0: "apple"}).conf == fruitnet.config.defaults("train")["val_conf"]


# ------------------------------------------------------------------------------ COCO evaluation


def _coco() -> tuple[dict, list]:
    gt = {
        "images": [{"id": 1}, {"id": 2}],
        "categories": [{"id": 1, "name": "apple"}, {"id": 2, "name": "leaf"}],
        "annotations": [
            {
                "id": 1,
                "image_id": 1,
                "category_id": 1,
                "bbox": [10, 10, 40, 40],
                "area": 1600,
                "iscrowd": 0,
            },
            {
                "id": 2,
                "image_id": 1,
                "category_id": 2,
                "bbox": [60, 60, 20, 30],
                "area": 600,
                "iscrowd": 0,
            },
            {
                "id": 3,
                "image_id": 2,
                "category_id": 1,
                "bbox": [5, 5, 50, 60],
                "area": 3000,
                "iscrowd": 0,
            },
        ],
    }
    dt = [
        {"image_id": 1, "category_id": 1, "bbox": [11, 10, 40, 40], "score": 0.9},
        {"image_id": 1, "category_id": 2, "bbox": [60, 62, 20, 30], "score": 0.8},
        {"image_id": 2, "category_id": 1, "bbox": [5, 5, 48, 60], "score": 0.7},
        {"image_id": 2, "category_id": 2, "bbox": [100, 100, 10, 10], "score": 0.6},
    ]
    return gt, dt


@pytest.mark.parametrize(
    "where, field, value, message",
    [
        ("dt", "bbox", [11, 10, math.nan, 40], r"detections\[3\]\.bbox has a non-finite value"),
        ("dt", "bbox", [math.inf, 10, 40, 40], r"detections\[3\]\.bbox has a non-finite value"),
        ("dt", "score", math.nan, r"detections\[3\]\.score has a non-finite value"),
        ("gt", "bbox", [5, 5, -math.inf, 60], r"annotations\[2\]\.bbox has a non-finite value"),
        ("gt", "area", math.nan, r"annotations\[2\]\.area has a non-finite value"),
    ],
)
def test_non_finite_coordinates_are_refused_with_the_entry_named(where, field, value, message):
    gt, dt = _coco()
    (dt[3] if where == "dt" else gt["annotations"][2])[field] = value
    with pytest.raises(ValueError, match=message):
        evaluate_coco(gt, dt)


def test_finite_check_accepts_empty_lists():
    gt, dt = _coco()
    assert evaluate_coco(gt, [])["map50"] == 0.0
    assert evaluate_coco({**gt, "annotations": []}, dt)["map50"] == -1.0  # no GT: no AP


def test_non_finite_json_on_the_command_line(tmp_path, capsys):
    gt, dt = _coco()
    dt[3]["bbox"][1] = math.nan
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    (tmp_path / "dt.json").write_text(json.dumps(dt))  # json writes NaN, and reads it back
    argv = ["val", "--coco-gt", str(tmp_path / "gt.json"), "--coco-dt", str(tmp_path / "dt.json")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: detections[3].bbox has a non-finite value (nan); pycocotools would "
                   "silently compute with it"], err  # fmt: skip


def test_detections_of_categories_outside_the_ground_truth_warn_once():
    gt, dt = _coco()
    extra = [
        {"image_id": 1, "category_id": 7, "bbox": [11, 10, 40, 40], "score": 0.95},
        {"image_id": 2, "category_id": 9, "bbox": [5, 5, 48, 60], "score": 0.5},
        {"image_id": 2, "category_id": 7, "bbox": [1, 1, 8, 8], "score": 0.4},
    ]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the clean input warns about nothing
        clean = evaluate_coco(gt, dt)
    with pytest.warns(UserWarning) as caught:
        mixed = evaluate_coco(gt, dt + extra)
    assert len(caught) == 1
    text = str(caught[0].message)
    assert "3 detections have category ids [7, 9]" in text, text
    assert "not evaluated" in text, text
    assert mixed["stats"] == clean["stats"] and mixed["n_dt"] == clean["n_dt"] == len(dt)


def test_pycocotools_agreement_is_kept_on_the_same_sets():
    pytest.importorskip("pycocotools")
    import contextlib
    import io

    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    gt, dt = _coco()
    with contextlib.redirect_stdout(io.StringIO()):
        coco_gt = COCO()
        coco_gt.dataset = copy.deepcopy(gt)
        coco_gt.createIndex()
        ev = COCOeval(coco_gt, coco_gt.loadRes(copy.deepcopy(dt)), "bbox")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    assert evaluate_coco(gt, dt)["stats"] == pytest.approx(list(ev.stats), abs=1e-12)
