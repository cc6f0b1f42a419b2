"""Engine: training, validation, prediction, checkpoints, metrics and export.

Entry points load lazily (``import fruitnet`` imports this package, and must stay fast)::

    from fruitnet.engine import train, validate, load
    result = train("configs/experiments/default.yaml", ["epochs=5"])
    metrics = validate(result.best)
    detections = load(result.best).predict("image.jpg")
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
    "validate": "fruitnet.evaluation.validator",
    "Validator": "fruitnet.evaluation.validator",
    "fitness": "fruitnet.evaluation.validator",
    "load": "fruitnet.inference.predictor",
    "Predictor": "fruitnet.inference.predictor",
    "PredictError": "fruitnet.inference.predictor",
    "ModelEMA": "fruitnet.engine.ema",
    "build_optimizer": "fruitnet.engine.optim",
    "save_checkpoint": "fruitnet.models.checkpoint",
    "load_checkpoint": "fruitnet.models.checkpoint",
    "model_from_checkpoint": "fruitnet.models.checkpoint",
    "CheckpointError": "fruitnet.models.checkpoint",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'fruitnet.engine' has no attribute {name!r}")


__all__ = sorted(_LAZY)
