"""Checkpoint import: Ultralytics / YOLOv5 pickles are read as data, malicious ones refused."""

from __future__ import annotations

import copy
import os
import sys
import types
from pathlib import Path

import pytest
import torch

import fruitnet
from fruitnet.models.checkpoint import load_checkpoint, model_from_checkpoint
from fruitnet.models.weights_import import (
    ImportWeightsError,
    UnsafeCheckpointError,
    import_weights,
    read_checkpoint,
)

ROOT = Path(__file__).resolve().parents[2]


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _perturb_bn(model: torch.nn.Module) -> None:
    """Non-default BN statistics, so a missed buffer shows up in the outputs."""
    gen = torch.Generator().manual_seed(0)
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.copy_(torch.rand(m.running_mean.shape, generator=gen) * 0.2 - 0.1)
            m.running_var.copy_(torch.rand(m.running_var.shape, generator=gen) * 1.5 + 0.5)


@pytest.fixture(scope="module")
def ultralytics_checkpoint(tmp_path_factory) -> tuple[Path, torch.nn.Module]:
    """A yolov8n checkpoint laid out as Ultralytics' trainer saves it (EMA module in fp16)."""
    tasks = pytest.importorskip("ultralytics.nn.tasks")
    torch.manual_seed(0)
    model = tasks.DetectionModel("yolov8n.yaml", nc=80, verbose=False)
    _perturb_bn(model)
    ema = copy.deepcopy(model).half()
    path = tmp_path_factory.mktemp("ultra") / "yolov8n.pt"
    torch.save(
        {
            "epoch": 10,
            "best_fitness": 0.5,
            "model": None,
            "ema": ema,
            "updates": 100,
            "optimizer": None,
            "train_args": {"imgsz": 640, "epochs": 100},
            "train_metrics": {"metrics/mAP50(B)": 0.5},
            "date": "2025-01-01",
            "version": "8.4.190",
        },  # fmt: skip
        path,
    )
    return path, ema.float().eval()


def test_ultralytics_checkpoint_imports_with_same_outputs(ultralytics_checkpoint, tmp_path):
    src, reference = ultralytics_checkpoint
    out = tmp_path / "imported.pt"
    model, report = import_weights(src, "yolov8n.yaml", out=out)
    n = len(model.state_dict())
    assert len(report.matched) == n and not report.shape_mismatch and not report.unexpected
    assert report.summary().startswith(f"matched {n}/{n}")
    x = torch.rand(2, 3, 160, 224, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        want = reference(x)
        want = want[0] if isinstance(want, (list, tuple)) else want
        got = model(x)
        again = model_from_checkpoint(load_checkpoint(out))(x)  # the saved fruitnet checkpoint
    assert got.shape == want.shape == (2, 84, 20 * 28 + 10 * 14 + 5 * 7)
    assert (got - want).abs().max().item() < 1e-4
    assert (again - want).abs().max().item() < 1e-4
    assert len(model.names) == 80


@pytest.mark.parametrize("config", ["yolo11n.yaml", "yolo12n.yaml"])
def test_ultralytics_yolo11_and_yolo12_import_with_same_outputs(config, tmp_path):
    tasks = pytest.importorskip("ultralytics.nn.tasks")
    torch.manual_seed(0)
    reference = tasks.DetectionModel(config, nc=80, verbose=False)
    _perturb_bn(reference)
    src = tmp_path / "u.pt"
    torch.save({"model": None, "ema": copy.deepcopy(reference).half()}, src)
    model, report = import_weights(src, config)
    assert len(report.matched) == len(model.state_dict()) and not report.unexpected
    x = torch.rand(1, 3, 160, 224, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        want = reference.half().float().eval()(x)
        want = want[0] if isinstance(want, (list, tuple)) else want
        assert (model(x) - want).abs().max().item() < 1e-4


def test_ultralytics_import_with_new_class_count_keeps_class_convs_at_init(ultralytics_checkpoint):
    model, report = import_weights(ultralytics_checkpoint[0], "yolov8n.yaml", nc=2)
    assert model.nc == 2
    # Only the class branches differ (their width is max(c0, min(nc, 100)): 80 vs 64 channels).
    assert report.shape_mismatch
    assert all(".cv3." in name for name, _, _ in report.shape_mismatch)
    assert not any(".cv2." in name for name in report.missing + report.unexpected)


def _as_yolov5_pickle(model: torch.nn.Module, monkeypatch) -> None:
    """Rebind classes to the original YOLOv5 module paths (models.yolo.Model, models.common.*)."""
    where = {
        "DetectionModel": ("models.yolo", "Model"), "AnchorDetect": ("models.yolo", "Detect"),
        "Conv": ("models.common", "Conv"), "C3": ("models.common", "C3"),
        "Bottleneck": ("models.common", "Bottleneck"), "SPPF": ("models.common", "SPPF"),
        "Concat": ("models.common", "Concat"),
    }  # fmt: skip
    fake = {name: types.ModuleType(name) for name in ("models", "models.yolo", "models.common")}
    for name, module in fake.items():
        monkeypatch.setitem(sys.modules, name, module)
    made: dict[type, type] = {}
    for m in model.modules():
        cls = type(m)
        if cls.__name__ in where and cls not in made:
            mod, new = where[cls.__name__]
            made[cls] = type(new, (cls,), {"__module__": mod})
            setattr(fake[mod], new, made[cls])
        if cls in made:
            m.__class__ = made[cls]


def test_yolov5_layout_checkpoint_imports(tmp_path, monkeypatch):
    torch.manual_seed(0)
    original = fruitnet.build_model("yolov5n.yaml", nc=80).eval()
    _perturb_bn(original)
    reference = copy.deepcopy(original)
    _as_yolov5_pickle(original, monkeypatch)
    src = tmp_path / "yolov5n.pt"
    torch.save({"epoch": -1, "model": original, "ema": None, "opt": {"imgsz": 640}}, src)
    monkeypatch.undo()  # the fake 'models' package is gone: the import must not need it
    model, report = import_weights(src, "yolov5n.yaml")
    assert len(report.matched) == len(model.state_dict())
    x = torch.rand(1, 3, 192, 256)
    with torch.no_grad():
        assert (model(x) - reference(x)).abs().max().item() < 1e-4


class _SystemCall:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


class _OpenFile:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return open, (str(self.marker), "w")


@pytest.mark.parametrize(("payload", "named"), [(_SystemCall, "system"), (_OpenFile, "open")])
def test_malicious_reduce_is_refused_without_running(tmp_path, payload, named):
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pt"
    torch.save({"model": {"w": torch.zeros(3)}, "extra": payload(marker)}, path)
    with pytest.raises(UnsafeCheckpointError, match=named):
        read_checkpoint(path)
    with pytest.raises(UnsafeCheckpointError):
        import_weights(path, "yolov8n.yaml")
    assert not marker.exists()


def test_cli_refuses_malicious_checkpoint_with_exit_code_2(tmp_path, capsys, load_tool):
    import_tool = load_tool("import_weights")
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pt"
    torch.save({"model": _SystemCall(marker)}, path)
    out = tmp_path / "o.pt"
    code = import_tool.main([str(path), "--config", "yolov8n.yaml", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("error:") and "system" in err and len(err.strip().splitlines()) == 1
    assert not marker.exists() and not out.exists()


def test_refuses_non_torch_files_and_checkpoints_without_tensors(tmp_path):
    text = tmp_path / "notes.pt"
    text.write_text("not a checkpoint")
    with pytest.raises(ImportWeightsError, match="not a torch zip"):
        read_checkpoint(text)
    empty = tmp_path / "empty.pt"
    torch.save({"epoch": 3, "names": ["a"]}, empty)
    with pytest.raises(ImportWeightsError, match="no model tensors"):
        import_weights(empty, "yolov8n.yaml")


def test_wrong_config_is_refused(ultralytics_checkpoint):
    with pytest.raises(ImportWeightsError, match="tensors match"):
        import_weights(ultralytics_checkpoint[0], "yolov5n.yaml")
