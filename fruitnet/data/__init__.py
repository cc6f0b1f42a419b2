"""Data layer: dataset configs, label formats, validation, augmentation, loaders, synthetic data.

Example:
    >>> from fruitnet.data import ensure_default_dataset, load_data_config, build_dataset
    >>> cfg = load_data_config(ensure_default_dataset())  # doctest: +SKIP
    >>> ds = build_dataset(cfg, "train", imgsz=320)  # doctest: +SKIP
    >>> loader = build_dataloader(ds, batch_size=16, workers=2)  # doctest: +SKIP
"""

from fruitnet.data.augment import DEFAULT_AUGMENT
from fruitnet.data.config import DataConfig, DataConfigError, load_data_config
from fruitnet.data.dataset import YoloDataset, build_dataset
from fruitnet.data.formats import LabelRecord, read_coco_json, read_yolo_label
from fruitnet.data.letterbox import letterbox
from fruitnet.data.loader import build_dataloader, collate
from fruitnet.data.synthetic import ensure_default_dataset, generate_dataset, render_scene
from fruitnet.data.validate import ValidationReport

__all__ = [
    "DEFAULT_AUGMENT",
    "DataConfig",
    "DataConfigError",
    "LabelRecord",
    "ValidationReport",
    "YoloDataset",
    "build_dataloader",
    "build_dataset",
    "collate",
    "ensure_default_dataset",
    "generate_dataset",
    "letterbox",
    "load_data_config",
    "read_coco_json",
    "read_yolo_label",
    "render_scene",
]
