"""Model complexity: parameter count and GFLOPs.

GFLOPs convention (stated wherever a number is printed): the FLOPs of convolutions and matrix
products counted by ``torch.utils.flop_counter.FlopCounterMode`` (2 FLOPs per multiply-accumulate)
plus 4 FLOPs per BatchNorm output element, over one forward of ``1×3×imgsz×imgsz`` in eval mode
(unfused). That is thop's accounting (Ultralytics ``get_flops``, the papers' tables: BatchNorm as
2 MACs per element); the remaining difference (up-sampling, pooling, softmax) is below 1 %.
``gflops_conv`` reports the flop_counter part alone (about 1.5 % lower).
"""

from __future__ import annotations

import copy
import tempfile
from pathlib import Path

import torch
import torch.nn as nn
from torch.nn.modules.batchnorm import _BatchNorm
from torch.utils.flop_counter import FlopCounterMode

FLOPS_CONVENTION = "conv+matmul (torch.utils.flop_counter) + 4 per BatchNorm element (thop)"


def count_parameters(model: nn.Module, trainable_only: bool = False) -> int:
    """Number of parameters (optionally only those with ``requires_grad``)."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad or not trainable_only)


def count_gflops(
    model: nn.Module, imgsz: int | tuple[int, int] = 640, channels: int = 3
) -> tuple[float, float]:
    """``(gflops, gflops_conv)`` of one forward at ``imgsz`` (module docstring: convention)."""
    h, w = (imgsz, imgsz) if isinstance(imgsz, int) else imgsz
    probe = copy.deepcopy(model).eval()
    device = next(probe.parameters()).device
    norm_elements = [0]

    def add_norm(_m: nn.Module, _inputs: tuple, output: torch.Tensor) -> None:
        norm_elements[0] += output.numel()

    for module in probe.modules():
        if isinstance(module, _BatchNorm):
            module.register_forward_hook(add_norm)
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        probe(torch.zeros(1, channels, h, w, device=device))
    conv = counter.get_total_flops() / 1e9
    return conv + 4 * norm_elements[0] / 1e9, conv


def profile(model: nn.Module, imgsz: int | tuple[int, int] = 640) -> dict[str, float | int | str]:
    """Parameters and GFLOPs of a model.

    Returns:
        ``{"params", "gradients", "gflops", "gflops_conv", "imgsz", "flops_convention"}``.
    """
    gflops, gflops_conv = count_gflops(model, imgsz)
    return {
        "params": count_parameters(model),
        "gradients": count_parameters(model, trainable_only=True),
        "gflops": gflops,
        "gflops_conv": gflops_conv,
        "imgsz": imgsz,
        "flops_convention": FLOPS_CONVENTION,
    }


def weight_size_mb(model: torch.nn.Module) -> float:
    """Size in MB (10^6 bytes) of the model's fp16 state dict saved with ``torch.save``."""
    state = {k: v.half() if v.is_floating_point() else v for k, v in model.state_dict().items()}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "weights.pt"
        torch.save(state, path)
        return path.stat().st_size / 1e6
