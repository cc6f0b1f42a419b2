"""Optimizer, parameter groups, warm-up and learning-rate schedule (Ultralytics/YOLOv5 defaults).

Three parameter groups as Ultralytics/YOLOv5: ``weight`` (conv/linear weights, with weight decay),
``norm`` (normalisation-layer weights, no decay) and ``bias`` (every bias, no decay).

Nominal batch size: Ultralytics accumulates gradients until ``nbs = 64`` images and scales weight
decay by ``batch · accumulate / nbs``. fruitnet offers both: with ``accumulate=False`` (the
default) the optimizer steps every batch and weight decay is scaled by ``batch / nbs`` — the same
decay per image seen, and, for SGD, the same update per image to first order (the loss is summed
over the batch), with ``nbs / batch`` times more optimizer steps, which is what a short CPU
schedule needs; with ``accumulate=True`` gradients are accumulated over ``round(nbs / batch)``
batches and decay is scaled by ``batch · accumulate / nbs`` exactly as Ultralytics does.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import torch
import torch.nn as nn

NORM_TYPES = tuple(
    v
    for k, v in vars(nn).items()
    if isinstance(v, type) and "Norm" in k and issubclass(v, nn.Module)
)


def param_groups(model: nn.Module) -> dict[str, list[nn.Parameter]]:
    """Split trainable parameters into ``weight`` (decayed), ``norm`` and ``bias`` (not decayed)."""
    groups: dict[str, list[nn.Parameter]] = {"weight": [], "norm": [], "bias": []}
    for module in model.modules():
        for name, param in module.named_parameters(recurse=False):
            if not param.requires_grad:
                continue
            if name == "bias":
                groups["bias"].append(param)
            elif isinstance(module, NORM_TYPES):
                groups["norm"].append(param)
            else:
                groups["weight"].append(param)
    return groups


def accumulation(batch: int, nbs: int, accumulate: bool) -> tuple[int, float]:
    """Optimizer steps' accumulation and the weight-decay scale for a batch size.

    Returns:
        ``(accumulate_steps, decay_scale)``; see the module docstring.
    """
    steps = max(round(nbs / batch), 1) if accumulate else 1
    return steps, batch * steps / nbs


def build_optimizer(
    model: nn.Module,
    name: str = "SGD",
    lr: float = 0.01,
    momentum: float = 0.937,
    weight_decay: float = 5e-4,
) -> torch.optim.Optimizer:
    """SGD (nesterov) / AdamW / Adam over the three parameter groups.

    ``momentum`` is SGD's momentum or Adam's ``beta1``. ``weight_decay`` applies to the
    ``weight`` group only (already scaled for the batch size by the caller). Each group keeps its
    name in ``group["name"]`` and its base rate in ``group["initial_lr"]``.
    """
    groups = param_groups(model)
    if name == "SGD":
        opt = torch.optim.SGD(groups["bias"], lr=lr, momentum=momentum, nesterov=True)
    elif name in ("AdamW", "Adam"):
        cls = torch.optim.AdamW if name == "AdamW" else torch.optim.Adam
        opt = cls(groups["bias"], lr=lr, betas=(momentum, 0.999), weight_decay=0.0)
    else:
        raise ValueError(f"unknown optimizer {name!r}; expected SGD, AdamW or Adam")
    opt.param_groups[0]["name"] = "bias"
    opt.add_param_group(
        {"params": groups["weight"], "weight_decay": weight_decay, "name": "weight"}
    )
    opt.add_param_group({"params": groups["norm"], "weight_decay": 0.0, "name": "norm"})
    for g in opt.param_groups:
        g["initial_lr"] = lr
    return opt


def lr_lambda(schedule: str, lrf: float, epochs: int) -> Callable[[int], float]:
    """Epoch → learning-rate factor: linear ``1 → lrf`` or cosine (one-cycle) ``1 → lrf``."""
    if schedule == "cosine":
        return lambda e: ((1 - math.cos(e * math.pi / epochs)) / 2) * (lrf - 1) + 1
    if schedule == "linear":
        return lambda e: max(1 - e / epochs, 0) * (1.0 - lrf) + lrf
    raise ValueError(f"unknown schedule {schedule!r}; expected linear or cosine")


def warmup_iterations(
    warmup_epochs: float, min_iters: int, batches_per_epoch: int, epochs: int
) -> int:
    """Warm-up length: ``max(warmup_epochs · nb, min_iters)``, leaving the last epoch unwarmed."""
    n = max(round(warmup_epochs * batches_per_epoch), int(min_iters)) if warmup_epochs > 0 else 0
    return min(n, max(epochs - 1, 0) * batches_per_epoch)


class Schedule:
    """Per-iteration learning rate and momentum: warm-up ramp, then the epoch schedule.

    During the first ``nw`` iterations the bias rate falls ``warmup_bias_lr → lr·lf(epoch)``,
    other rates rise ``0 → lr·lf(epoch)`` and SGD momentum (Adam beta1) rises
    ``warmup_momentum → momentum``; accumulation (if any) ramps ``1 → accumulate``.
    Afterwards the rate is ``lr·lf(epoch)``. It is a pure function of (iteration, epoch), so a
    resumed run reproduces it without any scheduler state.

    Args:
        hyp: The ``train`` section (``lr0``, ``lrf``, ``momentum``, ``schedule``, ``epochs``,
            ``warmup_*``).
        batches_per_epoch: Loader length.
        accumulate: Nominal accumulation steps.
    """

    def __init__(self, hyp: Mapping[str, Any], batches_per_epoch: int, accumulate: int = 1):
        self.hyp = hyp
        self.lf = lr_lambda(hyp["schedule"], float(hyp["lrf"]), int(hyp["epochs"]))
        self.nw = warmup_iterations(
            float(hyp["warmup_epochs"]),
            int(hyp["warmup_min_iters"]),
            batches_per_epoch,
            int(hyp["epochs"]),
        )
        self.accumulate = accumulate

    def accumulate_at(self, ni: int) -> int:
        """Accumulation steps at global iteration ``ni``."""
        if self.nw and ni <= self.nw:
            return max(1, int(np.interp(ni, [0, self.nw], [1, self.accumulate]).round()))
        return self.accumulate

    def apply(self, optimizer: torch.optim.Optimizer, ni: int, epoch: int) -> None:
        """Set every group's ``lr`` (and momentum / beta1) for iteration ``ni`` of ``epoch``."""
        factor = self.lf(epoch)
        warm = bool(self.nw) and ni <= self.nw
        mom = float(self.hyp["momentum"])
        if warm:
            mom = float(np.interp(ni, [0, self.nw], [float(self.hyp["warmup_momentum"]), mom]))
        for g in optimizer.param_groups:
            target = g["initial_lr"] * factor
            if warm:
                start = float(self.hyp["warmup_bias_lr"]) if g.get("name") == "bias" else 0.0
                g["lr"] = float(np.interp(ni, [0, self.nw], [start, target]))
            else:
                g["lr"] = target
            if "momentum" in g:
                g["momentum"] = mom
            elif "betas" in g:
                g["betas"] = (mom, g["betas"][1])
