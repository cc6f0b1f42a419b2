"""SimOTA: hand-built assignments (dynamic k, centre prior, shared anchors) and parity with the
official YOLOX 0.3.0 ``get_assignments``."""

from __future__ import annotations

import importlib.util
import math
import warnings
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

from fruitnet.heads.simota import SimOTAAssigner
from fruitnet.ops.boxes import make_anchors

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def grid(h: int, w: int, strides=(8,)) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Cells ``[A, 2]``, anchor centres ``[A, 2]`` in pixels and strides ``[A]``."""
    feats = [torch.zeros(1, 1, h // s, w // s) for s in strides]
    cells, stride = make_anchors(feats, list(strides), 0.0)
    return cells, (cells + 0.5) * stride, stride.squeeze(1)


def anchor_at(centres: torch.Tensor, x: float, y: float) -> int:
    return int(((centres - torch.tensor([x, y])).abs().sum(1) < 1e-6).nonzero())


def assign(pred, centres, strides, gt, labels, cls=None, obj=None, nc=2):
    """One image through the batched API; equal class scores unless ``cls`` is given."""
    a = pred.shape[0]
    cls = torch.zeros(a, nc) if cls is None else cls
    obj = torch.zeros(a) if obj is None else obj
    out = SimOTAAssigner()(
        pred[None], cls[None], obj[None], centres, strides, gt[None],
        torch.as_tensor(labels)[None], torch.ones(1, len(gt), dtype=torch.bool),
    )  # fmt: skip
    return out.fg_mask[0], out.gt_index[0], out.ious[0]


def concentric(gt: torch.Tensor, iou: float) -> torch.Tensor:
    """A box with the GT's centre whose IoU with the GT is ``iou`` (it lies inside the GT)."""
    return torch.cat((gt[:2], gt[2:] * math.sqrt(iou)))


def test_dynamic_k_is_the_floor_of_the_top10_iou_sum_over_candidates():
    cells, centres, strides = grid(64, 64)
    gt = torch.tensor([32.0, 32.0, 40.0, 40.0])  # 16 anchor centres (20..44)² inside box + centre
    inside = [i for i, (x, y) in enumerate(centres.tolist()) if 12 < x < 52 and 12 < y < 52]
    assert len(inside) == 16
    far = torch.tensor([300.0, 300.0, 10.0, 10.0])  # IoU 0 with the GT
    pred = far.repeat(len(centres), 1)
    ious = [0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2, 0.1, 0.05, 0.02, 0.01, 0, 0, 0, 0]
    for anchor, iou in zip(inside, ious):
        if iou:
            pred[anchor] = concentric(gt, iou)
    # a perfect box on an anchor outside the box and the centre region: no candidate, so it is
    # neither positive nor part of the top-10 sum (with it the sum would be 5.55, k = 5)
    outside = anchor_at(centres, 4, 4)
    pred[outside] = gt
    fg, index, matched = assign(pred, centres, strides, gt[None], [1])
    # top-10 sum 0.9 + ... + 0.1 + 0.05 = 4.55 → k = 4: the four best-IoU candidates
    assert fg.nonzero().flatten().tolist() == sorted(inside[:4])
    assert not fg[outside]
    torch.testing.assert_close(matched[inside[:4]], torch.tensor(ious[:4]), atol=1e-5, rtol=0)
    assert (index[fg] == 0).all() and (matched[~fg] == 0).all()


def test_k_is_at_least_one_when_every_iou_is_zero():
    cells, centres, strides = grid(64, 64)
    gt = torch.tensor([[20.0, 20.0, 12.0, 12.0]])  # box 14..26: one anchor centre (20, 20)
    pred = torch.tensor([300.0, 300.0, 10.0, 10.0]).repeat(len(centres), 1)
    cls = torch.full((len(centres), 2), -4.0)
    best = anchor_at(centres, 28, 20)  # the best class score, but in the centre region only
    cls[best, 1] = 4.0
    fg, index, _ = assign(pred, centres, strides, gt, [1], cls=cls)
    # k = max(1, ⌊0⌋) = 1; the anchor inside both box and centre region beats the 1e5 penalty
    assert fg.sum() == 1 and bool(fg[anchor_at(centres, 20, 20)])


def test_centre_prior_outweighs_a_better_iou_outside_the_centre_region():
    cells, centres, strides = grid(96, 96)
    gt = torch.tensor([48.0, 48.0, 64.0, 64.0])  # box 16..80; centre region 28..68
    xs = centres.tolist()
    in_box = [i for i, (x, y) in enumerate(xs) if 16 < x < 80 and 16 < y < 80]
    both = [i for i in in_box if 28 < xs[i][0] < 68 and 28 < xs[i][1] < 68]
    box_only = [i for i in in_box if i not in both]
    assert (len(in_box), len(both)) == (64, 16)
    pred = torch.tensor([400.0, 400.0, 8.0, 8.0]).repeat(len(centres), 1)
    for i in box_only:
        pred[i] = concentric(gt, 0.95)
    both_ious = [0.30 + 0.01 * j for j in range(16)]
    for i, iou in zip(both, both_ious):
        pred[i] = concentric(gt, iou)
    fg, _, matched = assign(pred, centres, strides, gt[None], [0])
    # k = ⌊10 × 0.95⌋ = 9 (the best IoUs are box-only anchors) but those cost +1e5: the 9
    # positives are the in-both anchors with the highest IoUs
    assert sorted(fg.nonzero().flatten().tolist()) == sorted(both[-9:])
    torch.testing.assert_close(matched[both[-9:]], torch.tensor(both_ious[-9:]), atol=1e-5, rtol=0)


@pytest.mark.parametrize("winner", [0, 1])
def test_an_anchor_taken_by_two_gts_goes_to_the_lower_cost_one(winner: int):
    cells, centres, strides = grid(64, 64)
    gt = torch.tensor([[30.0, 30.0, 20.0, 20.0], [34.0, 34.0, 20.0, 20.0]])
    shared = anchor_at(centres, 28, 28)  # inside both boxes and both centre regions
    pred = torch.tensor([300.0, 300.0, 10.0, 10.0]).repeat(len(centres), 1)
    pred[shared] = torch.tensor([32.0, 32.0, 20.0, 20.0])  # the same IoU with both GTs
    cls = torch.zeros(len(centres), 2)
    cls[shared] = torch.tensor([4.0, -4.0]) if winner == 0 else torch.tensor([-4.0, 4.0])
    fg, index, matched = assign(pred, centres, strides, gt, [0, 1], cls=cls)
    # each GT: k = 1 (one IoU > 0, below 1) and its cheapest anchor is the shared one
    assert fg.nonzero().flatten().tolist() == [shared]
    assert int(index[shared]) == winner
    iou = 18.0**2 / (2 * 20.0**2 - 18.0**2)  # the 20×20 boxes overlap 18×18
    assert float(matched[shared]) == pytest.approx(iou, rel=1e-5)


def test_batch_padding_and_images_without_gt():
    cells, centres, strides = grid(64, 64)
    pred = torch.tensor([300.0, 300.0, 10.0, 10.0]).repeat(2, len(centres), 1)
    gt = torch.tensor([[[20.0, 20.0, 12.0, 12.0], [0.0, 0.0, 0.0, 0.0]], [[0.0] * 4, [0.0] * 4]])
    valid = torch.tensor([[True, False], [False, False]])
    out = SimOTAAssigner()(
        pred, torch.zeros(2, len(centres), 1), torch.zeros(2, len(centres)), centres, strides,
        gt, torch.zeros(2, 2, dtype=torch.long), valid,
    )  # fmt: skip
    assert out.fg_mask.shape == (2, len(centres))
    assert int(out.fg_mask[0].sum()) == 1 and not out.fg_mask[1].any()
    assert out.gt_index.max() == 0  # the padding row is never matched


def test_class_cost_equals_the_summed_bce_including_saturated_scores():
    gen = torch.Generator().manual_seed(0)
    cls = torch.randn(50, 5, generator=gen) * 4
    cls[0] = 40.0  # q == 1 in float32: log(1 - q) clamps at -100, as BCE does
    cls[1] = -60.0
    obj = torch.randn(50, generator=gen) * 3
    labels = torch.tensor([0, 3, 4, 3])
    q = (cls.sigmoid() * obj.sigmoid().unsqueeze(1)).sqrt()
    onehot = F.one_hot(labels, 5).float()
    want = F.binary_cross_entropy(
        q.unsqueeze(0).expand(4, -1, -1), onehot.unsqueeze(1).expand(-1, 50, -1), reduction="none"
    ).sum(-1)
    got = SimOTAAssigner.class_cost(cls, obj, labels)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-4)


def test_arguments_are_checked():
    with pytest.raises(ValueError, match="center_radius"):
        SimOTAAssigner(center_radius=0)


_spec = importlib.util.spec_from_file_location(
    "yolox_reference", Path(__file__).parents[1] / "models" / "yolox_reference.py"
)
ref = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ref)


def test_matches_the_official_assignment_on_random_scenes():
    """20 images, 1-11 GTs, predictions scattered around every anchor: the same positives,
    matched GTs and IoUs as YOLOX 0.3.0's get_assignments."""
    nc, h, w = 4, 160, 224
    head = ref.load().yolo_head.YOLOXHead(nc)
    cells, centres, strides = grid(h, w, (8, 16, 32))
    a = len(cells)
    positives, shared = 0, 0
    for seed in range(20):
        gen = torch.Generator().manual_seed(seed)
        m = int(torch.randint(1, 12, (1,), generator=gen))
        gt = torch.cat((torch.rand(m, 2, generator=gen) * torch.tensor([w, h]),
                        torch.rand(m, 2, generator=gen) * 100 + 8), 1)  # fmt: skip
        labels = torch.randint(nc, (m,), generator=gen).float()
        pred = torch.cat((centres + torch.randn(a, 2, generator=gen) * 4,
                          torch.rand(a, 2, generator=gen) * 90 + 8), 1)  # fmt: skip
        cls = torch.randn(1, a, nc, generator=gen) * 2
        obj = torch.randn(1, a, 1, generator=gen) * 2
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torch.cuda.amp.autocast deprecation inside YOLOX
            _, fg, ious, gt_index, n_fg = head.get_assignments(
                0, m, a, gt, labels, pred, strides.view(1, -1), cells[:, 0][None],
                cells[:, 1][None], cls, pred[None], obj, None, None,
            )  # fmt: skip
        out = SimOTAAssigner()(
            pred[None], cls, obj[..., 0], centres, strides, gt[None], labels[None].long(),
            torch.ones(1, m, dtype=torch.bool),
        )  # fmt: skip
        assert torch.equal(out.fg_mask[0], fg)
        assert torch.equal(out.gt_index[0][fg], gt_index)
        torch.testing.assert_close(out.ious[0][fg], ious)
        positives += n_fg
        # anchors several GTs wanted: re-run the in-box/centre test for a lower bound
        in_box, in_centre = SimOTAAssigner().candidates(centres, strides, gt)
        shared += int(((in_box & in_centre).sum(0) > 1)[fg].sum())
    assert positives > 20 * 2 and shared > 0  # dynamic k > 1 and contested anchors occurred
