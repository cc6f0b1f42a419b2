"""Every model YAML in configs/models builds at each of its scales, runs forward and one step."""

from __future__ import annotations

import pytest
import torch
import yaml

import fruitnet
from fruitnet.config import config_root

CASES = [
    (path.name, scale)
    for path in sorted((config_root() / "models").glob("*.yaml"))
    for scale in (yaml.safe_load(path.read_text()).get("scales") or {None: None})
]


@pytest.mark.parametrize(("config", "scale"), CASES, ids=[f"{c}-{s}" for c, s in CASES])
def test_config_builds_forwards_and_trains_one_step(config, scale):
    torch.manual_seed(0)
    model = fruitnet.build_model(config, scale=scale)
    assert model.stride.tolist() == [8.0, 16.0, 32.0]
    x = torch.rand(2, 3, 128, 96)
    model.eval()
    with torch.no_grad():
        decoded = model(x)
    outputs = decoded if isinstance(decoded, tuple) else (decoded,)  # mask heads: a tuple
    assert all(torch.isfinite(t).all() for t in outputs)
    model.train()
    criterion = model.head.build_loss()
    targets = torch.tensor([[0, 0, 0.5, 0.5, 0.3, 0.4], [1, model.nc - 1, 0.3, 0.6, 0.2, 0.2]])
    masks = {}
    if model.head.mask_count:  # one mask per target at 1/4 of the input (mask_ratio 4)
        gt = torch.zeros(2, 32, 24, dtype=torch.uint8)
        gt[0, 10:22, 8:16], gt[1, 16:22, 4:10] = 1, 1
        masks = {"masks": gt, "amodal_masks": gt if model.head.mask_count == 2 else None}
    loss, items = criterion(model(x), targets, **masks)
    optimizer = torch.optim.SGD(model.parameters(), lr=0.01)
    loss.backward()
    grads = [p.grad for p in model.parameters() if p.requires_grad]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    before = [p.detach().clone() for p in model.parameters()]
    optimizer.step()
    assert any(not torch.equal(b, p) for b, p in zip(before, model.parameters()))
    assert items.shape == (len(criterion.loss_names),) and torch.isfinite(items).all()
