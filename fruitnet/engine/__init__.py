"""Engine: training only — experiment configs, the trainer, optimiser, EMA, DDP and run state.

Entry points load lazily::

    from fruitnet.engine import train
    result = train("default.yaml", ["epochs=5"])
    result.best, result.metrics["map50"]

Validation lives in :mod:`fruitnet.evaluation`, prediction in :mod:`fruitnet.inference`,
checkpoints in :mod:`fruitnet.models.checkpoint`.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

_LAZY = {
    "train": "fruitnet.engine.trainer",
    "Trainer": "fruitnet.engine.trainer",
    "TrainResult": "fruitnet.engine.trainer",
    "TrainingError": "fruitnet.engine.trainer",
    "load_experiment": "fruitnet.engine.experiment",
    "ModelEMA": "fruitnet.engine.ema",
    "build_optimizer": "fruitnet.engine.optim",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'fruitnet.engine' has no attribute {name!r}")


__all__ = sorted(_LAZY)
