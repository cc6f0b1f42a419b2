"""v10Detect: dual branches, NMS-free top-k rows and the dual-assignment loss, by hand and
against Ultralytics 8.4.190 (``v10Detect`` with ``end2end`` on, ``E2EDetectLoss``)."""

from __future__ import annotations

import math

import pytest
import torch

from fruitnet import registry
from fruitnet.heads import Head, V10Detect
from fruitnet.heads.v10_loss import DualAssignmentLoss

SMALL = (16, 32, 64)
STRIDES = (8, 16, 32)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def make_head(nc: int, max_det: int = 300) -> V10Detect:
    head = V10Detect(nc, max_det, in_channels=SMALL)
    head.set_strides(STRIDES)
    head.bias_init()
    return head


def features(b: int, h: int, w: int, seed: int) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(b, c, h // s, w // s, generator=g) for c, s in zip(SMALL, STRIDES)]


def random_targets(b: int, nc: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    rows = []
    for i in range(b):
        for _ in range(int(torch.randint(0, 4, (1,), generator=g))):
            cx, cy = (torch.rand(2, generator=g) * 0.8 + 0.1).tolist()
            w, h = (torch.rand(2, generator=g) * 0.3 + 0.05).tolist()
            rows.append([i, int(torch.randint(0, nc, (1,), generator=g)), cx, cy, w, h])
    return torch.tensor(rows, dtype=torch.float32).reshape(-1, 6)


@pytest.fixture
def ultra_head(monkeypatch):
    head_mod = pytest.importorskip("ultralytics.nn.modules.head")

    def build(nc: int, max_det: int = 300):
        ref = head_mod.v10Detect(nc, ch=SMALL)
        ref.stride = torch.tensor(STRIDES, dtype=torch.float32)
        ref.bias_init()
        ref.end2end = True  # 8.4.190 builds v10Detect with end2end off; YOLOv10 infers one-to-one
        ref.max_det = max_det
        return ref

    return build


def test_registry_and_interface():
    spec = registry.get("v10Detect")
    assert spec.cls is V10Detect and registry.get("V10Detect") is spec and spec.role == "head"
    assert V10Detect.nms_free and not Head.nms_free
    assert Head.for_output_format(V10Detect.output_format) is V10Detect
    with pytest.raises(ValueError, match="max_det must be a positive integer, got 0"):
        V10Detect(2, 0, in_channels=SMALL)


@pytest.mark.parametrize("nc", [1, 80])
def test_structure_and_parameter_count_match_ultralytics(ultra_head, nc):
    ours, ref = make_head(nc), ultra_head(nc)
    assert [(k, tuple(v.shape)) for k, v in ours.state_dict().items()] == [
        (k, tuple(v.shape)) for k, v in ref.state_dict().items()
    ]
    assert sum(p.numel() for p in ours.parameters()) == sum(p.numel() for p in ref.parameters())
    # one-to-one = deep copies of the one-to-many branches, biases initialised alike
    for a, b in zip(ours.cv3, ours.one2one_cv3):
        assert torch.equal(a[-1].bias, b[-1].bias)
    assert ours.one2one_cv3[0][-1].bias[0].item() == pytest.approx(math.log(5 / nc / 80**2))


def test_outputs_match_ultralytics_with_copied_weights(ultra_head):
    nc = 3
    ours, ref = make_head(nc, max_det=40), ultra_head(nc, max_det=40)
    with torch.no_grad():  # spread the class logits: distinct scores, a well-defined ranking
        for seq in ref.one2one_cv3:
            seq[-1].weight.normal_(0, 0.5)
    ours.load_state_dict(ref.state_dict())
    x = features(2, 96, 128, seed=0)
    ours.train(), ref.train()
    with torch.no_grad():
        raw, want = ours(x), ref(x)
    assert [tuple(r.shape) for r in raw] == [(2, 2 * (64 + nc), 96 // s, 128 // s) for s in STRIDES]
    for branch, maps in zip(("one2many", "one2one"), ours.split_branches(raw)):
        boxes = torch.cat([m[:, :64].flatten(2) for m in maps], 2)
        scores = torch.cat([m[:, 64:].flatten(2) for m in maps], 2)
        assert torch.equal(boxes, want[branch]["boxes"])
        assert torch.equal(scores, want[branch]["scores"])
    ours.eval(), ref.eval()
    with torch.no_grad():
        rows, (ref_rows, _) = ours(x), ref(x)
    assert rows.shape == ref_rows.shape == (2, 40, 6)
    assert (rows - ref_rows).abs().max().item() < 1e-4
    ours.training = True  # the head alone: both branches, BatchNorm in eval
    with torch.no_grad():
        both = ours(x)
    assert torch.equal(ours.decode(both), rows)  # decode reads the train maps' one-to-one half


def test_select_is_topk_of_the_best_anchors_without_nms():
    head = make_head(2, max_det=3)
    boxes = torch.arange(16, dtype=torch.float32).view(1, 4, 4)
    scores = torch.tensor([[[0.9, 0.8], [0.1, 0.2], [0.7, 0.05], [0.3, 0.6]]])
    rows = head.select(boxes, scores)
    # best anchors 0 (0.9), 2 (0.7), 3 (0.6); best pairs among them: (0, c0), (0, c1), (2, c0).
    # Overlapping boxes of one anchor both stay: nothing is suppressed.
    torch.testing.assert_close(rows[0, :, 4], torch.tensor([0.9, 0.8, 0.7]))
    assert rows[0, :, 5].tolist() == [0.0, 1.0, 0.0]
    assert rows[0, :, :4].tolist() == [boxes[0, 0].tolist(), boxes[0, 0].tolist(),
                                       boxes[0, 2].tolist()]  # fmt: skip
    head.max_det = 10  # more rows than anchors: every pair, then zero rows
    rows = head.select(boxes, scores)
    assert rows.shape == (1, 10, 6)
    torch.testing.assert_close(rows[0, :8, 4], scores.flatten().sort(descending=True).values)
    assert not rows[0, 8:].any()


def test_split_decoded_gives_one_hot_scores():
    rows = torch.tensor([[[1.0, 2.0, 3.0, 4.0, 0.9, 2.0], [5.0, 6.0, 7.0, 8.0, 0.4, 0.0]]])
    boxes, scores = V10Detect.split_decoded(rows)
    assert boxes.tolist() == [[[1.0, 2.0, 3.0, 4.0], [5.0, 6.0, 7.0, 8.0]]]
    torch.testing.assert_close(scores, torch.tensor([[[0.0, 0.0, 0.9], [0.4, 0.0, 0.0]]]))


def test_one_to_one_branch_reads_detached_features():
    head = make_head(2).train()
    x = [t.requires_grad_() for t in features(1, 64, 64, seed=1)]
    one2many, one2one = head.split_branches(head(x))
    sum(m.square().sum() for m in one2one).backward(retain_graph=True)

    def zero(t: torch.Tensor) -> bool:
        return t.grad is None or not bool(t.grad.abs().sum() > 0)

    assert all(zero(t) for t in x)  # the one-to-one loss never reaches the backbone
    assert not any(zero(p) for p in head.one2one_cv3.parameters())
    assert all(zero(p) for p in head.cv3.parameters())
    sum(m.square().sum() for m in one2many).backward()
    assert all(t.grad is not None and t.grad.abs().sum() > 0 for t in x)


@pytest.fixture
def ultra_e2e_loss():
    """``build(nc, kind)``: Ultralytics' ``E2EDetectLoss`` (``"sum"``) or ``E2ELoss``
    (``"decay"``, with ``epochs`` in its settings) on a fresh v10Detect."""
    pytest.importorskip("ultralytics")
    from ultralytics.nn.modules.head import v10Detect
    from ultralytics.utils import IterableSimpleNamespace
    from ultralytics.utils.loss import E2EDetectLoss, E2ELoss

    def build(nc: int, kind: str = "sum", epochs: int = 20):
        ref_head = v10Detect(nc, ch=SMALL)
        ref_head.stride = torch.tensor(STRIDES, dtype=torch.float32)
        model = torch.nn.Module()
        model.model = torch.nn.ModuleList([ref_head])
        model.args = IterableSimpleNamespace(box=7.5, cls=0.5, dfl=1.5, epochs=epochs)
        return E2EDetectLoss(model) if kind == "sum" else E2ELoss(model)

    return build


def ultralytics_inputs(head: V10Detect, nc: int, seed: int):
    """Random train-mode maps, targets, and the same as Ultralytics' loss inputs."""
    g = torch.Generator().manual_seed(seed)
    no = 64 + nc
    raw = [torch.randn(4, 2 * no, 128 // s, 96 // s, generator=g).requires_grad_()
           for s in STRIDES]  # fmt: skip
    targets = random_targets(4, nc, seed)
    preds = {}
    for branch, maps in zip(("one2many", "one2one"), head.split_branches(raw)):
        preds[branch] = {
            "boxes": torch.cat([m[:, :64].reshape(4, 64, -1) for m in maps], 2),
            "scores": torch.cat([m[:, 64:].reshape(4, nc, -1) for m in maps], 2),
            "feats": maps,
        }
    batch = {"batch_idx": targets[:, 0], "cls": targets[:, 1:2], "bboxes": targets[:, 2:]}
    return raw, targets, preds, batch


@pytest.mark.parametrize(("nc", "seed"), [(1, 0), (3, 1), (3, 2)])
def test_dual_assignment_loss_matches_ultralytics(ultra_e2e_loss, nc, seed):
    head = make_head(nc)
    ours = head.build_loss()
    assert isinstance(ours, DualAssignmentLoss)
    assert ours.one2many.assigner.topk == 10 and ours.one2one.assigner.topk == 1
    ref = ultra_e2e_loss(nc)
    raw, targets, preds, batch = ultralytics_inputs(head, nc, seed)
    no = 64 + nc
    ref_loss, ref_items = ref(preds, batch)
    ref_grad = torch.autograd.grad(ref_loss.sum(), raw)
    loss, items = ours(raw, targets)
    grad = torch.autograd.grad(loss, raw)
    torch.testing.assert_close(loss, ref_loss.sum(), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(items, torch.stack(list(ref_items.values())), atol=1e-5, rtol=1e-5)
    for a, b in zip(grad, ref_grad):
        torch.testing.assert_close(a, b, atol=1e-6, rtol=1e-5)
    # the sum of two YOLOv8 losses, the second with one positive per object
    many, _ = ours.one2many([m.contiguous() for m in head.split_branches(raw)[0]], targets)
    one, _ = ours.one2one([m.contiguous() for m in head.split_branches(raw)[1]], targets)
    torch.testing.assert_close(loss, many + one)
    with pytest.raises(ValueError, match=f"expected {2 * no} channels per level"):
        ours([r[:, :no] for r in raw], targets)


@pytest.mark.parametrize(("nc", "seed", "epochs"), [(1, 0, 20), (3, 1, 5), (3, 2, 1)])
def test_decay_mode_matches_ultralytics_e2e_loss_every_epoch(ultra_e2e_loss, nc, seed, epochs):
    """``e2e: decay`` is Ultralytics 8.4's ``E2ELoss`` (what ``yolo train`` uses for v10): the
    weights after each epoch's ``update()``, the 7→1 one-to-one assignment, the loss, its
    gradient and the one-to-one items."""
    head = make_head(nc)
    ours = head.build_loss({"e2e": "decay"})
    assert ours.one2one.assigner.topk == 7 and ours.one2one.assigner.topk2 == 1
    ref = ultra_e2e_loss(nc, "decay", epochs)
    raw, targets, preds, batch = ultralytics_inputs(head, nc, seed)
    seen = []
    for epoch in range(epochs):
        ours.set_epoch(epoch, epochs)
        assert ours.weights == pytest.approx((ref.o2m, ref.o2o), abs=1e-12)
        seen.append(ours.weights[0])
        ref_loss, ref_items = ref(preds, batch)
        loss, items = ours(raw, targets)
        torch.testing.assert_close(loss, ref_loss.sum(), atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(
            items, torch.stack(list(ref_items.values())), atol=1e-5, rtol=1e-5
        )
        if epoch in (0, epochs - 1):
            grad = torch.autograd.grad(loss, raw)
            ref_grad = torch.autograd.grad(ref(preds, batch)[0].sum(), raw)
            for a, b in zip(grad, ref_grad):
                torch.testing.assert_close(a, b, atol=1e-6, rtol=1e-5)
        ref.update()
    assert seen[0] == pytest.approx(0.8) and seen[-1] == pytest.approx(0.8 if epochs == 1 else 0.1)


def test_topk2_cut_comes_after_the_claims_are_resolved():
    """Anchor 1 is the best for both GTs and goes to GT 1 (higher IoU). Top-1 leaves GT 0 with
    no positive; Ultralytics 8.4's one-to-one "top 7, then 1" keeps GT 0's next anchor."""
    from fruitnet.heads.assigner import TaskAlignedAssigner

    points = torch.tensor([[10.0, 10.0], [20.0, 10.0], [30.0, 10.0]])
    gt = torch.tensor([[[5.0, 5.0, 25.0, 15.0], [15.0, 5.0, 35.0, 15.0]]])
    pred = torch.tensor([[[-5.0, 5.0, 15.0, 15.0], [11.0, 5.0, 31.0, 15.0], [25.0, 5, 45, 15]]])
    args = (torch.full((1, 3, 1), 0.5), pred, points, torch.zeros(1, 2, 1), gt, torch.ones(1, 2, 1))
    top1 = TaskAlignedAssigner(topk=1, num_classes=1)(*args)
    assert top1.fg_mask.tolist() == [[False, True, False]] and int(top1.gt_index[0, 1]) == 1
    cut = TaskAlignedAssigner(topk=7, num_classes=1, topk2=1)(*args)
    assert cut.fg_mask.tolist() == [[True, True, False]]
    assert cut.gt_index[0, :2].tolist() == [0, 1]
    plain7 = TaskAlignedAssigner(topk=7, num_classes=1)(*args)
    assert plain7.fg_mask.tolist() == [[True, True, True]]  # without the cut GT 1 keeps anchor 2


def test_loss_settings_are_checked():
    head = make_head(2)
    with pytest.raises(ValueError, match="e2e must be one of sum, decay"):
        head.build_loss({"e2e": "ramp"})
    with pytest.raises(ValueError, match=r"must lie in \[0, 1\]"):
        head.build_loss({"e2e": "decay", "o2m": 1.5})
    summed = head.build_loss({"o2m": 0.3})  # decay-only keys do nothing in sum mode
    summed.set_epoch(5, 10)
    assert summed.weights == (1.0, 1.0) and summed.one2one.assigner.topk == 1
