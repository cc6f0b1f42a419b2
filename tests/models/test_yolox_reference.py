"""YOLOX parity with the official YOLOX 0.3.0 model code: parameters, weights, outputs, loss.

The oracle is the pip sdist's ``yolox/models`` (``yolox_reference.py``); every test here skips
with the download command when the sdist is absent.
"""

from __future__ import annotations

import importlib.util
import warnings
from pathlib import Path

import pytest
import torch
import torch.nn as nn

import fruitnet
from fruitnet.models.complexity import count_gflops

_spec = importlib.util.spec_from_file_location(
    "yolox_reference", Path(__file__).with_name("yolox_reference.py")
)
ref = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ref)

pytestmark = pytest.mark.usefixtures("one_torch_thread")

# Official YOLOX 0.3.0 counts (YOLOX(YOLOPAFPN(depth, width), YOLOXHead(nc, width))).
OFFICIAL_PARAMS = {
    ("nano", 80): 912_159,
    ("nano", 1): 896_754,
    ("tiny", 80): 5_055_855,
    ("tiny", 1): 5_032_866,
    ("s", 80): 8_968_255,
    ("s", 1): 8_937_682,
}


def n_params(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def pair(scale: str, nc: int, seed: int = 0) -> tuple[nn.Module, nn.Module]:
    """(official, fruitnet) with the official weights copied in; non-trivial BatchNorm."""
    torch.manual_seed(seed)
    official = ref.build_official(scale, nc)
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for m in official.modules():
            if isinstance(m, nn.BatchNorm2d):
                for t, lo, hi in ((m.running_mean, -0.2, 0.2), (m.running_var, 0.5, 1.5),
                                  (m.weight, 0.5, 1.5), (m.bias, -0.2, 0.2)):  # fmt: skip
                    t.copy_(torch.rand(t.shape, generator=gen) * (hi - lo) + lo)
    ours = fruitnet.build_model("yolox.yaml", nc=nc, scale=scale)
    ours.load_state_dict(ref.state_dict_for_fruitnet(official), strict=True)
    return official, ours


@pytest.mark.parametrize(("scale", "nc"), list(OFFICIAL_PARAMS), ids=str)
def test_official_parameter_counts(scale: str, nc: int):
    """The oracle itself; fruitnet's counts are the same numbers in tests/golden/."""
    assert n_params(ref.build_official(scale, nc)) == OFFICIAL_PARAMS[scale, nc]


@pytest.mark.parametrize("scale", ["nano", pytest.param("tiny", marks=pytest.mark.slow), "s"])
def test_weights_map_one_to_one_and_eval_outputs_equal(scale: str):
    official, ours = pair(scale, nc=3)
    assert n_params(ours) == n_params(official)
    mapped, mine = ref.state_dict_for_fruitnet(official), ours.state_dict()
    assert sorted(mapped) == sorted(mine)  # load_state_dict(strict=True) above: shapes too
    # nano's depth-wise separable convs land where YOLOX has them (DWConv dconv/pconv)
    assert any(".dconv." in k for k in mine) == (scale == "nano")
    official.eval(), ours.eval()
    diffs = []
    for shape in ((2, 3, 160, 224), (1, 3, 96, 64)):  # two sizes, two levels apart per side
        x = torch.rand(shape, generator=torch.Generator().manual_seed(shape[2]))
        with torch.no_grad():
            want, got = official(x), ours(x)
        a = sum((shape[2] // s) * (shape[3] // s) for s in (8, 16, 32))
        assert got.shape == want.shape == (shape[0], a, 5 + 3)
        diffs.append(float((got - want).abs().max()))
    assert max(diffs) <= 1e-4, diffs
    assert float(want[..., 2:4].min()) > 0 and float(want[..., 4:].max()) <= 1


def test_fused_outputs_equal_the_official_model():
    official, ours = pair("nano", nc=2, seed=1)
    official.eval()
    ours.fuse()
    x = torch.rand(1, 3, 128, 96)
    with torch.no_grad():
        torch.testing.assert_close(ours(x), official(x), atol=1e-4, rtol=1e-4)


def test_gflops_equal_the_official_model_under_one_counter():
    official = ref.build_official("nano", 80)
    ours = fruitnet.build_model("yolox.yaml", nc=80, scale="nano")
    want, got = count_gflops(official, 128), count_gflops(ours, 128)
    assert got == pytest.approx(want, rel=1e-6)


def _labels(nc: int, h: int, w: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Official ``[B, M, 5]`` pixel labels (cls, cx, cy, w, h; zero rows pad) and the same GTs
    as fruitnet targets ``[N, 6]`` normalised; image 1 has none."""
    gen = torch.Generator().manual_seed(seed)
    rows = []
    for image, n in ((0, 4), (2, 7)):
        wh = torch.rand(n, 2, generator=gen) * 60 + 12
        xy = torch.rand(n, 2, generator=gen) * (torch.tensor([w, h]) - wh) + wh / 2
        cls = torch.randint(nc, (n, 1), generator=gen).float()
        rows.append(torch.cat((torch.full((n, 1), float(image)), cls, xy, wh), 1))
    flat = torch.cat(rows)
    labels = torch.zeros(3, 7, 5)
    for image in range(3):
        mine = flat[flat[:, 0] == image, 1:]
        labels[image, : len(mine)] = mine
    targets = flat.clone()
    targets[:, 2:] /= torch.tensor([w, h, w, h])
    return labels, targets


def _raw_near_targets(labels, nc: int, h: int, w: int, seed: int) -> list[torch.Tensor]:
    """Raw head maps whose boxes overlap the GTs well (so SimOTA's dynamic k exceeds 1)."""
    gen = torch.Generator().manual_seed(seed)
    raw = []
    for s in (8, 16, 32):
        r = torch.randn(3, 5 + nc, h // s, w // s, generator=gen)
        r[:, :2] = torch.rand(3, 2, h // s, w // s, generator=gen)  # centres inside the cell
        # log(size / stride) of a random GT of the image, jittered
        sizes = labels[:, torch.randint(4, (1,), generator=gen).item(), 3:5].clamp(min=16)
        r[:, 2:4] = (sizes / s).log().view(3, 2, 1, 1) + 0.2 * r[:, 2:4]
        raw.append(r)
    return raw


@pytest.mark.parametrize("use_l1", [False, True])
def test_loss_equals_the_official_get_losses(use_l1: bool):
    """The four loss terms on predictions near the GTs (dynamic k > 1, shared anchors)."""
    nc, h, w = 3, 160, 224
    official = ref.build_official("nano", nc).head
    official.use_l1 = use_l1
    labels, targets = _labels(nc, h, w, seed=0)
    raw = _raw_near_targets(labels, nc, h, w, seed=1)

    # the official head's training inputs: decoded [B, A, 5 + nc] plus grids and raw offsets
    outputs, xs, ys, strides, origin = [], [], [], [], []
    for k, r in enumerate(raw):
        out, grid = official.get_output_and_grid(r.clone(), k, (8, 16, 32)[k], r.type())
        outputs.append(out)
        xs.append(grid[:, :, 0]), ys.append(grid[:, :, 1])
        strides.append(torch.full((1, grid.shape[1]), float((8, 16, 32)[k])))
        origin.append(r[:, :4].flatten(2).permute(0, 2, 1))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # torch.cuda.amp.autocast deprecation inside YOLOX
        want = official.get_losses(None, xs, ys, strides, labels, torch.cat(outputs, 1),
                                   origin, dtype=torch.float32)  # fmt: skip
    _, iou, obj, cls, l1, fg_per_gt = want

    model = fruitnet.build_model("yolox.yaml", nc=nc, scale="nano")
    criterion = model.head.build_loss({"use_l1": use_l1})
    loss, items = criterion(raw, targets)
    expected = torch.tensor([float(iou), float(obj), float(cls), float(l1)])
    torch.testing.assert_close(items, expected, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(loss, expected.sum() * 3, rtol=1e-5, atol=1e-5)
    assert fg_per_gt > 2  # several positives per GT: the dynamic k was exercised
    assert (float(l1) > 0) == use_l1
