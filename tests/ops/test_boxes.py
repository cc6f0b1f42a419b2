"""Box ops: conversions, IoU/CIoU numerics, anchors and distance encoding."""

from __future__ import annotations

import math

import pytest
import torch

from fruitnet.ops import (
    bbox2dist,
    bbox_iou,
    box_iou,
    dist2bbox,
    make_anchors,
    xywh2xyxy,
    xyxy2xywh,
)


def random_xyxy(n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    xy = torch.rand(n, 2, generator=g) * 100
    wh = torch.rand(n, 2, generator=g) * 50 + 1
    return torch.cat((xy, xy + wh), 1)


def test_conversions_known_values_and_round_trip():
    xywh = torch.tensor([[10.0, 20.0, 4.0, 6.0]])
    assert xywh2xyxy(xywh).tolist() == [[8.0, 17.0, 12.0, 23.0]]
    assert xyxy2xywh(xywh2xyxy(xywh)).tolist() == xywh.tolist()
    boxes = random_xyxy(20).view(4, 5, 4)  # any leading dims
    torch.testing.assert_close(xywh2xyxy(xyxy2xywh(boxes)), boxes)


def test_iou_and_ciou_by_hand():
    a = torch.tensor([0.0, 0.0, 2.0, 2.0])
    b = torch.tensor([1.0, 1.0, 3.0, 3.0])
    # Intersection 1, union 7; centres 2**0.5 apart, enclosing box 3×3; same aspect → v = 0.
    assert bbox_iou(a, b).item() == pytest.approx(1 / 7, abs=1e-6)
    assert bbox_iou(a, b, ciou=True).item() == pytest.approx(1 / 7 - 2 / 18, abs=1e-6)
    assert bbox_iou(a, a, ciou=True).item() == pytest.approx(1.0, abs=1e-6)
    far = torch.tensor([10.0, 10.0, 11.0, 11.0])
    assert bbox_iou(a, far).item() == 0.0
    # xywh input gives the same numbers for the same boxes.
    assert bbox_iou(xyxy2xywh(a), xyxy2xywh(b), xywh=True, ciou=True).item() == pytest.approx(
        1 / 7 - 2 / 18, abs=1e-6
    )
    # Aspect term: 2×2 vs 4×2 boxes sharing the left edge.
    c = torch.tensor([0.0, 0.0, 4.0, 2.0])
    v = 4 / math.pi**2 * (math.atan(2) - math.atan(1)) ** 2
    iou = 0.5
    expected = iou - (1.0 / 20 + v * v / (1 - iou + v))
    assert bbox_iou(a, c, ciou=True).item() == pytest.approx(expected, abs=1e-6)


def test_iou_broadcasts():
    a, b = random_xyxy(3, 1), random_xyxy(5, 2)
    out = bbox_iou(a[:, None], b[None], ciou=True)
    assert out.shape == (3, 5)
    torch.testing.assert_close(out[2, 4], bbox_iou(a[2], b[4], ciou=True))
    # Plain IoU agrees with torchvision's pairwise box_iou up to the eps guard.
    torch.testing.assert_close(bbox_iou(a[:, None], b[None]), box_iou(a, b), atol=1e-5, rtol=1e-5)


def test_ciou_alpha_has_no_gradient_and_matches_torchvision_closely():
    from torchvision.ops import complete_box_iou_loss

    a, b = random_xyxy(64, 3), random_xyxy(64, 4)
    # torchvision puts eps elsewhere: close, not bit-identical (why the losses use bbox_iou).
    torch.testing.assert_close(
        1 - bbox_iou(a, b, ciou=True), complete_box_iou_loss(a, b), atol=1e-5, rtol=1e-5
    )
    a.requires_grad_(True)
    bbox_iou(a, b, ciou=True).sum().backward()
    assert torch.isfinite(a.grad).all()


@pytest.mark.parametrize("xywh", [False, True])
@pytest.mark.parametrize("ciou", [False, True])
def test_bbox_iou_matches_ultralytics(xywh: bool, ciou: bool):
    metrics = pytest.importorskip("ultralytics.utils.metrics")
    a, b = random_xyxy(200, 5), random_xyxy(200, 6)
    a1, a2 = a.clone().requires_grad_(True), a.clone().requires_grad_(True)
    ours = bbox_iou(a1, b, xywh=xywh, ciou=ciou)
    ref = metrics.bbox_iou(a2, b, xywh=xywh, CIoU=ciou).squeeze(-1)
    assert torch.equal(ours, ref)
    ours.sum().backward()
    ref.sum().backward()
    torch.testing.assert_close(a1.grad, a2.grad, atol=1e-7, rtol=1e-6)


def test_make_anchors_layout():
    feats = [torch.zeros(2, 8, 4, 6), torch.zeros(2, 8, 2, 3)]
    points, strides = make_anchors(feats, [8, 16])
    assert points.shape == (24 + 6, 2) and strides.shape == (30, 1)
    assert points[0].tolist() == [0.5, 0.5]
    assert points[1].tolist() == [1.5, 0.5]  # row-major: x varies fastest
    assert points[6].tolist() == [0.5, 1.5]
    assert points[24].tolist() == [0.5, 0.5]  # second level restarts
    assert strides[:24].unique().tolist() == [8.0] and strides[24:].unique().tolist() == [16.0]
    points0, _ = make_anchors(feats, torch.tensor([8.0, 16.0]), offset=0.0)
    assert points0[1].tolist() == [1.0, 0.0]


def test_make_anchors_matches_ultralytics():
    tal = pytest.importorskip("ultralytics.utils.tal")
    feats = [torch.zeros(1, 3, 80 // s, 64 // s) for s in (1, 2, 4)]
    ours = make_anchors(feats, torch.tensor([8.0, 16.0, 32.0]))
    ref = tal.make_anchors(feats, torch.tensor([8.0, 16.0, 32.0]))
    assert all(torch.equal(o, r) for o, r in zip(ours, ref))


def test_dist_box_round_trip_and_clamp():
    points = torch.tensor([[5.5, 3.5]])
    dist = torch.tensor([[1.0, 2.0, 3.0, 4.0]])
    xyxy = dist2bbox(dist, points, xywh=False)
    assert xyxy.tolist() == [[4.5, 1.5, 8.5, 7.5]]
    assert dist2bbox(dist, points, xywh=True).tolist() == [[6.5, 4.5, 4.0, 6.0]]
    torch.testing.assert_close(bbox2dist(points, xyxy), dist)
    # Channel-first layout used by the head's decode.
    torch.testing.assert_close(
        dist2bbox(dist.T[None], points.T[None], xywh=False, dim=1)[0].T, xyxy
    )
    big = torch.tensor([[-10.0, 1.5, 30.0, 7.5]])
    assert bbox2dist(points, big, 14.99)[0].tolist() == pytest.approx([14.99, 2.0, 14.99, 4.0])


def test_box_iou_pairwise():
    a = torch.tensor([[0.0, 0, 10, 10]], dtype=torch.float64)
    b = torch.tensor([[5.0, 0, 15, 10], [20, 20, 30, 30], [0, 0, 10, 10]], dtype=torch.float64)
    torch.testing.assert_close(box_iou(a, b), torch.tensor([[50 / 150, 0.0, 1.0]]).double())
