"""fruitnet: perception toolkit for fruit-harvesting robots.

``import fruitnet`` is cheap and changes nothing in the process: no environment variable, no torch
thread count, no matplotlib backend. Every name below loads on first use; building a model
(:func:`build_model`, or anything under :mod:`fruitnet.models`) registers every built-in module,
so names in model YAMLs resolve through :mod:`fruitnet.registry`. Settings that make CPU work
faster are applied by the ``fruitnet`` command, or explicitly by :func:`configure_cpu`.

Example:
    >>> import fruitnet
    >>> model = fruitnet.build_model("yolov8n.yaml", nc=1)
    >>> fruitnet.profile(model, imgsz=640)["params"]
    3011043
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

__version__ = "0.1.0"

#: Public name → (module, attribute); loaded on first access (PEP 562).
_API = {
    "build_model": ("fruitnet.models.builder", "build_model"),
    "list_modules": ("fruitnet.models.builder", "list_modules"),
    "profile": ("fruitnet.models.complexity", "profile"),
    "DetectionModel": ("fruitnet.models.model", "DetectionModel"),
    "ModelConfigError": ("fruitnet.models.builder", "ModelConfigError"),
    "ConfigError": ("fruitnet.config", "ConfigError"),
    "FruitnetError": ("fruitnet.errors", "FruitnetError"),
    "Detections": ("fruitnet.structures.detections", "Detections"),
    "Intrinsics": ("fruitnet.structures.camera", "Intrinsics"),
    "train": ("fruitnet.engine.trainer", "train"),
    "validate": ("fruitnet.evaluation.validator", "validate"),
    "evaluate_coco": ("fruitnet.evaluation.coco_eval", "evaluate_coco"),
    "DetectionMetrics": ("fruitnet.evaluation.metrics", "DetectionMetrics"),
    "load": ("fruitnet.inference.predictor", "load"),
    "OnnxDetector": ("fruitnet.inference.onnx_runtime", "OnnxDetector"),
    "OpenVinoDetector": ("fruitnet.inference.openvino_runtime", "OpenVinoDetector"),
    "HarvestPipeline": ("fruitnet.harvest.pipeline", "HarvestPipeline"),
    "configure_cpu": ("fruitnet.device", "configure_cpu"),
}
_SUBPACKAGES = (
    "ablation", "attention", "backbones", "benchmark", "cli", "config", "data", "device",
    "engine", "errors", "evaluation", "export", "harvest", "heads", "inference", "models",
    "necks", "ops", "plots", "precision", "registry", "structures",
)  # fmt: skip


def __getattr__(name: str) -> Any:
    if name in _API:
        module, attr = _API[name]
        value = getattr(import_module(module), attr)
        globals()[name] = value
        return value
    if name in _SUBPACKAGES:
        return import_module(f"fruitnet.{name}")
    raise AttributeError(f"module 'fruitnet' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_API, *_SUBPACKAGES])


__all__ = sorted(_API)
