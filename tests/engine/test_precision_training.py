"""Training precision and memory format: bf16 autocast runs (loss, EMA and weights in fp32),
the channels_last probe decides once per machine and model and leaves the model untouched."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

import fruitnet
from fruitnet.data import generate_dataset
from fruitnet.engine import memory_format
from fruitnet.engine.memory_format import choose_channels_last, time_formats
from fruitnet.engine.trainer import train
from fruitnet.errors import ConfigError
from fruitnet.models.checkpoint import load_checkpoint
from fruitnet.precision import Precision

TINY = ["imgsz=64", "batch=4", "workers=0", "threads=1", "plots=false", "seed=3", "epochs=1"]
FP32 = Precision("fp32", "cpu")


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("tiny_precision")
    return generate_dataset(root / "ds", train=8, val=4, imgsz=64, workers=0)


def test_bf16_training_keeps_fp32_weights_and_reports_its_precision(tiny_data, tmp_path, capsys):
    result = train(None, [*TINY, f"data={tiny_data}", f"project={tmp_path}", "name=bf16",
                          "amp=bf16", "channels_last=false"])  # fmt: skip
    out = capsys.readouterr().out
    assert "bf16 autocast" in out and "contiguous (set)" in out  # the run header
    ckpt = load_checkpoint(result.run_dir / "weights" / "last.pt")
    assert ckpt["scaler"] is None  # bf16 needs no GradScaler
    assert all(v.dtype == torch.float32 for v in ckpt["ema"].values() if v.is_floating_point())
    assert all(v.dtype == torch.float32 for v in ckpt["state_dict"].values()
               if v.is_floating_point())  # fmt: skip
    assert ckpt["train_cfg"]["train"]["amp"] == "bf16"
    assert 0.0 <= result.metrics["map50_95"] <= 1.0


def test_amp_fp16_on_cpu_is_refused_before_training(tiny_data, tmp_path):
    with pytest.raises(ConfigError, match="CUDA"):
        train(None, [*TINY, f"data={tiny_data}", f"project={tmp_path}", "amp=fp16"])
    assert not any(tmp_path.iterdir())  # nothing written


def test_probe_leaves_the_model_and_random_stream_alone():
    model = fruitnet.build_model("yolov8n.yaml", nc=1)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    state = torch.random.get_rng_state()
    times = time_formats(model, 64, FP32, batch=2, rounds=1)
    assert set(times) == {"contiguous", "channels_last"} and min(times.values()) > 0
    assert torch.equal(torch.random.get_rng_state(), state)
    for k, v in model.state_dict().items():  # BatchNorm statistics included
        assert torch.equal(v, before[k]), k
    assert next(model.parameters()).grad is None


def test_auto_probes_once_then_reuses_the_answer(tmp_path, monkeypatch):
    monkeypatch.setenv("FRUITNET_HOME", str(tmp_path))
    calls = []

    def fake(model, imgsz, precision, batch):
        calls.append(batch)
        return {"contiguous": 0.3, "channels_last": 0.2}

    monkeypatch.setattr(memory_format, "time_formats", fake)
    model = fruitnet.build_model("yolov8n.yaml", nc=1)
    kw = dict(imgsz=64, batch=16, precision=FP32, model_yaml=model.config(), threads=1)
    first = choose_channels_last("auto", model, **kw)
    again = choose_channels_last("auto", model, **kw)
    assert first[0] is True and again[0] is True and calls == [4]  # batch capped at 4
    assert first[1].startswith("probed") and again[1].startswith("cached probe")
    assert "200 vs 300 ms" in first[1]
    other = choose_channels_last("auto", model, **{**kw, "imgsz": 96})  # another key: probes
    assert other[1].startswith("probed") and calls == [4, 4]
    assert choose_channels_last(False, model, **kw) == (False, "set")
    with pytest.raises(ConfigError, match="channels_last"):
        choose_channels_last("sometimes", model, **kw)
