"""Evaluation: the validator, detection metrics, the COCO-exact evaluator and their reports.

Example:
    >>> from fruitnet.evaluation import validate
    >>> metrics = validate("runs/train/exp/weights/best.pt")  # doctest: +SKIP
    >>> metrics["map50"], metrics["map50_95"]  # doctest: +SKIP
"""

from fruitnet.evaluation.coco_eval import STAT_NAMES, evaluate_coco
from fruitnet.evaluation.metrics import DetectionMetrics
from fruitnet.evaluation.validator import Validator, fitness, validate

__all__ = ["STAT_NAMES", "DetectionMetrics", "Validator", "evaluate_coco", "fitness", "validate"]
