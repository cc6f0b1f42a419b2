"""Ablation sweeps: model variants from declarative YAML patches, trained and measured alike.

Example:
    >>> from fruitnet.ablation import run_ablation
    >>> results = run_ablation("faster_se.yaml", train=False)  # doctest: +SKIP
"""

from fruitnet.ablation.runner import load_ablation, run_ablation

__all__ = ["load_ablation", "run_ablation"]
