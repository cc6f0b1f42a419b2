"""fruitnet: perception toolkit for fruit-harvesting robots.

Importing the package registers every module (backbones, attention, necks, heads), so names in
model YAMLs resolve through :mod:`fruitnet.registry`.

Example:
    >>> import fruitnet
    >>> model = fruitnet.build_model("yolov8n.yaml", nc=1)
    >>> fruitnet.profile(model, imgsz=640)["params"]
    3011043
"""

from __future__ import annotations

import os

# OpenMP's default spin-wait makes 2 compute threads collapse when other jobs share the cores
# (measured: 1 img/s vs 6.8 img/s training yolov8n); must be set before torch loads.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from importlib import import_module  # noqa: E402
from typing import Any

from fruitnet import attention, backbones, heads, necks, registry  # noqa: F401  (registration)
from fruitnet.builder import ModelConfigError, build_model
from fruitnet.config import ConfigError
from fruitnet.engine.complexity import profile
from fruitnet.engine.results import Detections
from fruitnet.model import DetectionModel
from fruitnet.registry import list_modules

__version__ = "0.1.0"

# Heavier entry points load on first use so that `import fruitnet` stays fast.
_LAZY = {
    "load": ("fruitnet.engine.predictor", "load"),
    "evaluate_coco": ("fruitnet.engine.coco_eval", "evaluate_coco"),
    "DetectionMetrics": ("fruitnet.engine.metrics", "DetectionMetrics"),
    "HarvestPipeline": ("fruitnet.harvest", "HarvestPipeline"),
    "OnnxDetector": ("fruitnet.deploy", "OnnxDetector"),
    "data": ("fruitnet.data", None),
    "deploy": ("fruitnet.deploy", None),
    "engine": ("fruitnet.engine", None),
    "harvest": ("fruitnet.harvest", None),
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        module, attr = _LAZY[name]
        loaded = import_module(module)
        return loaded if attr is None else getattr(loaded, attr)
    raise AttributeError(f"module 'fruitnet' has no attribute {name!r}")


__all__ = [
    "ConfigError",
    "DetectionMetrics",
    "DetectionModel",
    "Detections",
    "HarvestPipeline",
    "ModelConfigError",
    "OnnxDetector",
    "build_model",
    "evaluate_coco",
    "list_modules",
    "load",
    "profile",
    "registry",
]
