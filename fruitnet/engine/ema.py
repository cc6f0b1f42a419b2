"""Exponential moving average of model weights (Ultralytics/YOLOv5 ``ModelEMA``).

The average is what validation measures and what checkpoints store as ``ema``. Its decay ramps
up as ``decay · (1 − exp(−updates / tau))`` so early, fast-changing weights are not frozen in.
"""

from __future__ import annotations

import copy
import math

import torch
import torch.nn as nn


def unwrap(model: nn.Module) -> nn.Module:
    """The module inside a ``DistributedDataParallel`` / ``DataParallel`` wrapper."""
    return model.module if hasattr(model, "module") else model


class ModelEMA:
    """Keep ``ema = d·ema + (1 − d)·model`` over every floating-point state entry.

    Args:
        model: The model being trained (possibly DDP-wrapped).
        decay: Final decay (0.9999).
        tau: Ramp length in updates (2000).
        updates: Updates already done (for resume).
    """

    def __init__(
        self, model: nn.Module, decay: float = 0.9999, tau: float = 2000, updates: int = 0
    ) -> None:
        self.ema = copy.deepcopy(unwrap(model)).eval()
        for p in self.ema.parameters():
            p.requires_grad_(False)
        self.decay, self.tau, self.updates = decay, tau, updates
        self._pairs: tuple[list[torch.Tensor], list[torch.Tensor]] | None = None
        self._source: int | None = None

    def _tensors(self, model: nn.Module) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """Matching float tensors of the average and the model (cached: they are updated in
        place by the optimizer, so the same storage serves every step)."""
        if self._pairs is None or self._source != id(model):
            current = model.state_dict()
            keys = [k for k, v in self.ema.state_dict().items() if v.dtype.is_floating_point]
            ema_state = self.ema.state_dict()
            self._pairs = ([ema_state[k] for k in keys], [current[k].detach() for k in keys])
            self._source = id(model)
        return self._pairs

    def current_decay(self) -> float:
        """The decay the next update will use."""
        return self.decay * (1 - math.exp(-(self.updates + 1) / self.tau))

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        """Blend the current weights (parameters and float buffers) into the average."""
        d = self.current_decay()
        self.updates += 1
        ema_tensors, model_tensors = self._tensors(unwrap(model))
        torch._foreach_lerp_(ema_tensors, model_tensors, 1.0 - d)  # d·ema + (1 − d)·model

    def state_dict(self) -> dict[str, torch.Tensor]:
        """The averaged weights."""
        return self.ema.state_dict()

    def load_state_dict(self, state: dict[str, torch.Tensor], updates: int) -> None:
        """Restore averaged weights and the update counter (resume)."""
        self.ema.load_state_dict(state)
        self.updates = int(updates)
        self._pairs = None
