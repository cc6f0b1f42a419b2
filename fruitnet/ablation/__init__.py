"""Ablation sweeps: model variants from declarative YAML patches, trained and measured alike.

The entry points are loaded on first use, so ``fruitnet.ablation.backends`` and
``fruitnet.ablation.stats`` can be imported (by a Ray or pool worker, say) without torch.

Example:
    >>> from fruitnet.ablation import run_ablation
    >>> results = run_ablation("faster_se.yaml", train=False)  # doctest: +SKIP
"""

from __future__ import annotations

from typing import Any

__all__ = ["load_ablation", "run_ablation"]


def __getattr__(name: str) -> Any:
    if name == "run_ablation":
        from fruitnet.ablation.runner import run_ablation

        return run_ablation
    if name == "load_ablation":
        from fruitnet.ablation.spec import load_ablation

        return load_ablation
    raise AttributeError(f"module 'fruitnet.ablation' has no attribute {name!r}")
