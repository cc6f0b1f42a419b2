"""Losses and assignment: hand-checked small cases, the loss contract, Ultralytics parity."""

from __future__ import annotations

import math
import types

import pytest
import torch
import torch.nn.functional as F

from fruitnet.heads import AnchorDetect, Detect
from fruitnet.heads.anchor_loss import AnchorLoss
from fruitnet.heads.assigner import TaskAlignedAssigner
from fruitnet.heads.detect_loss import DetectionLoss, pad_targets

SMALL = (16, 32, 64)
STRIDES = (8, 16, 32)


def shifted_ciou(w: float, h: float, dx: float, dy: float) -> float:
    """CIoU of two w×h boxes whose centres differ by (dx, dy): same aspect, so v = 0."""
    inter = max(w - abs(dx), 0) * max(h - abs(dy), 0)
    iou = inter / (2 * w * h - inter)
    return iou - (dx * dx + dy * dy) / ((w + abs(dx)) ** 2 + (h + abs(dy)) ** 2)


def log_softmax(logits: list[float]) -> list[float]:
    top = max(logits)
    log_z = top + math.log(sum(math.exp(v - top) for v in logits))
    return [v - log_z for v in logits]


def dfl_by_hand(logp: list[float], target: float) -> float:
    left = int(target)
    return -((left + 1 - target) * logp[left] + (target - left) * logp[left + 1])


# --------------------------------------------------------------------------- v8 / TAL, by hand
def test_v8_one_gt_hand_checked():
    """One level (stride 8, 8×8 cells), nc = 1, one GT (16, 16, 40, 32) px = (2, 2, 5, 4) cells.

    Anchor centres strictly inside: columns 2–4, rows 2–3 → anchors 18, 19, 20, 26, 27, 28. Every
    anchor predicts the same ltrb (1.5, 0.5, 1.5, 1.5): anchor (3.5, 2.5) hits the GT exactly, the
    others are the GT shifted by whole cells, so their CIoU has a closed form.
    """
    reg_max = 16
    head = Detect(1, in_channels=[16])
    head.set_strides([8])
    loss_fn = head.build_loss()
    raw = torch.full((1, 4 * reg_max + 1, 8, 8), -20.0)
    side_bins = ((1, 2), (0, 1), (1, 2), (1, 2))  # expectations 1.5, 0.5, 1.5, 1.5
    for side, bins in enumerate(side_bins):
        for k in bins:
            raw[0, side * reg_max + k] = 0.0
    raw[0, -1] = 0.0  # class logit 0 → score 0.5, BCE = log 2 whatever the target
    targets = torch.tensor([[0.0, 0.0, 28 / 64, 24 / 64, 24 / 64, 16 / 64]])

    # Assignment.
    flat = raw.view(1, 65, -1).permute(0, 2, 1)
    points = torch.stack(torch.meshgrid(torch.arange(8.0), torch.arange(8.0), indexing="xy"), -1)
    points = points.reshape(-1, 2) + 0.5
    pred = loss_fn.decode(points, flat[..., :64].contiguous())
    labels, gt, valid = pad_targets(targets, 1, torch.tensor([64.0] * 4))
    a = loss_fn.assigner(flat[..., 64:].sigmoid(), pred * 8, points * 8, labels, gt, valid)
    positives = [18, 19, 20, 26, 27, 28]
    assert a.fg_mask[0].nonzero().view(-1).tolist() == positives
    ciou = {i: shifted_ciou(3, 2, (i % 8) - 3, (i // 8) - 2) for i in positives}
    # Scores are all 0.5, so t ∝ CIoU⁶ and the best anchor's CIoU is 1: target = CIoU⁶.
    expected_scores = torch.zeros(64)
    for i, c in ciou.items():
        expected_scores[i] = c**6
    torch.testing.assert_close(a.scores[0, :, 0], expected_scores, atol=1e-5, rtol=1e-4)
    assert a.boxes[0, 27].tolist() == [16.0, 16.0, 40.0, 32.0]

    # Loss values.
    s = sum(c**6 for c in ciou.values())
    box = sum((1 - c) * c**6 for c in ciou.values()) / s
    cls = 64 * math.log(2) / s
    logp = [log_softmax([0.0 if k in bins else -20.0 for k in range(16)]) for bins in side_bins]
    dfl = 0.0
    for i, c in ciou.items():
        ax, ay = i % 8 + 0.5, i // 8 + 0.5
        ltrb = (ax - 2, ay - 2, 5 - ax, 4 - ay)
        dfl += c**6 * sum(dfl_by_hand(lp, t) for lp, t in zip(logp, ltrb)) / 4
    dfl /= s
    loss, items = loss_fn([raw.requires_grad_(True)], targets)
    expected = torch.tensor([7.5 * box, 0.5 * cls, 1.5 * dfl])
    torch.testing.assert_close(items, expected, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(loss, items.sum())  # batch size 1
    assert not items.requires_grad and loss.requires_grad


def test_tal_conflict_keeps_max_iou_gt_and_normalises_per_gt():
    """Anchor 1 lies in both GTs and predicts GT 2 exactly: it goes to GT 2."""
    points = torch.tensor([[10.0, 10.0], [20.0, 10.0], [30.0, 10.0]])
    gt = torch.tensor([[[5.0, 5.0, 25.0, 15.0], [15.0, 5.0, 35.0, 15.0]]])
    pred = torch.stack((gt[0, 0], gt[0, 1], gt[0, 1] + torch.tensor([2.0, 0.0, 2.0, 0.0])))[None]
    scores = torch.full((1, 3, 2), 0.5)
    labels = torch.tensor([[[0.0], [1.0]]])
    a = TaskAlignedAssigner(topk=10, num_classes=2)(
        scores, pred, points, labels, gt, torch.ones(1, 2, 1)
    )
    assert a.fg_mask.tolist() == [[True, True, True]]
    assert a.gt_index.tolist() == [[0, 1, 1]] and a.labels.tolist() == [[0, 1, 1]]
    c = shifted_ciou(20, 10, 2, 0)
    expected = torch.tensor([[[1.0, 0.0], [0.0, 1.0], [0.0, c**6]]])
    torch.testing.assert_close(a.scores, expected, atol=1e-5, rtol=1e-4)


def test_tal_min_box_side_and_padding():
    points = torch.tensor([[4.0, 4.0], [12.0, 12.0], [20.0, 20.0], [12.0, 20.0], [20.0, 12.0]])
    tiny = torch.tensor([[[14.0, 14.0, 16.0, 16.0], [0.0, 0.0, 0.0, 0.0]]])  # second = padding
    valid = torch.tensor([[[1.0], [0.0]]])
    args = (torch.full((1, 5, 1), 0.5), torch.zeros(1, 5, 4), points, torch.zeros(1, 2, 1), tiny)
    plain = TaskAlignedAssigner(num_classes=1)
    assert not plain.in_box(points, tiny).any()
    assert not plain(*args, valid).fg_mask.any()
    floored = TaskAlignedAssigner(num_classes=1, min_box_side=16)  # box becomes (7, 7, 23, 23)
    assert floored.in_box(points, tiny)[0, 0].tolist() == [False, True, True, True, True]
    # Pred boxes are all-zero (CIoU ≤ 0 → metric 0), yet in-box candidates stay positive.
    assert floored(*args, valid).fg_mask.tolist() == [[False, True, True, True, True]]
    assert floored(*args, torch.zeros(1, 2, 1)).fg_mask.sum() == 0  # all padding: nothing


def test_pad_targets_groups_by_image_keeping_order():
    t = torch.tensor(
        [[2, 1, 0.5, 0.5, 0.2, 0.2], [0, 3, 0.25, 0.5, 0.5, 0.5], [2, 0, 0.1, 0.1, 0.1, 0.1]]
    )
    labels, boxes, valid = pad_targets(t, 4, torch.tensor([100.0, 200.0, 100.0, 200.0]))
    assert labels.shape == (4, 2, 1) and valid[..., 0].tolist() == [
        [True, False],
        [False, False],
        [True, True],
        [False, False],
    ]
    assert labels[2, :, 0].tolist() == [1.0, 0.0]
    assert boxes[0, 0].tolist() == [0.0, 50.0, 50.0, 150.0]
    assert pad_targets(torch.zeros(0, 6), 3, torch.ones(4))[1].shape == (3, 0, 4)


def random_raw(head, batch: int, h: int, w: int, seed: int):
    g = torch.Generator().manual_seed(seed)
    shapes = [(batch, head.no, h // s, w // s) for s in STRIDES]
    if isinstance(head, AnchorDetect):
        shapes = [(batch, head.na, h // s, w // s, head.no) for s in STRIDES]
    return [torch.randn(*shape, generator=g).requires_grad_(True) for shape in shapes]


def random_targets(batch: int, nc: int, seed: int, empty_image: int | None = 1):
    g = torch.Generator().manual_seed(seed)
    rows = []
    for i in range(batch):
        if i == empty_image:
            continue
        for _ in range(int(torch.randint(1, 7, (1,), generator=g))):
            xy = torch.rand(2, generator=g) * 0.8 + 0.1
            wh = torch.rand(2, generator=g) * 0.4 + 0.01
            c = float(torch.randint(0, nc, (1,), generator=g))
            rows.append([float(i), c, *xy.tolist(), *wh.tolist()])
    return torch.tensor(rows)


def test_v8_loss_contract_and_no_targets():
    head = Detect(2, in_channels=SMALL)
    head.set_strides(STRIDES)
    loss_fn = head.build_loss({"box": 7.5, "lr0": 0.01})  # unknown keys are ignored
    assert isinstance(loss_fn, DetectionLoss) and loss_fn.loss_names == head.loss_names
    raw = random_raw(head, 3, 64, 96, 0)
    loss, items = loss_fn(raw, random_targets(3, 2, 0))
    assert loss.shape == () and items.shape == (3,) and not items.requires_grad
    torch.testing.assert_close(loss, items.sum() * 3)
    loss.backward()
    loss, items = loss_fn(raw, torch.zeros(0, 6))
    assert items[0] == 0 and items[2] == 0 and items[1] > 0
    loss.backward()
    with pytest.raises(ValueError, match="strides"):
        Detect(2, in_channels=SMALL).build_loss()


@pytest.fixture
def ultra_v8_loss(monkeypatch):
    head_mod = pytest.importorskip("ultralytics.nn.modules.head")
    loss_mod = pytest.importorskip("ultralytics.utils.loss")

    def build(nc: int):
        monkeypatch.setattr(head_mod.Detect, "legacy", True)
        ref_head = head_mod.Detect(nc, ch=SMALL)
        ref_head.stride = torch.tensor(STRIDES, dtype=torch.float32)
        model = torch.nn.Module()
        model.model = torch.nn.ModuleList([ref_head])
        model.args = types.SimpleNamespace(box=7.5, cls=0.5, dfl=1.5)
        return loss_mod.v8DetectionLoss(model)

    return build


@pytest.mark.parametrize(("nc", "seed"), [(1, 0), (3, 1), (3, 2)])
def test_v8_loss_matches_ultralytics(ultra_v8_loss, nc: int, seed: int):
    head = Detect(nc, in_channels=SMALL)
    head.set_strides(STRIDES)
    ours, ref = head.build_loss(), ultra_v8_loss(nc)
    raw = random_raw(head, 4, 128, 96, seed)
    targets = random_targets(4, nc, seed)
    b = raw[0].shape[0]
    preds = {
        "boxes": torch.cat([r[:, :64].reshape(b, 64, -1) for r in raw], 2),
        "scores": torch.cat([r[:, 64:].reshape(b, nc, -1) for r in raw], 2),
        "feats": raw,
    }
    batch = {"batch_idx": targets[:, 0], "cls": targets[:, 1:2], "bboxes": targets[:, 2:]}
    ref_loss, ref_items = ref(preds, batch)
    ref_grad = torch.autograd.grad(ref_loss.sum(), raw)
    loss, items = ours(raw, targets)
    grad = torch.autograd.grad(loss, raw)
    torch.testing.assert_close(loss, ref_loss.sum(), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(items, torch.stack(list(ref_items.values())), atol=1e-5, rtol=1e-5)
    for g, rg in zip(grad, ref_grad):
        torch.testing.assert_close(g, rg, atol=1e-6, rtol=1e-5)


def test_tal_matches_ultralytics_on_random_boxes():
    tal = pytest.importorskip("ultralytics.utils.tal")
    g = torch.Generator().manual_seed(3)
    points, strides = tal.make_anchors(
        [torch.zeros(1, 1, 80 // s, 64 // s) for s in (1, 2, 4)], STRIDES
    )
    points = points * strides
    b, m, c, a = 3, 6, 4, points.shape[0]

    def boxes(n: tuple[int, ...], scale: float, low: float) -> torch.Tensor:
        xy = torch.rand(*n, 2, generator=g) * torch.tensor([512.0, 640.0])
        wh = torch.rand(*n, 2, generator=g) * scale + low
        return torch.cat((xy - wh / 2, xy + wh / 2), -1)

    for _ in range(3):
        scores, pred = torch.rand(b, a, c, generator=g), boxes((b, a), 200.0, 5.0)
        valid = torch.ones(b, m, 1)
        valid[1, 4:] = 0
        valid[2] = 0
        gt, labels = boxes((b, m), 150.0, 2.0) * valid, torch.randint(0, c, (b, m, 1)) * valid
        gt[:2, 1] = gt[:2, 0] + 4.0  # overlapping pairs: anchors claimed by two GTs
        ref = tal.TaskAlignedAssigner(10, c, 0.5, 6.0, stride=list(STRIDES))
        _, ref_boxes, ref_scores, ref_fg, ref_idx = ref(scores, pred, points, labels, gt, valid)
        ours = TaskAlignedAssigner(10, c, 0.5, 6.0, min_box_side=16)(
            scores, pred, points, labels, gt, valid
        )
        assert torch.equal(ours.fg_mask, ref_fg) and ref_fg.sum() > 10
        assert torch.equal(ours.gt_index[ref_fg], ref_idx[ref_fg])
        torch.testing.assert_close(ours.scores, ref_scores, atol=1e-6, rtol=1e-6)
        torch.testing.assert_close(ours.boxes[ref_fg], ref_boxes[ref_fg])


# --------------------------------------------------------------------------- v5, by hand
def one_anchor_loss(nc: int = 1, anchor=(2.0, 2.0)) -> AnchorLoss:
    """A single level with one anchor (grid units): gains box 0.15, obj 3.0, cls 1.5·nc/80."""
    return AnchorLoss(nc, torch.tensor([[anchor]]))


def cells(level) -> set[tuple[int, int]]:
    return set(zip(level.gi.tolist(), level.gj.tolist()))


@pytest.mark.parametrize(("ratio", "matches"), [(3.9, True), (4.1, False)])
def test_v5_anchor_ratio_rule(ratio: float, matches: bool):
    loss_fn = one_anchor_loss(anchor=(1.0, 1.0))
    raw = [torch.zeros(1, 1, 10, 10, 6)]
    for w, h in ((ratio, 1.0), (1.0, 1 / ratio)):  # r and 1/r both count
        t = torch.tensor([[0.0, 0.0, 0.55, 0.55, w / 10, h / 10]])
        assert (loss_fn.build_targets(raw, t)[0].image.numel() > 0) == matches


def test_v5_neighbour_cells_and_targets():
    loss_fn = one_anchor_loss()
    raw = [torch.zeros(1, 1, 10, 10, 6)]
    t = torch.tensor([[0.0, 0.0, 0.33, 0.67, 0.2, 0.2]])  # centre (3.3, 6.7) cells
    level = loss_fn.build_targets(raw, t)[0]
    # Own cell, the left one (frac x = .3 < .5), the lower one (frac y = .7 > .5).
    assert cells(level) == {(3, 6), (2, 6), (3, 7)}
    boxes = {(i, j): b for i, j, b in zip(level.gi.tolist(), level.gj.tolist(), level.box)}
    torch.testing.assert_close(boxes[2, 6], torch.tensor([1.3, 0.7, 2.0, 2.0]))
    torch.testing.assert_close(boxes[3, 7], torch.tensor([0.3, -0.3, 2.0, 2.0]))
    assert level.anchor_wh.tolist() == [[2.0, 2.0]] * 3
    near_edge = torch.tensor([[0.0, 0.0, 0.03, 0.97, 0.2, 0.2]])  # (0.3, 9.7): no cell off-grid
    assert cells(loss_fn.build_targets(raw, near_edge)[0]) == {(0, 9)}
    centred = torch.tensor([[0.0, 0.0, 0.45, 0.45, 0.2, 0.2]])  # frac exactly .5: own cell only
    assert cells(loss_fn.build_targets(raw, centred)[0]) == {(4, 4)}


def test_v5_objectness_target_is_iou_and_gains():
    """Zero xywh logits predict a 2×2 box at (0.5, 0.5) in each cell; obj logits are 2."""
    loss_fn = one_anchor_loss()
    raw = torch.zeros(1, 1, 10, 10, 6)
    raw[..., 4] = 2.0
    t = torch.tensor([[0.0, 0.0, 0.33, 0.67, 0.2, 0.2]])
    loss, items = loss_fn([raw.requires_grad_(True)], t)
    # Matched cells see the GT at (0.3, 0.7), (1.3, 0.7), (0.3, -0.3) relative to the cell.
    ciou = [
        shifted_ciou(2, 2, -0.2, 0.2),
        shifted_ciou(2, 2, 0.8, 0.2),
        shifted_ciou(2, 2, -0.2, -0.8),
    ]
    box = sum(1 - c for c in ciou) / 3
    # BCE(x, y) = softplus(x) − x·y, averaged over the 100 cells; the targets are the IoUs.
    obj = F.softplus(torch.tensor(2.0)).item() - 2 * sum(ciou) / 100
    expected = torch.tensor([0.05 * 3 * box, 1.0 * 3 * 4.0 * obj, 0.0])  # nl = 1, balance 4.0
    torch.testing.assert_close(items, expected, atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(loss, items.sum())
    loss.backward()


def test_v5_class_loss_only_with_several_classes():
    t = torch.tensor([[0.0, 1.0, 0.5, 0.5, 0.2, 0.2]])
    raw = [torch.zeros(1, 1, 10, 10, 7)]
    assert one_anchor_loss(nc=2)(raw, t)[1][2] == pytest.approx(1.5 * 2 / 80 * math.log(2))
    raw1 = [torch.zeros(1, 1, 10, 10, 6)]
    assert one_anchor_loss(nc=1)(raw1, t[:, :6] * torch.tensor([1, 0, 1, 1, 1, 1]))[1][2] == 0


def test_v5_gains_and_head_contract():
    head = AnchorDetect(80, in_channels=SMALL)
    head.stride = STRIDES
    loss_fn = head.build_loss({"imgsz": 1280})
    assert loss_fn.gains == pytest.approx((0.05, 4.0, 0.5))
    assert loss_fn.balance == (4.0, 1.0, 0.4) and loss_fn.loss_names == head.loss_names
    torch.testing.assert_close(loss_fn.anchors, head.anchors)  # grid units
    assert AnchorLoss(1, torch.ones(4, 3, 2)).gains == pytest.approx(
        (0.0375, 0.75, 0.5 / 80 * 0.75)
    )
    raw = random_raw(head, 2, 64, 96, 0)
    loss, items = loss_fn(raw, random_targets(2, 80, 0, empty_image=None))
    torch.testing.assert_close(loss, items.sum() * 2)
    loss.backward()
    loss, items = loss_fn(raw, torch.zeros(0, 6))
    assert items[0] == 0 and items[2] == 0 and items[1] > 0
    with pytest.raises(ValueError, match="strides"):
        AnchorDetect(1, in_channels=SMALL).build_loss()
