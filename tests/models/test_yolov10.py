"""YOLOv10 end to end: Ultralytics 8.4.190 parity (both branches, the NMS-free decode), checkpoint
import, RepVGGDW fusion, ONNX without NMS, and train → predict / val / HarvestPipeline."""

from __future__ import annotations

import copy
import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn as nn

import fruitnet
from fruitnet.backbones.v10 import RepVGGDW
from fruitnet.models.checkpoint import load_checkpoint, model_from_checkpoint
from fruitnet.models.weights_import import import_weights

pytestmark = pytest.mark.usefixtures("one_torch_thread")

UL_PARAMS = {("n", 80): 2_775_520, ("s", 80): 8_128_272}


def calibrate(model: nn.Module, seed: int = 0, size: tuple[int, int] = (160, 224)) -> nn.Module:
    """BatchNorm statistics measured on random images, then eval mode. A random init's features
    shrink ~10× per stage (features 1e-8 at the head, every score at its prior); measured
    statistics keep them at unit scale, so scores differ across anchors and the top-k ranking
    is well defined, as with trained weights."""
    bns = [m for m in model.modules() if isinstance(m, nn.BatchNorm2d)]
    for bn in bns:
        bn.reset_running_stats()
        bn.momentum = None  # cumulative average over the calibration batch
    model.train()
    with torch.no_grad():
        model(torch.rand(4, 3, *size, generator=torch.Generator().manual_seed(seed)))
    for bn in bns:
        bn.momentum = 0.03
    return model.eval()


def head_maps(model: nn.Module, x: torch.Tensor) -> list[torch.Tensor]:
    """The head's train-mode output with every BatchNorm in eval (both branches)."""
    model.eval()
    model.model[-1].training = True
    try:
        with torch.no_grad():
            return model(x)
    finally:
        model.model[-1].training = False


@pytest.fixture(scope="module")
def ultralytics_tasks():
    return pytest.importorskip("ultralytics.nn.tasks")


@pytest.mark.parametrize("scale", ["n", "s"])
def test_ultralytics_yaml_builds_unchanged(scale, tmp_path):
    ul = pytest.importorskip("ultralytics")
    source = Path(ul.__file__).parent / "cfg" / "models" / "v10" / f"yolov10{scale}.yaml"
    named = tmp_path / source.name
    named.write_text(source.read_text())
    model = fruitnet.build_model(named, nc=80)  # nc 1: tests/golden/model_complexity.yaml
    assert sum(p.numel() for p in model.parameters()) == UL_PARAMS[(scale, 80)]
    shipped = fruitnet.build_model("yolov10.yaml", nc=80, scale=scale)
    assert [(k, v.shape) for k, v in model.state_dict().items()] == [
        (k, v.shape) for k, v in shipped.state_dict().items()
    ]


@pytest.mark.parametrize("scale", ["n", "s"])
def test_outputs_match_ultralytics_with_its_weights(ultralytics_tasks, scale):
    torch.manual_seed(0)
    ref = calibrate(ultralytics_tasks.DetectionModel(f"yolov10{scale}.yaml", nc=3, verbose=False))
    ref.model[-1].end2end = True  # YOLOv10's one-to-one inference (off by default in 8.4.190)
    ours = fruitnet.build_model("yolov10.yaml", nc=3, scale=scale)
    assert list(ours.state_dict()) == list(ref.state_dict())  # same names, same order
    ours.load_state_dict(ref.state_dict())
    x = torch.rand(2, 3, 160, 224, generator=torch.Generator().manual_seed(1))

    maps = head_maps(ours, x)
    ref.model[-1].training = True
    with torch.no_grad():
        want = ref(x)
    ref.model[-1].training = False
    for branch, level_maps in zip(("one2many", "one2one"), ours.head.split_branches(maps)):
        boxes = torch.cat([m[:, :64].flatten(2) for m in level_maps], 2)
        scores = torch.cat([m[:, 64:].flatten(2) for m in level_maps], 2)
        assert (boxes - want[branch]["boxes"]).abs().max().item() < 1e-4
        assert (scores - want[branch]["scores"]).abs().max().item() < 1e-4

    with torch.no_grad():
        rows, (ref_rows, _) = ours.eval()(x), ref(x)
    assert rows.shape == ref_rows.shape == (2, 300, 6)
    assert (rows - ref_rows).abs().max().item() < 1e-4
    assert rows[0, 0, 4] > 2 * rows[0, -1, 4]  # calibrated: a real ranking, not a tie


def test_ultralytics_v10_checkpoint_imports_with_same_outputs(ultralytics_tasks, tmp_path):
    from ultralytics.utils import IterableSimpleNamespace
    from ultralytics.utils.loss import E2EDetectLoss

    torch.manual_seed(0)
    ref = calibrate(ultralytics_tasks.DetectionModel("yolov10n.yaml", nc=80, verbose=False))
    # Saved as Ultralytics' trainer does (EMA module in fp16), with the criterion YOLOv10
    # checkpoints pickle: lower-case class names (v10Detect, v8DetectionLoss) that must import.
    ref.args = IterableSimpleNamespace(box=7.5, cls=0.5, dfl=1.5, imgsz=640)
    ref.criterion = E2EDetectLoss(ref)
    src = tmp_path / "yolov10n.pt"
    torch.save({"epoch": 3, "model": None, "ema": copy.deepcopy(ref).half(), "updates": 10,
                "train_args": {"imgsz": 640}, "version": "8.4.190"}, src)  # fmt: skip
    out = tmp_path / "imported.pt"
    model, report = import_weights(src, "yolov10n.yaml", out=out)
    n = len(model.state_dict())
    assert len(report.matched) == n and not report.shape_mismatch and not report.unexpected
    reference = ref.half().float().eval()
    reference.model[-1].end2end = True
    x = torch.rand(1, 3, 160, 224, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        want = reference(x)[0]
        got = model(x)
        again = model_from_checkpoint(load_checkpoint(out)).eval()(x)
    assert got.shape == want.shape == (1, 300, 6)
    assert (got - want).abs().max().item() < 1e-4
    assert (again - want).abs().max().item() < 1e-4
    from fruitnet.cli.app import main

    assert main(["import", str(src), "--config", "yolov10n.yaml", "--out", str(out)]) == 0


def test_fuse_reparameterises_repvggdw_and_keeps_outputs():
    torch.manual_seed(0)
    model = calibrate(fruitnet.build_model("yolov10.yaml", nc=2, scale="s"))
    assert sum(isinstance(m, RepVGGDW) for m in model.modules()) == 2  # layers 8 and 22 at s
    model.head.max_det = 20
    x = torch.rand(1, 3, 160, 224, generator=torch.Generator().manual_seed(3))
    maps = head_maps(model, x)
    with torch.no_grad():
        rows = model(x)
    fused = copy.deepcopy(model).fuse()
    assert not any(isinstance(m, nn.BatchNorm2d) for m in fused.modules())
    blocks = [m for m in fused.modules() if isinstance(m, RepVGGDW)]
    assert all(b.conv1 is None and b.conv.kernel_size == (7, 7) for b in blocks)
    for a, b in zip(maps, head_maps(fused, x)):  # fp32 fold noise, relative to the map's range
        assert (a - b).abs().max().item() < 1e-4 * a.abs().max().item()
    with torch.no_grad():
        again = fused(x)
    assert torch.equal(again[..., 5], rows[..., 5])
    assert (again[..., 4] - rows[..., 4]).abs().max().item() < 1e-4
    box_error = (again[..., :4] - rows[..., :4]).abs().max().item()
    assert box_error < 1e-4 * rows[..., :4].abs().max().item()  # pixels: fp32 noise via the DFL


def onnx_session(model: nn.Module, path: Path, **options):
    """Export ``model`` (dynamic shapes, traced small), check it has no NMS, open it in ORT."""
    import onnx
    import onnxruntime as ort

    from fruitnet.export.onnx_export import export_onnx

    path = export_onnx(copy.deepcopy(model), path, imgsz=160, dynamic=True, **options)
    ops = {node.op_type for node in onnx.load(str(path)).graph.node}
    assert "NonMaxSuppression" not in ops and "TopK" in ops
    return path, ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


def onnx_and_torch(model: nn.Module, sess, shape: tuple[int, ...]):
    """The ORT and torch outputs on one random batch of ``shape``."""
    x = torch.rand(*shape, generator=torch.Generator().manual_seed(sum(shape)))
    with torch.no_grad():
        want = model(x).numpy()
    return sess.run(None, {"images": x.numpy()})[0], want


@pytest.mark.export
def test_onnx_export_has_no_nms_and_matches_torch(tmp_path):
    pytest.importorskip("onnxruntime")
    from fruitnet.export.metadata import read_metadata

    # Measured BatchNorm statistics (distinct scores): the same rows in the same order, at other
    # sizes than the export's, down to fewer anchors (42) than rows (30 + padding).
    torch.manual_seed(0)
    model = calibrate(fruitnet.build_model("yolov10.yaml", nc=3, scale="n"))
    model.head.max_det = 30
    reference = copy.deepcopy(model).fuse()
    with pytest.warns(UserWarning, match="NMS-free: nms=True is ignored"):  # its own top-k
        path, sess = onnx_session(model, tmp_path / "v10.onnx", nms=True)
    meta = read_metadata(path)
    assert meta["nms"] is False and meta["max_det"] == 30
    assert meta["head_output_format"] == meta["output_format"] == "xyxy_score_class_topk"
    for shape in ((2, 3, 128, 96), (1, 3, 160, 160), (1, 3, 32, 64)):
        got, want = onnx_and_torch(reference, sess, shape)
        assert got.shape == want.shape == (shape[0], 30, 6)
        assert np.array_equal(got[..., 5], want[..., 5])
        assert np.abs(got[..., 4] - want[..., 4]).max() < 1e-4
        # boxes: float32 noise, amplified by the measured statistics' large folded weights
        assert np.abs(got[..., :4] - want[..., :4]).max() < 1e-4 * np.abs(want[..., :4]).max()

    from fruitnet.inference import OnnxDetector
    from fruitnet.inference.predictor import Predictor

    image = (np.random.default_rng(0).random((150, 170, 3)) * 255).astype(np.uint8)
    a = OnnxDetector(path, conf=0.01).predict(image)
    b = Predictor(reference, imgsz=160, conf=0.01).predict(image)
    assert len(a) == len(b) > 0
    # the same detections; rows whose scores differ by ~1e-7 may come in either order (an
    # anchor's box may appear once per class: match on box, class and score together)
    cost = np.abs(a.boxes[:, None] - b.boxes[None]).max(2)
    cost += 1e3 * (a.classes[:, None] != b.classes[None])
    cost += 1e3 * np.abs(a.scores[:, None] - b.scores[None])
    nearest = cost.argmin(1)
    assert sorted(nearest) == list(range(len(b)))
    assert np.array_equal(a.classes, b.classes[nearest])
    assert np.abs(a.boxes - b.boxes[nearest]).max() < 1e-2
    assert np.abs(a.scores - b.scores[nearest]).max() < 1e-4


@pytest.mark.slow
@pytest.mark.export
def test_onnx_random_init_rows_match_as_a_set(tmp_path):
    """Random init, rows for every (anchor, class) pair (max_det >= A·nc): the same set whatever
    the order of its near-equal scores; each column sorted, within 1e-4."""
    pytest.importorskip("onnxruntime")
    torch.manual_seed(0)
    model = fruitnet.build_model("yolov10.yaml", nc=3, scale="n").eval()
    model.head.max_det = 1024
    reference = copy.deepcopy(model).fuse()
    _, sess = onnx_session(model, tmp_path / "all.onnx")
    for shape in ((1, 3, 128, 96), (2, 3, 96, 160)):
        got, want = onnx_and_torch(reference, sess, shape)
        assert got.shape == want.shape == (shape[0], 1024, 6)
        assert np.abs(np.sort(got, 1) - np.sort(want, 1)).max() < 1e-4


# --------------------------------------------------------------------------- train and use
TINY = ["imgsz=64", "batch=4", "workers=0", "threads=1", "plots=false", "seed=0"]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """yolov10n after one epoch on 8 synthetic images (64²): a real run folder and best.pt."""
    from fruitnet.data import generate_dataset
    from fruitnet.engine.trainer import train

    root = tmp_path_factory.mktemp("v10")
    data = generate_dataset(root / "ds", train=8, val=4, imgsz=64, workers=0)
    result = train("yolov10n.yaml", [*TINY, "epochs=1", f"data={data}", f"project={root}"])
    return result, data


@pytest.fixture
def no_nms(monkeypatch):
    """NMS that fails if called: the NMS-free head must never reach it."""

    def refuse(*args, **kwargs):
        raise AssertionError("non_max_suppression called for an NMS-free head")

    monkeypatch.setattr("fruitnet.inference.predictor.non_max_suppression", refuse)
    monkeypatch.setattr("fruitnet.evaluation.validator.non_max_suppression", refuse)


def test_training_smoke_writes_finite_losses(trained):
    result, _ = trained
    (row,) = list(csv.DictReader((result.run_dir / "results.csv").open()))
    losses = [float(row[f"train/{k}"]) for k in ("box", "cls", "dfl")]
    assert all(np.isfinite(losses)) and all(v > 0 for v in losses)
    model = model_from_checkpoint(result.best)
    assert type(model.head).__name__ == "V10Detect" and model.head.nms_free


def test_predict_val_and_harvest_pipeline_run_without_nms(trained, no_nms, capsys):
    from fruitnet.cli.app import main
    from fruitnet.data.synthetic import camera_for_size
    from fruitnet.data.synthetic.writer import render_scene
    from fruitnet.harvest.pipeline import HarvestPipeline

    result, data = trained
    predictor = fruitnet.load(result.best, conf=0.0)
    image, depth, _ = render_scene(5, imgsz=128)
    det = predictor.predict(image, bgr=False)
    assert 0 < len(det) <= 300 and det.image_shape == (128, 128)
    assert np.all(np.diff(det.scores) <= 0)  # the head's ranking, best first
    assert predictor.postprocess(torch.zeros(1, 300, 6))[0].shape == (0, 6)  # zero rows dropped

    assert main(["val", "--weights", str(result.best), "--data", str(data), "--json"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["n_images"] == 4 and 0.0 <= metrics["map50"] <= 1.0

    pipeline = HarvestPipeline(fruitnet.load(result.best, conf=0.05), camera_for_size(128))
    records = pipeline(image, depth)
    assert isinstance(records, list)
    kept = fruitnet.load(result.best, conf=0.05).predict(image, bgr=False)
    assert len(records) == len(kept)
