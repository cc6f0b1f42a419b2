"""The segmentation loss: Ultralytics parity in both mask layouts, edge batches, amodal term."""

from __future__ import annotations

import types

import pytest
import torch
import torch.nn.functional as F

import fruitnet.heads  # noqa: F401  (registers the heads)
from fruitnet.heads import Segment
from fruitnet.heads.segment_loss import SegmentationLoss, box_logits
from fruitnet.ops.boxes import amodal_region

pytestmark = pytest.mark.usefixtures("one_torch_thread")

SMALL = (16, 32, 64)
STRIDES = (8, 16, 32)
NC, NM = 3, 8


def make_head(amodal: bool = False, seed: int = 0) -> Segment:
    torch.manual_seed(seed)
    head = Segment(NC, NM, 16, amodal, in_channels=SMALL)
    head.set_strides(STRIDES)
    head.bias_init()
    return head.train()


def feats(batch: int, h: int, w: int, seed: int) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(batch, c, h // s, w // s, generator=g) for c, s in zip(SMALL, STRIDES)]


def make_batch(counts, h: int, w: int, ratio: int, seed: int):
    """Targets sorted by image, per-instance masks at (h, w) / ratio and their index maps."""
    g = torch.Generator().manual_seed(seed)
    rows = []
    for i, n in enumerate(counts):
        for _ in range(n):
            cx, cy = (torch.rand(2, generator=g) * 0.6 + 0.2).tolist()
            bw, bh = (torch.rand(2, generator=g) * 0.3 + 0.1).tolist()
            rows.append([i, int(torch.randint(0, NC, (1,), generator=g)), cx, cy, bw, bh])
    targets = torch.tensor(rows, dtype=torch.float32).reshape(-1, 6)
    mh, mw = h // ratio, w // ratio
    masks = (torch.rand(len(targets), mh, mw, generator=g) > 0.5).to(torch.uint8)
    index = torch.zeros(len(counts), mh, mw, dtype=torch.uint8)
    for i in range(len(counts)):
        for j, row in enumerate(torch.nonzero(targets[:, 0] == i).squeeze(1).tolist()):
            index[i][masks[row] > 0] = j + 1
    return targets, masks, index


@pytest.fixture
def ultralytics_seg_loss(monkeypatch):
    head_mod = pytest.importorskip("ultralytics.nn.modules.head")
    loss_mod = pytest.importorskip("ultralytics.utils.loss")

    def build(head: Segment, overlap: bool):
        monkeypatch.setattr(head_mod.Detect, "legacy", True)
        ref = head_mod.Segment(NC, NM, 16, ch=SMALL)
        for (name, p), (ref_name, q) in zip(head.state_dict().items(), ref.state_dict().items()):
            assert name == ref_name and p.shape == q.shape
            q.copy_(p)  # the same weights, copied by order
        ref.stride = torch.tensor(STRIDES, dtype=torch.float32)
        model = torch.nn.Module()
        model.model = torch.nn.ModuleList([ref])
        model.args = types.SimpleNamespace(box=7.5, cls=0.5, dfl=1.5, overlap_mask=overlap)
        return loss_mod.v8SegmentationLoss(model)

    return build


CASES = [
    ([3, 0, 2], 4, 0),  # image 1 without instances; masks at prototype size
    ([2, 4, 1], 2, 1),  # masks at twice the prototype size: prototypes are resized
    ([1, 1], 4, 2),
    ([2, 1], 1, 4),  # masks at the input size (mask_ratio 1): four times the prototypes
    ([0, 0, 0], 4, 3),  # no instances at all
]


@pytest.mark.parametrize("overlap", [False, True], ids=["per-instance", "overlap"])
@pytest.mark.parametrize(("counts", "ratio", "seed"), CASES)
def test_matches_ultralytics_v8_segmentation_loss(
    ultralytics_seg_loss, overlap, counts, ratio, seed
):
    head = make_head(seed=seed)
    b, h, w = len(counts), 96, 128
    raw, coeffs, protos = head(feats(b, h, w, seed))
    targets, masks, index = make_batch(counts, h, w, ratio, seed)
    gt = index if overlap else masks
    ref = ultralytics_seg_loss(head, overlap)
    no = 4 * head.reg_max + NC
    flat = torch.cat([r.view(b, no, -1) for r in raw], 2)
    preds = {"boxes": flat[:, :64], "scores": flat[:, 64:], "feats": raw,
             "mask_coefficient": coeffs, "proto": protos}  # fmt: skip
    batch = {"batch_idx": targets[:, 0], "cls": targets[:, 1:2], "bboxes": targets[:, 2:],
             "masks": gt}  # fmt: skip
    ref_loss, ref_items = ref(preds, batch)
    ref_grads = torch.autograd.grad(ref_loss.sum(), (coeffs, protos, *raw), allow_unused=True)
    ref_items = torch.stack(list(ref_items.values()))
    assert ref_items[4] == 0  # Ultralytics' semantic term (absent here)

    criterion = head.build_loss({"overlap_mask": overlap, "lr0": 0.01})
    assert isinstance(criterion, SegmentationLoss) and criterion.overlap is overlap
    loss, items = criterion((raw, coeffs, protos), targets, masks=gt)
    grads = torch.autograd.grad(loss, (coeffs, protos, *raw))
    assert criterion.loss_names == ("box", "seg", "cls", "dfl") and items.shape == (4,)
    torch.testing.assert_close(items, ref_items[:4], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(loss, ref_loss.sum(), atol=1e-5, rtol=1e-6)
    if targets.shape[0]:
        assert items[1] > 0
    else:
        assert items[0] == items[1] == items[3] == 0 and items[2] > 0
    for g, rg in zip(grads, ref_grads):
        torch.testing.assert_close(g, torch.zeros_like(g) if rg is None else rg, atol=1e-6,
                                   rtol=1e-5)  # fmt: skip


@pytest.mark.parametrize("size", [(96, 128), (12, 16), (30, 45)], ids=["up4", "down2", "odd"])
def test_box_logits_equal_resizing_the_whole_prototype_map(size):
    g = torch.Generator().manual_seed(5)
    protos = torch.randn(NM, 24, 32, generator=g, dtype=torch.float64)
    coeffs = torch.randn(3, NM, generator=g, dtype=torch.float64)
    full = F.interpolate(protos[None], size, mode="bilinear", align_corners=False)[0]
    h, w = size
    for c0, r0, c1, r1 in [(0, 0, w, h), (w - 3, 1, w, h // 2), (w // 3, h - 1, w // 3 + 1, h)]:
        want = (coeffs @ full[:, r0:r1, c0:c1].reshape(NM, -1)).reshape(3, r1 - r0, c1 - c0)
        got = box_logits(coeffs, protos, (c0, r0, c1, r1), size)
        torch.testing.assert_close(got, want, atol=1e-12, rtol=1e-12)


def test_masks_are_checked():
    head = make_head()
    out = head(feats(2, 64, 64, 0))
    targets, masks, index = make_batch([2, 1], 64, 64, 4, 0)
    criterion = head.build_loss()
    with pytest.raises(ValueError, match="masks are required"):
        criterion(out, targets)
    with pytest.raises(ValueError, match=r"must be \[3, H, W\] \(one mask per target row\)"):
        criterion(out, targets, masks=index)
    with pytest.raises(ValueError, match=r"must be \[2, H, W\] \(one index map per image\)"):
        head.build_loss({"overlap_mask": True})(out, targets, masks=masks)


def box_masks(targets: torch.Tensor, mh: int, mw: int) -> torch.Tensor:
    """Filled rectangles of the (pixel-aligned) target boxes at mask resolution."""
    out = torch.zeros(len(targets), mh, mw, dtype=torch.uint8)
    for k, (cx, cy, w, h) in enumerate(targets[:, 2:].tolist()):
        x1, y1 = round((cx - w / 2) * mw), round((cy - h / 2) * mh)
        out[k, y1 : round(y1 + h * mh), x1 : round(x1 + w * mw)] = 1
    return out


def test_amodal_term_reads_the_window_around_the_visible_box_and_nothing_else():
    """The amodal BCE is cropped to amodal_region(visible GT box) (2x the longer side, centred),
    the window the mask assembly crops to: amodal pixels beyond the visible box but inside the
    window change the term, pixels outside the window do not, and the detection/visible items
    never move."""
    head = make_head(amodal=True)
    out = head(feats(2, 64, 64, 0))
    # one 4x4-cell target per image on the 16x16 mask grid: windows are 8x8 cells
    targets = torch.tensor([[0, 1, 6 / 16, 6 / 16, 4 / 16, 4 / 16],
                            [1, 0, 10 / 16, 10 / 16, 4 / 16, 4 / 16]])  # fmt: skip
    masks = box_masks(targets, 16, 16)
    window = amodal_region(torch.tensor([[4.0, 4, 8, 8], [8, 8, 12, 12]]))
    assert window.tolist() == [[2, 2, 10, 10], [6, 6, 14, 14]]
    criterion = head.build_loss()
    assert criterion.loss_names == ("box", "seg", "cls", "dfl", "amodal")
    _, base = criterion(out, targets, masks=masks, amodal_masks=masks.clone())
    assert base.shape == (5,) and base[1] > 0 and base[4] > 0
    beyond_box = masks.clone()
    beyond_box[0, 2:4, 2:10] = 1  # inside image 0's window, outside its visible box
    _, inside = criterion(out, targets, masks=masks, amodal_masks=beyond_box)
    torch.testing.assert_close(inside[:4], base[:4])
    assert abs(float(inside[4] - base[4])) > 1e-3
    outside = masks.clone()
    outside[0, 11:, :] = 1  # below image 0's window
    outside[0, :, 11:] = 1
    outside[1, :5, :] = 1  # above image 1's window
    _, far = criterion(out, targets, masks=masks, amodal_masks=outside)
    torch.testing.assert_close(far, base)
    _, none = criterion(out, targets, masks=masks)  # no amodal labels: a zero term
    assert none[4] == 0 and none[1] == base[1]


def test_amodal_term_gets_gradients_and_decreases_when_trained():
    head = make_head(amodal=True, seed=1)
    x = feats(2, 64, 64, 1)
    targets, masks, _ = make_batch([2, 2], 64, 64, 4, 1)
    amodal = box_masks(targets, 16, 16)  # whole boxes; the visible parts are random pixels of them
    masks = masks & amodal
    criterion = head.build_loss()
    for p in head.parameters():
        p.requires_grad_(False)
    trainable = list(head.cv5.parameters())
    for p in trainable:
        p.requires_grad_(True)
    optimizer = torch.optim.Adam(trainable, lr=1e-2)
    history = []
    for _ in range(10):
        loss, items = criterion(head(x), targets, masks=masks, amodal_masks=amodal)
        optimizer.zero_grad()
        loss.backward()
        assert all(p.grad is not None and bool(p.grad.abs().sum() > 0) for p in trainable)
        optimizer.step()
        history.append(items)
    assert float(history[-1][4]) < 0.8 * float(history[0][4])
    assert all(torch.equal(h[:4], history[0][:4]) for h in history)  # only the amodal branch
