"""Builder parity with the Ultralytics/YOLOv5 oracles, and the builder/registry error messages."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import yaml

import fruitnet
from fruitnet.models.builder import ModelConfigError, make_divisible, scale_repeats

GOLDEN = yaml.safe_load(
    (Path(__file__).parents[1] / "golden" / "model_complexity.yaml").read_text()
)


@pytest.mark.parametrize(
    "row", GOLDEN, ids=[f"{r['config']}-{r['scale']}-nc{r['nc']}" for r in GOLDEN]
)
def test_parameter_count_and_gflops_match_reference(row):
    model = fruitnet.build_model(row["config"], nc=row["nc"], scale=row["scale"])
    stats = fruitnet.profile(model, imgsz=640)
    assert stats["params"] == row["params"]
    if "gflops" in row:
        assert stats["gflops"] == pytest.approx(row["gflops"], rel=0.02)


def test_scale_from_file_name_and_strides():
    model = fruitnet.build_model("yolov8n.yaml", nc=1)
    assert model.scale == "n"
    assert model.stride.tolist() == [8.0, 16.0, 32.0]
    assert model.yaml["nc"] == 1 and model.names == {0: "0"}
    assert sum(p.numel() for p in model.parameters()) == 3011043


def test_channel_and_repeat_rules():
    assert make_divisible(min(1024, 1024) * 0.25, 8) == 256
    assert make_divisible(min(1024, 768) * 0.75, 8) == 576
    assert make_divisible(3 * 0.33, 8) == 8
    assert [scale_repeats(n, 0.33) for n in (1, 3, 6, 9)] == [1, 1, 2, 3]
    assert scale_repeats(2, 0.25) == 1  # round(0.5) == 0 -> max(., 1)
    assert scale_repeats(6, 0.67) == 4


def test_batchnorm_settings_and_eval_output_shape():
    model = fruitnet.build_model("yolov8n.yaml", nc=3).eval()
    bns = [m for m in model.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    assert bns and all(b.eps == 1e-3 and b.momentum == 0.03 for b in bns)
    with torch.no_grad():
        out = model(torch.rand(1, 3, 320, 256))
    assert out.shape == (1, 4 + 3, (40 * 32 + 20 * 16 + 10 * 8))


def test_fuse_keeps_outputs():
    model = fruitnet.build_model("yolov8n.yaml", nc=2).eval()
    x = torch.rand(2, 3, 160, 224)
    with torch.no_grad():
        # Non-trivial BN statistics so that folding is actually exercised.
        for m in model.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.1, 0.1)
                m.running_var.uniform_(0.5, 1.5)
        ref = model(x)
        fused = model.fuse()(x)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in model.modules())
    assert torch.allclose(ref, fused, atol=1e-5, rtol=1e-4)


def test_info_table_lists_every_layer():
    model = fruitnet.build_model("yolov8n.yaml", nc=1)
    text = model.info()
    lines = text.splitlines()
    assert len(lines) == 1 + 23 + 1
    assert "C2f" in lines[3] and "[32, 32, 1, True]" in lines[3]
    assert "3,011,043 parameters" in lines[-1]


def test_keyword_args_equal_positional_args():
    cfg = yaml.safe_load((fruitnet.config.config_root() / "models" / "yolov8.yaml").read_text())
    cfg["backbone"][2] = [-1, 3, "C2f", {"out_channels": 128, "shortcut": True}]
    kw_model = fruitnet.build_model(cfg, nc=1, scale="n")
    assert sum(p.numel() for p in kw_model.parameters()) == 3011043


def _cfg_with(row_index: int, row):
    cfg = yaml.safe_load((fruitnet.config.config_root() / "models" / "yolov8.yaml").read_text())
    cfg["backbone"][row_index] = row
    return cfg


def _write(tmp_path, cfg, name="bad.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(cfg) if not isinstance(cfg, str) else cfg)
    return path


def test_misspelled_module_names_file_layer_and_close_match(tmp_path):
    path = _write(tmp_path, _cfg_with(2, [-1, 3, "C2F", [128, True]]))
    with pytest.raises(ModelConfigError) as err:
        fruitnet.build_model(path, scale="n")
    msg = str(err.value)
    assert str(path) in msg and "layer 2" in msg and "'C2F'" in msg and "C2f" in msg


def test_wrong_argument_name_lists_close_match(tmp_path):
    path = _write(tmp_path, _cfg_with(2, [-1, 3, "C2f", {"out_channels": 128, "shortcutt": True}]))
    with pytest.raises(ModelConfigError) as err:
        fruitnet.build_model(path, scale="n")
    msg = str(err.value)
    assert "layer 2 (C2f)" in msg and "'shortcutt'" in msg and "did you mean shortcut" in msg


def test_from_index_out_of_range(tmp_path):
    path = _write(tmp_path, _cfg_with(4, [7, 6, "C2f", [256, True]]))
    with pytest.raises(ModelConfigError, match=r"layer 4: 'from' index 7 is out of range"):
        fruitnet.build_model(path, scale="n")


def test_yaml_not_a_mapping(tmp_path):
    path = _write(tmp_path, "- just\n- a list\n")
    with pytest.raises(fruitnet.ConfigError, match="expected a YAML mapping"):
        fruitnet.build_model(path)


def test_unknown_scale_and_missing_file():
    with pytest.raises(ModelConfigError, match="unknown scale 'q'"):
        fruitnet.build_model("yolov8.yaml", scale="q")
    with pytest.raises(ModelConfigError, match="model config not found"):
        fruitnet.build_model("no_such_model.yaml")


def test_activation_key_is_whitelisted(tmp_path):
    cfg = yaml.safe_load((fruitnet.config.config_root() / "models" / "yolov8.yaml").read_text())
    cfg["activation"] = "nn.ReLU()"
    model = fruitnet.build_model(cfg, scale="n")
    assert isinstance(model.model[0].act, torch.nn.ReLU)
    cfg["activation"] = "__import__('os').system('true')"
    with pytest.raises(ModelConfigError, match="not supported"):
        fruitnet.build_model(cfg, scale="n")
