"""Trainer: run folder contents, exact resume, NaN stop, optimizer groups, warm-up, configs, DDP."""

from __future__ import annotations

import csv
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch
import torch.nn as nn

from fruitnet.config import ConfigError
from fruitnet.data import generate_dataset
from fruitnet.engine.ema import ModelEMA
from fruitnet.engine.experiment import load_experiment
from fruitnet.engine.optim import Schedule, accumulation, build_optimizer, param_groups
from fruitnet.engine.trainer import TrainingError, train
from fruitnet.models.checkpoint import load_checkpoint, model_from_checkpoint

REPO = Path(__file__).resolve().parents[2]
TINY = ["imgsz=64", "batch=4", "workers=0", "threads=1", "plots=false", "seed=3"]


@pytest.fixture(scope="session")
def tiny_data(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("tiny_train")
    return generate_dataset(root / "ds", train=8, val=4, imgsz=64, workers=0)


def _run(tiny_data: Path, project: Path, name: str, *extra: str, **kw):
    overrides = [*TINY, f"data={tiny_data}", f"project={project}", f"name={name}", *extra]
    return train(None, overrides, **kw)


def test_run_folder_contents(tiny_data, tmp_path):
    result = _run(tiny_data, tmp_path, "exp", "epochs=1", "plots=true")
    run = result.run_dir
    assert run == tmp_path / "exp"
    for f in ("config.yaml", "results.csv", "results.png", "val_predictions.jpg"):
        assert (run / f).is_file(), f
    rows = list(csv.DictReader((run / "results.csv").open()))
    assert len(rows) == 1
    for col in ("epoch", "train/box", "train/cls", "train/dfl", "lr", "precision", "recall",
                "mAP50", "mAP50-95", "ul_mAP50", "ul_mAP50-95", "time"):  # fmt: skip
        assert col in rows[0], col
    ckpt = load_checkpoint(run / "weights" / "last.pt")
    assert ckpt["epoch"] == 0 and ckpt["optimizer"] is not None and ckpt["imgsz"] == 64
    assert ckpt["train_cfg"]["train"]["epochs"] == 1
    model = model_from_checkpoint(run / "weights" / "best.pt")
    assert model.names == {0: "apple"}
    assert _run(tiny_data, tmp_path, "exp", "epochs=1").run_dir == tmp_path / "exp2"


def test_resume_reaches_the_same_weights(tiny_data, tmp_path):
    straight = _run(tiny_data, tmp_path, "straight", "epochs=2")

    def interrupt(trainer):
        trainer.stop = True

    half = _run(tiny_data, tmp_path, "half", "epochs=2", callbacks={"on_epoch_end": [interrupt]})
    assert load_checkpoint(half.last)["epoch"] == 0
    resumed = train(resume=half.last)
    a, b = load_checkpoint(straight.last), load_checkpoint(resumed.last)
    assert b["epoch"] == 1
    _assert_same_weights(a, b, "last.pt")
    # best.pt too: the tiny runs score a fitness of exactly 0.0, which must survive the resume
    a, b = load_checkpoint(straight.best), load_checkpoint(resumed.best)
    assert a["best_fitness"] == b["best_fitness"] and a["epoch"] == b["epoch"]
    _assert_same_weights(a, b, "best.pt")
    rows = list(csv.DictReader((resumed.run_dir / "results.csv").open()))
    assert [r["epoch"] for r in rows] == ["1", "2"]


def _assert_same_weights(a: dict, b: dict, what: str) -> None:
    for key in ("state_dict", "ema"):
        assert a[key].keys() == b[key].keys()
        for name in a[key]:
            assert torch.equal(a[key][name], b[key][name]), f"{what} {key}.{name} differs"


def test_nan_loss_stops_and_keeps_last_good_checkpoint(tiny_data, tmp_path):
    def plant_nan(trainer):
        if trainer.epoch == 1 and trainer.batch_index == 0:
            with torch.no_grad():
                next(trainer.model.parameters()).fill_(float("nan"))

    with pytest.raises(TrainingError, match="non-finite loss at epoch 2"):
        _run(tiny_data, tmp_path, "nan", "epochs=3", callbacks={"on_batch_start": [plant_nan]})
    ckpt = load_checkpoint(tmp_path / "nan" / "weights" / "last.pt")
    assert ckpt["epoch"] == 0
    assert all(
        torch.isfinite(v).all() for v in ckpt["state_dict"].values() if v.is_floating_point()
    )


def _toy() -> nn.Module:
    return nn.Sequential(nn.Conv2d(3, 8, 3), nn.BatchNorm2d(8), nn.Conv2d(8, 4, 1, bias=True))


def test_param_groups_no_decay_on_bias_and_norm():
    groups = param_groups(_toy())
    assert [p.shape for p in groups["weight"]] == [(8, 3, 3, 3), (4, 8, 1, 1)]
    assert [p.shape for p in groups["norm"]] == [(8,)]
    assert [p.shape for p in groups["bias"]] == [(8,), (8,), (4,)]
    for name in ("SGD", "AdamW", "Adam"):
        opt = build_optimizer(_toy(), name, lr=0.01, momentum=0.937, weight_decay=5e-4)
        decay = {g["name"]: g["weight_decay"] for g in opt.param_groups}
        assert decay == {"bias": 0.0, "weight": 5e-4, "norm": 0.0}
    sgd = build_optimizer(_toy(), "SGD")
    assert all(g["nesterov"] for g in sgd.param_groups)
    assert accumulation(16, 64, accumulate=False) == (1, 0.25)
    assert accumulation(16, 64, accumulate=True) == (4, 1.0)


def test_warmup_and_schedule():
    hyp = load_experiment(None, ["epochs=10", "warmup_epochs=2"])["train"]
    opt = build_optimizer(_toy(), "SGD", lr=0.01, momentum=0.937)
    sched = Schedule(hyp, batches_per_epoch=5)
    assert sched.nw == 10
    sched.apply(opt, 0, 0)
    lrs = {g["name"]: g["lr"] for g in opt.param_groups}
    assert lrs == {"bias": 0.1, "weight": 0.0, "norm": 0.0}
    assert opt.param_groups[0]["momentum"] == pytest.approx(0.8)
    sched.apply(opt, 10, 2)
    lf2 = 1 - 2 / 10 * (1 - 0.01)
    assert all(g["lr"] == pytest.approx(0.01 * lf2) for g in opt.param_groups)
    assert opt.param_groups[0]["momentum"] == pytest.approx(0.937)
    sched.apply(opt, 49, 9)
    assert opt.param_groups[1]["lr"] == pytest.approx(0.01 * (1 - 0.9 * 0.99))
    hyp["schedule"] = "cosine"
    cos = Schedule(hyp, 5)
    assert cos.lf(0) == pytest.approx(1.0) and cos.lf(10) == pytest.approx(0.01)
    short = Schedule({**hyp, "epochs": 1}, 5)
    assert short.nw == 0  # the last epoch is never warm-up


def test_ema_decay_ramp():
    model = _toy()
    ema = ModelEMA(model, decay=0.9999, tau=2000)
    assert ema.current_decay() == pytest.approx(0.9999 * (1 - math.exp(-1 / 2000)))
    with torch.no_grad():
        for p in model.parameters():
            p.add_(1.0)
    before = ema.ema[0].weight.clone()
    ema.update(model)
    d = 0.9999 * (1 - math.exp(-1 / 2000))
    expected = d * before + (1 - d) * model[0].weight
    assert torch.allclose(ema.ema[0].weight, expected) and ema.updates == 1


def test_experiment_base_overrides_and_model_yaml(tmp_path):
    exp = load_experiment(REPO / "configs/experiments/yolov5n.yaml", ["epochs=3", "mosaic=0"])
    assert exp["model"]["cfg"].endswith("configs/models/yolov5.yaml")
    assert exp["train"]["imgsz"] == 320 and exp["train"]["epochs"] == 3
    assert exp["augment"]["mosaic"] == 0 and exp["augment"]["close_mosaic"] == 5
    model = load_experiment(REPO / "configs/models/yolov8.yaml", ["scale=s", "scale=0.3"])
    assert model["model"]["scale"] == "s" and model["augment"]["scale"] == 0.3
    named = load_experiment("yolov8n.yaml")["model"]  # resolved once: the file and its scale
    assert named == {"cfg": str(REPO / "configs/models/yolov8.yaml"), "scale": "n"}
    same_name = load_experiment(REPO / "configs/experiments/yolov8-faster-se.yaml")
    assert same_name["model"]["cfg"] == str(REPO / "configs/models/yolov8-faster-se.yaml")
    with pytest.raises(ConfigError, match="did you mean epochs"):
        load_experiment(None, ["epochz=3"])
    child = tmp_path / "child.yaml"
    child.write_text(f"base: {REPO}/configs/experiments/default.yaml\ntrain: {{lr0: 0.02}}\n")
    cfg = load_experiment(child, ["train.batch=8"])
    assert cfg["train"]["lr0"] == 0.02 and cfg["train"]["batch"] == 8
    assert cfg["model"]["cfg"].endswith("yolov8.yaml")


def test_run_dirs_and_resume_lookup(tmp_path):
    from fruitnet.engine.trainer_state import find_last_checkpoint, increment_run_dir

    assert increment_run_dir(tmp_path, None) == tmp_path / "exp"
    assert increment_run_dir(tmp_path, None) == tmp_path / "exp2"
    assert increment_run_dir(tmp_path, "exp", exist_ok=True) == tmp_path / "exp"
    with pytest.raises(FileNotFoundError, match="no run"):
        find_last_checkpoint(None, tmp_path)
    last = tmp_path / "exp2" / "weights" / "last.pt"
    last.parent.mkdir(parents=True)
    last.write_bytes(b"")
    assert find_last_checkpoint(None, tmp_path) == last
    assert find_last_checkpoint(tmp_path / "exp2") == last
    with pytest.raises(ConfigError, match="workers"):
        load_experiment(None, ["workers=-1"])


DDP_WORKER = """
import os, sys, torch
from fruitnet.engine.experiment import load_experiment
from fruitnet.engine.trainer import Trainer, train
import fruitnet.engine.trainer as T
data, out = sys.argv[1], sys.argv[2]
seen = {}
def grab(trainer):
    seen["model"] = T.unwrap(trainer.model)
result = train(None, ["imgsz=64", "batch=2", "workers=0", "threads=1", "plots=false",
                      "epochs=1", f"data={data}", f"project={out}", "name=ddp", "exist_ok=true"],
               callbacks={"on_train_end": [grab]})
torch.save(seen["model"].state_dict(), os.path.join(out, f"rank{os.environ['RANK']}.pt"))
"""


@pytest.mark.slow
def test_ddp_two_cpu_processes_end_identical(tiny_data, tmp_path):
    script = tmp_path / "worker.py"
    script.write_text(textwrap.dedent(DDP_WORKER))
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2",
           "--master_port", "29533", str(script), str(tiny_data), str(tmp_path)]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OMP_WAIT_POLICY": "PASSIVE"}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    a = torch.load(tmp_path / "rank0.pt", weights_only=True)
    b = torch.load(tmp_path / "rank1.pt", weights_only=True)
    for name in a:
        assert torch.equal(a[name], b[name]), name
    assert (tmp_path / "ddp" / "weights" / "last.pt").is_file()
