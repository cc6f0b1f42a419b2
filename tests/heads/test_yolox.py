"""YOLOXHead and YOLOXLoss: decode, priors, a hand-checked loss, the L1 switch, training through
the Trainer, prediction, ONNX export (with and without in-graph NMS) and the HarvestPipeline."""

from __future__ import annotations

import copy
import csv
import math

import numpy as np
import pytest
import torch
import torch.nn as nn
import torch.nn.functional as F

import fruitnet
from fruitnet import registry
from fruitnet.heads import YOLOXHead
from fruitnet.heads.base import Head
from fruitnet.heads.yolox_loss import YOLOXLoss

pytestmark = pytest.mark.usefixtures("one_torch_thread")
SMALL = (16, 24, 32)
STRIDES = (8, 16, 32)


def test_registry_entries_and_layout():
    spec = registry.get("YOLOXHead")
    assert spec.role == "head" and spec.scaled_args == ("hidden_channels",)
    assert spec.scale_kwargs == {"nano": {"depthwise": True}}
    assert Head.for_output_format("yolox_xywh_obj_cls") is YOLOXHead
    assert YOLOXHead.loss_names == YOLOXLoss.loss_names == ("iou", "obj", "cls", "l1")
    for name in ("BaseConv", "CSPLayer", "Focus"):
        assert registry.get(name).role == "block"


@pytest.mark.parametrize(("scale", "hidden"), [("nano", 64), ("tiny", 96), ("s", 128)])
def test_hidden_width_is_256_times_width_and_priors_are_one_percent(scale: str, hidden: int):
    head = fruitnet.build_model("yolox.yaml", nc=2, scale=scale).head
    assert [s.conv.out_channels for s in head.stems] == [hidden] * 3
    prior = math.log(0.01 / 0.99)
    for conv in (*head.cls_preds, *head.obj_preds):
        torch.testing.assert_close(conv.bias, torch.full_like(conv.bias, prior))
    assert head.stride.tolist() == [8.0, 16.0, 32.0]


def test_train_and_eval_shapes_and_a_hand_made_decode():
    head = YOLOXHead(3, 16, in_channels=SMALL)
    head.set_strides(STRIDES)
    x = [torch.randn(2, c, 96 // s, 64 // s) for c, s in zip(SMALL, STRIDES)]
    raw = head(x)
    assert [tuple(r.shape) for r in raw] == [(2, 8, 12, 8), (2, 8, 6, 4), (2, 8, 3, 2)]
    assert head.eval()(x).shape == (2, 96 + 24 + 6, 8)

    one = YOLOXHead(2, 16, in_channels=[16]).eval()
    one.set_strides([8])
    r = torch.zeros(1, 7, 2, 3)
    # cell (row 1, column 2) is anchor 5: t_xy (0.25, 0.5), t_wh (log 2, log 0.5), obj 0, cls
    r[0, :, 1, 2] = torch.tensor([0.25, 0.5, math.log(2), math.log(0.5), 0.0, -20.0, math.log(3)])
    out = one.decode([r])
    expected = [(0.25 + 2) * 8, (0.5 + 1) * 8, 16, 4, 0.5, torch.sigmoid(torch.tensor(-20.0)), 0.75]
    torch.testing.assert_close(out[0, 5], torch.tensor(expected), atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(out[0, 0, :4], torch.tensor([0.0, 0.0, 8.0, 8.0]))  # cell (0, 0)
    boxes, scores = YOLOXHead.split_decoded(out)
    torch.testing.assert_close(boxes[0, 5], torch.tensor([10.0, 10.0, 26.0, 14.0]))
    torch.testing.assert_close(scores[0, 5], out[0, 5, 5:] * 0.5)  # objectness × class


def test_arguments_are_checked():
    with pytest.raises(ValueError, match="prior_prob"):
        YOLOXHead(2, prior_prob=1.0, in_channels=SMALL)
    head = YOLOXHead(2, in_channels=SMALL)
    with pytest.raises(ValueError, match="3 positive strides"):
        head.set_strides([8, 16])
    with pytest.raises(RuntimeError, match="strides are not set"):
        head.eval()([torch.zeros(1, c, 4, 4) for c in SMALL])


def _one_gt_case(nc: int = 2):
    """One level (stride 8) of a 32×32 image, all raw outputs 0 but class 1's logit 2, one GT
    (12, 12, 8, 8) of class 1. Every anchor predicts an 8×8 box at its cell corner; four overlap
    the GT with IoU 1/7, but only cell (1, 1) has its centre inside the box: k = ⌊4/7⌋ → 1, and the
    other three pay the 1e5 outside-the-box cost, so anchor 5 is the one positive."""
    raw = torch.zeros(1, 5 + nc, 4, 4)
    raw[0, 6] = 2.0
    targets = torch.tensor([[0, 1, 12 / 32, 12 / 32, 8 / 32, 8 / 32]])
    return [raw], targets, YOLOXLoss(nc, [8.0])


def test_loss_hand_checked_for_one_gt():
    raw, targets, criterion = _one_gt_case()
    assigned, items = criterion.terms(raw, targets)
    assert assigned.fg_mask[0].nonzero().flatten().tolist() == [5]
    iou = 1 / 7
    assert float(assigned.ious[0, 5]) == pytest.approx(iou, rel=1e-5)
    softplus2 = math.log1p(math.exp(2.0))
    expected = [
        5.0 * (1 - iou**2),  # IoU loss, reg_weight 5
        16 * math.log(2),  # objectness BCE at logit 0 over 16 anchors, / 1 positive
        math.log(2) + softplus2 - 2.0 * iou,  # class BCE against (0, IoU) at logits (0, 2)
        0.0,  # L1 off
    ]
    torch.testing.assert_close(items, torch.tensor(expected), rtol=1e-5, atol=1e-6)
    loss, detached = criterion(raw, targets)
    assert float(loss) == pytest.approx(sum(expected), rel=1e-5)  # batch 1
    assert not detached.requires_grad


def test_l1_term_and_its_epoch_switch():
    raw, targets, criterion = _one_gt_case()
    assert criterion.use_l1 is False and criterion.l1_epochs == 10
    criterion.set_epoch(89, 100)  # the last 10 epochs start at epoch 90
    assert criterion.use_l1 is False
    criterion.set_epoch(90, 100)
    assert criterion.use_l1 is True
    l1 = float(criterion.terms(raw, targets)[1][3])
    # target offsets (12/8 − 1, 12/8 − 1, log(8/8 + 1e-8), log(8/8 + 1e-8)) against raw zeros
    assert l1 == pytest.approx(0.5 + 0.5 + 2e-8, abs=1e-6)
    assert YOLOXLoss(2, [8.0], {"use_l1": True, "l1": 2.0}).terms(raw, targets)[1][3] == (
        pytest.approx(2 * l1)
    )
    never = YOLOXLoss(2, [8.0], {"l1_epochs": 0})
    never.set_epoch(99, 100)
    assert never.use_l1 is False


def test_loss_without_targets_trains_objectness_only():
    head = YOLOXHead(2, 16, in_channels=SMALL)
    head.set_strides(STRIDES)
    raw = head([torch.randn(2, c, 64 // s, 64 // s) for c, s in zip(SMALL, STRIDES)])
    loss, items = head.build_loss({"obj": 1.0, "box": 7.5})(raw, torch.zeros(0, 6))
    assert items[[0, 2, 3]].tolist() == [0.0, 0.0, 0.0]
    obj = torch.cat([r[:, 4].flatten() for r in raw])
    want = F.binary_cross_entropy_with_logits(obj, torch.zeros_like(obj), reduction="sum")
    assert float(items[1]) == pytest.approx(float(want.detach()), rel=1e-5)
    assert float(loss.detach()) == pytest.approx(2 * float(want.detach()), rel=1e-5)  # × B
    loss.backward()
    assert float(head.obj_preds[0].bias.grad.abs().sum()) > 0
    assert float(head.cls_preds[0].weight.grad.abs().sum()) == 0  # no positives: no class term


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A YOLOX-nano trained 2 epochs through the Trainer on an embedded-style synthetic set, L1
    scheduled for the last epoch by the trainer (``YOLOXLoss.set_epoch``)."""
    from fruitnet.data import generate_dataset
    from fruitnet.engine.trainer import train

    root = tmp_path_factory.mktemp("yolox_train")
    data = generate_dataset(root / "ds", train=8, val=4, imgsz=64, workers=0)
    hyp = ["model.cfg=yolox.yaml", "model.scale=nano", "imgsz=64", "batch=4", "workers=0",
           "threads=1", "plots=false", "seed=3", "epochs=2", "train.loss.l1_epochs=1"]  # fmt: skip
    result = train(None, [*hyp, f"data={data}", f"project={root}", "name=run"])
    return result, data


def test_trains_validates_and_predicts_through_the_public_api(trained):
    result, data = trained
    rows = list(csv.DictReader((result.run_dir / "results.csv").open()))
    assert len(rows) == 2
    for column in ("train/iou", "train/obj", "train/cls", "train/l1", "mAP50", "mAP50-95"):
        assert column in rows[0]
    assert float(rows[0]["train/l1"]) == 0 and float(rows[1]["train/l1"]) > 0  # last epoch only
    assert all(float(rows[0][f"train/{k}"]) > 0 for k in ("iou", "obj", "cls"))
    predictor = fruitnet.load(result.best, conf=0.0)
    assert isinstance(predictor.model.head, YOLOXHead) and predictor.model.scale == "nano"
    image = np.zeros((70, 90, 3), np.uint8)
    dets = predictor.predict(image)
    assert dets.image_shape == (70, 90) and len(dets) > 0
    assert (dets.boxes[:, [0, 2]] <= 90 + 1e-3).all() and (dets.scores <= 1).all()


def _detecting(config: str, image: np.ndarray, nc: int = 3) -> nn.Module:
    """Random weights with BatchNorm statistics of ``image``, the class priors lifted to ~0.5
    and the objectness bias shifted so that ~150 anchors score above 0.25: distinct, overlapping
    detections to compare."""
    torch.manual_seed(0)
    model = fruitnet.build_model(config, nc=nc, scale="nano")
    x = torch.from_numpy(image).permute(2, 0, 1)[None].float() / 255
    for m in model.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.momentum = None
            m.reset_running_stats()
    model.train()
    with torch.no_grad():
        model(torch.cat((x, x.flip(2))))
        model.eval()
        for conv in model.head.cls_preds:
            conv.bias.zero_()
        pred = model(x)
        best = pred[0, :, 5:].amax(1)  # class score; the objectness shift brings it to 0.25
        rank = (pred[0, :, 4] * best).sort(descending=True).indices[150]
        shift = float(torch.logit(0.25 / best[rank]) - torch.logit(pred[0, rank, 4]))
        for conv in model.head.obj_preds:
            conv.bias.add_(shift)
    return model


@pytest.mark.export
@pytest.mark.parametrize(
    "config", ["yolox.yaml", pytest.param("yolox-c3k2.yaml", marks=pytest.mark.slow)]
)
def test_onnx_export_raw_and_with_nms_equals_torch(config: str, tmp_path):
    ort = pytest.importorskip("onnxruntime")
    from fruitnet.data.synthetic import render_scene
    from fruitnet.export.metadata import read_metadata
    from fruitnet.export.onnx_export import export_onnx
    from fruitnet.inference import OnnxDetector
    from fruitnet.inference.predictor import Predictor

    torch.manual_seed(0)
    plain = fruitnet.build_model(config, nc=3, scale="nano").eval()  # as tests/export's parity
    reference = copy.deepcopy(plain).fuse()
    raw = export_onnx(plain, tmp_path / "raw.onnx", imgsz=160, dynamic=True)
    meta = read_metadata(raw)
    assert meta["head_output_format"] == meta["output_format"] == "yolox_xywh_obj_cls"
    assert OnnxDetector(raw).head is YOLOXHead  # its split_decoded reads the graph's output
    session = ort.InferenceSession(str(raw), providers=["CPUExecutionProvider"])
    for shape in ((1, 3, 160, 160), (2, 3, 96, 224)):
        x = torch.rand(shape, generator=torch.Generator().manual_seed(shape[3]))
        with torch.no_grad():
            want = reference(x).numpy()
        got = session.run(None, {"images": x.numpy()})[0]
        assert got.shape == want.shape
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)

    # in-graph NMS (through the head's split_decoded) against the torch predictor
    image = np.ascontiguousarray(render_scene(3, imgsz=160)[0])
    model = _detecting(config, image)
    torch_det = Predictor(copy.deepcopy(model).fuse(), imgsz=160).predict(image, bgr=False)
    nms = export_onnx(model, tmp_path / "nms.onnx", imgsz=160, dynamic=True, nms=True)
    det = OnnxDetector(nms).predict(image, bgr=False)
    assert len(det) == len(torch_det) > 5
    # A random network's float32 noise floor (BatchNorm of one image) is ~1e-2 px, and scores
    # 1e-5 apart may swap places: each detection is matched to its nearest torch one.
    gap = np.abs(det.boxes[:, None] - torch_det.boxes[None]).max(2)
    gap[det.classes[:, None] != torch_det.classes[None]] = np.inf
    nearest = gap.argmin(1)
    assert sorted(nearest.tolist()) == list(range(len(det)))  # one to one
    assert gap.min(1).max() < 2e-2
    assert np.abs(det.scores - torch_det.scores[nearest]).max() < 1e-4


def test_runs_in_the_harvest_pipeline():
    from fruitnet.data.synthetic import render_scene
    from fruitnet.data.synthetic.camera import camera_for_size
    from fruitnet.harvest.pipeline import HarvestPipeline
    from fruitnet.inference.predictor import Predictor

    image, depth, _ = render_scene(5, imgsz=160)
    model = _detecting("yolox.yaml", np.ascontiguousarray(image), nc=1).fuse()
    predictor = Predictor(model, imgsz=160, conf=0.25)
    dets = predictor.predict(image, bgr=False)
    records = HarvestPipeline(predictor, camera_for_size(160))(image, depth)
    assert len(records) == len(dets) > 5
    assert all(r.decision for r in records)
    np.testing.assert_allclose([r.box for r in records], dets.boxes, atol=1e-4)


@pytest.mark.slow
def test_training_reduces_the_loss_on_the_training_images(tmp_path):
    """40 short epochs (80 steps, augmentation off) through the trainer lower the YOLOX loss on
    the training images, measured with BatchNorm on the batch as in training, against a fresh
    initialisation (measured: iou 4.68 → 3.83, obj 4.86 → 1.88, total −35 %). The class term is
    no measure: its targets are the IoUs, which grow as the boxes improve."""
    from fruitnet.data import generate_dataset
    from fruitnet.data.config import load_data_config
    from fruitnet.data.dataset import build_dataset
    from fruitnet.data.loader import build_dataloader, to_model_input
    from fruitnet.engine.trainer import train
    from fruitnet.models.checkpoint import model_from_checkpoint

    data = generate_dataset(tmp_path / "ds", train=16, val=4, imgsz=96, workers=0)
    off = [f"augment.{k}=0" for k in ("mosaic", "hsv_h", "hsv_s", "hsv_v", "fliplr", "translate",
                                      "scale")]  # fmt: skip
    hyp = ["model.scale=nano", "imgsz=96", "batch=8", "workers=0", "plots=false", "seed=0",
           "epochs=40", "warmup_epochs=1", "val_every=100", *off]  # fmt: skip
    result = train("yolox.yaml", [*hyp, f"data={data}", f"project={tmp_path}"])
    dataset = build_dataset(load_data_config(data), "train", 96, training=False, stride=32)
    batch = next(iter(build_dataloader(dataset, 16, workers=0, shuffle=False)))
    x = to_model_input(batch["img"], torch.device("cpu"))

    def losses(model: nn.Module) -> torch.Tensor:
        with torch.no_grad():
            return model.head.build_loss()(model.train()(x), batch["targets"])[1]

    torch.manual_seed(0)
    before = losses(fruitnet.build_model("yolox.yaml", nc=1, scale="nano"))
    after = losses(model_from_checkpoint(result.last))
    print(f"YOLOX-nano (iou, obj, cls, l1) on the training images: {before} -> {after}")
    assert float(after.sum()) < 0.8 * float(before.sum())
    assert float(after[0]) < 0.9 * float(before[0]) and float(after[1]) < 0.6 * float(before[1])
