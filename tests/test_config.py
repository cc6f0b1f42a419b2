"""Config names resolve in one function; every default lives in configs/defaults.yaml."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

import fruitnet
from fruitnet.config import config_root, defaults, fill_defaults, load_yaml, resolve_config
from fruitnet.data import DEFAULT_AUGMENT
from fruitnet.engine.experiment import load_experiment
from fruitnet.errors import AblationError, ConfigError, ModelConfigError
from fruitnet.evaluation.validator import Validator
from fruitnet.inference.predictor import Predictor

MODELS = config_root() / "models"


def test_names_resolve_to_a_file_and_the_scale_in_the_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert resolve_config("yolov8n.yaml", "models") == (MODELS / "yolov8.yaml", "n")
    assert resolve_config("yolo11s.yaml", "models") == (MODELS / "yolo11.yaml", "s")
    assert resolve_config("yolov8-faster-se.yaml", "models") == (
        MODELS / "yolov8-faster-se.yaml", None)  # fmt: skip
    ablation = config_root() / "ablations" / "ecc.yaml"
    assert resolve_config("ecc.yaml", "ablations") == (ablation, None)
    # given directly, a file in the working directory comes first ...
    (tmp_path / "yolov8.yaml").write_text("nc: 1\n")
    assert resolve_config("yolov8.yaml", "models")[0] == tmp_path / "yolov8.yaml"
    # ... inside a config file, the shipped config does (an experiment named like its model)
    assert resolve_config("yolov8.yaml", "models", base_dir=tmp_path)[0] == MODELS / "yolov8.yaml"
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "data.yaml").write_text("x: 1\n")
    assert resolve_config("sub/data.yaml", None)[0] == tmp_path / "sub" / "data.yaml"


def test_missing_names_raise_the_kinds_error_with_close_matches(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ModelConfigError, match=r"yolov8q\.yaml: model config not found.*"
                       r"did you mean yolov8\.yaml"):  # fmt: skip
        resolve_config("yolov8q.yaml", "models")
    with pytest.raises(AblationError, match="ablation config not found.*did you mean ecc.yaml"):
        resolve_config("ecx.yaml", "ablations")
    with pytest.raises(ConfigError, match="neither an experiment .* nor a model config"):
        load_experiment("nothing.yaml")


def test_defaults_are_defined_once_and_used_everywhere():
    table = defaults()
    assert DEFAULT_AUGMENT == table["augment"]
    assert load_experiment(None)["train"] == table["train"]
    model = fruitnet.build_model("yolov8n.yaml", nc=1)
    predictor = Predictor(model)
    assert (predictor.conf, predictor.iou, predictor.max_det) == fill_defaults(
        "predict", conf=None, iou=None, max_det=None)  # fmt: skip
    validator = Validator(None, {0: "a"})
    train = table["train"]
    assert (validator.conf, validator.iou, validator.max_det) == (
        train["val_conf"], train["val_iou"], train["max_det"])  # fmt: skip
    defaults()["train"]["epochs"] = -1  # a copy: the table itself cannot be changed
    assert defaults("train")["epochs"] == train["epochs"]


def test_shipped_experiments_state_only_what_they_change():
    table = defaults()
    for path in sorted((config_root() / "experiments").glob("*.yaml")):
        own = load_yaml(path)
        own.pop("base", None)
        for section, values in own.items():
            if isinstance(values, dict) and section in ("train", "augment"):
                same = {k for k, v in values.items() if table[section].get(k) == v}
                assert not same, f"{path.name} restates defaults {section}.{sorted(same)}"
            else:
                assert values != table[section], f"{path.name} restates {section}"


def test_the_default_experiment_is_the_documented_main_job():
    cfg = load_experiment("default.yaml")
    assert cfg["model"] == {"cfg": str(MODELS / "yolov8.yaml"), "scale": "n"}
    assert cfg["augment"]["close_mosaic"] == 5 and cfg["train"]["epochs"] == 20
    assert cfg["data"] is None and cfg["train"]["imgsz"] == 320
    saved = yaml.safe_load(yaml.safe_dump(cfg))  # what a run writes as config.yaml
    assert load_experiment(saved) == cfg and Path(cfg["model"]["cfg"]).is_file()
