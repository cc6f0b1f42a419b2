"""Models: YAML → modules (builder), the layer graph (DetectionModel), complexity, checkpoints.

Example:
    >>> from fruitnet.models import build_model, profile
    >>> model = build_model("yolov8n.yaml", nc=1)
    >>> profile(model, imgsz=640)["params"]
    3011043
"""

from fruitnet.models.builder import ModelConfigError, build_model, load_model_yaml
from fruitnet.models.checkpoint import (
    CheckpointError,
    load_checkpoint,
    load_model,
    model_from_checkpoint,
    save_checkpoint,
)
from fruitnet.models.complexity import count_gflops, count_parameters, profile
from fruitnet.models.model import DetectionModel

__all__ = [
    "CheckpointError",
    "DetectionModel",
    "ModelConfigError",
    "build_model",
    "count_gflops",
    "count_parameters",
    "load_checkpoint",
    "load_model",
    "load_model_yaml",
    "model_from_checkpoint",
    "profile",
    "save_checkpoint",
]
