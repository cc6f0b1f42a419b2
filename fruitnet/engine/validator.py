"""Validation: run a detector over a validation loader and measure it with DetectionMetrics.

Per batch: uint8 images → float ``/255`` → eval forward (decoded predictions) → NMS (conf 0.001,
IoU 0.7, max_det 300: the mAP settings of REFERENCE §5) → boxes mapped back to original image
pixels through each sample's ``ratio_pad`` → :class:`~fruitnet.engine.metrics.DetectionMetrics`,
fed with the ground truth in the same original pixels.

Example:
    >>> metrics = validate("runs/train/exp/weights/best.pt")  # doctest: +SKIP
    >>> metrics["map50"], metrics["map50_95"]  # doctest: +SKIP
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn as nn
from torchvision.ops import box_convert

from fruitnet.engine.postprocess import non_max_suppression, scale_boxes

VAL_CONF, VAL_IOU, VAL_MAX_DET = 0.001, 0.7, 300
PLOT_IMAGES = 16


def fitness(metrics: Mapping[str, float]) -> float:
    """Ultralytics' model fitness: ``0.1·mAP50 + 0.9·mAP50-95``."""
    return 0.1 * float(metrics.get("map50", 0.0)) + 0.9 * float(metrics.get("map50_95", 0.0))


def new_metrics(names: Mapping[int, str]):
    """A fresh :class:`DetectionMetrics` for these class names."""
    from fruitnet.engine.metrics import DetectionMetrics

    return DetectionMetrics(dict(names))


def preprocess(
    img: torch.Tensor, device: torch.device, channels_last: bool = False
) -> torch.Tensor:
    """uint8 ``[B, 3, H, W]`` → float ``[0, 1]`` on ``device`` (optionally channels-last)."""
    x = img.to(device, non_blocking=True).float().div_(255)
    return x.contiguous(memory_format=torch.channels_last) if channels_last else x


def gt_in_original_pixels(
    targets: torch.Tensor, index: int, input_hw: tuple[int, int], ori_shape, ratio_pad
) -> tuple[np.ndarray, np.ndarray]:
    """Ground truth of image ``index`` as original-pixel xyxy boxes and class ids."""
    rows = targets[targets[:, 0] == index]
    h, w = input_hw
    xyxy = box_convert(
        rows[:, 2:6] * torch.tensor([w, h, w, h], dtype=rows.dtype), "cxcywh", "xyxy"
    )
    boxes = scale_boxes(xyxy, tuple(ori_shape), ratio_pad=ratio_pad)
    return boxes.numpy().astype(np.float32), rows[:, 1].numpy().astype(np.int64)


class Validator:
    """Runs models over one validation loader.

    Args:
        dataloader: Yields :func:`fruitnet.data.collate` batches (no augmentation).
        names: Class id → name.
        device: Where the model runs.
        conf: NMS confidence floor.
        iou: NMS IoU threshold.
        max_det: Detections kept per image.
    """

    def __init__(
        self,
        dataloader,
        names: Mapping[int, str],
        device: str | torch.device = "cpu",
        conf: float = VAL_CONF,
        iou: float = VAL_IOU,
        max_det: int = VAL_MAX_DET,
    ) -> None:
        self.dataloader = dataloader
        self.names = dict(names)
        self.device = torch.device(device)
        self.conf, self.iou, self.max_det = conf, iou, max_det
        self.metrics = None
        self.plot_batch: dict[str, Any] | None = None

    @torch.inference_mode()
    def run(self, model: nn.Module, keep_plot_batch: bool = False) -> dict[str, Any]:
        """Validate ``model`` (switched to eval mode; its train mode is restored after).

        Returns:
            ``DetectionMetrics.compute()`` plus ``fitness``, ``n_images`` and ``speed_ms``
            (pre-process, inference, NMS per image).
        """
        was_training = model.training
        model.eval()
        fmt = model.head.output_format
        channels_last = next(model.parameters()).is_contiguous(memory_format=torch.channels_last)
        amp = self.device.type == "cuda"
        self.metrics = new_metrics(self.names)
        self.plot_batch = None
        times, n_images, image_id = np.zeros(3), 0, 0
        for batch in self.dataloader:
            t0 = time.perf_counter()
            x = preprocess(batch["img"], self.device, channels_last)
            t1 = time.perf_counter()
            with torch.autocast(self.device.type, enabled=amp):
                pred = model(x)
            t2 = time.perf_counter()
            dets = non_max_suppression(
                pred.float(), fmt, self.conf, self.iou, self.max_det, multi_label=True
            )
            times += (t1 - t0, t2 - t1, time.perf_counter() - t2)
            targets = batch["targets"]
            for i, det in enumerate(dets):
                det = det.cpu()
                ori, rp = batch["ori_shapes"][i], batch["ratio_pad"][i]
                boxes = scale_boxes(det[:, :4], tuple(ori), ratio_pad=rp).numpy()
                gt_boxes, gt_cls = gt_in_original_pixels(targets, i, x.shape[2:], ori, rp)
                self.metrics.update(
                    boxes, det[:, 4].numpy(), det[:, 5].numpy().astype(np.int64),
                    gt_boxes, gt_cls, image_id=image_id,
                )  # fmt: skip
                image_id += 1
            if keep_plot_batch and self.plot_batch is None:
                self.plot_batch = {
                    "img": batch["img"][:PLOT_IMAGES],
                    "pred": [d.cpu() for d in dets[:PLOT_IMAGES]],
                    "targets": targets[targets[:, 0] < PLOT_IMAGES],
                }
            n_images += len(dets)
        model.train(was_training)
        out = dict(self.metrics.compute())
        out["fitness"] = fitness(out)
        out["n_images"] = n_images
        out["speed_ms"] = (times / max(n_images, 1) * 1000).round(2).tolist()
        return out


def _model_from(model_or_weights: nn.Module | str | Path, device: torch.device):
    from fruitnet.engine.checkpoint import load_checkpoint, model_from_checkpoint

    if isinstance(model_or_weights, nn.Module):
        return model_or_weights, None
    ckpt = load_checkpoint(model_or_weights)
    return model_from_checkpoint(ckpt).fuse().to(device), ckpt


def validate(
    model_or_weights: nn.Module | str | Path,
    data: str | Path | None = None,
    imgsz: int | None = None,
    batch: int = 16,
    conf: float = VAL_CONF,
    iou: float = VAL_IOU,
    max_det: int = VAL_MAX_DET,
    device: str = "cpu",
    workers: int = 0,
    split: str = "val",
    plots_dir: str | Path | None = None,
) -> dict[str, Any]:
    """Validate a model or a checkpoint on a data YAML's split.

    Args:
        model_or_weights: A :class:`~fruitnet.model.DetectionModel` or a fruitnet checkpoint.
        data: Data YAML; default: the one the checkpoint was trained on, else the embedded
            synthetic dataset.
        imgsz: Network input size; default: the checkpoint's training size, else 640.
        batch: Images per batch.
        conf: Confidence floor (0.001 for mAP).
        iou: NMS IoU threshold.
        max_det: Detections kept per image.
        device: ``cpu``, ``cuda`` or an index such as ``0``.
        workers: Loader workers.
        split: ``val`` or ``test``.
        plots_dir: Where to write PR / F1 curves and the confusion matrix (none if omitted).

    Returns:
        The metrics dict (COCO-style ``map50_95``/``map50``, per class, Ultralytics-style
        ``ul_*``, ``fitness``, ``speed_ms``).

    Raises:
        CheckpointError: The weights are not a fruitnet checkpoint.
        DataConfigError: The data YAML or a folder it names is missing.
    """
    from fruitnet.data import (
        build_dataloader,
        build_dataset,
        ensure_default_dataset,
        load_data_config,
    )

    dev = resolve_device(device)
    model, ckpt = _model_from(model_or_weights, dev)
    train_cfg = (ckpt or {}).get("train_cfg") or {}
    if data is None:
        data = train_cfg.get("data") or ensure_default_dataset()
    if imgsz is None:
        imgsz = int((ckpt or {}).get("imgsz") or train_cfg.get("train", {}).get("imgsz") or 640)
    cfg = load_data_config(data)
    stride = int(model.stride.max())
    dataset = build_dataset(cfg, split, imgsz=imgsz, training=False, stride=stride)
    loader = build_dataloader(dataset, batch_size=batch, workers=workers, shuffle=False)
    names = model.names if len(model.names) == cfg.nc else cfg.names
    validator = Validator(loader, names, dev, conf, iou, max_det)
    metrics = validator.run(model.to(dev))
    if plots_dir is not None:
        save_metric_plots(metrics, plots_dir)
    return metrics


def resolve_device(device: str | int | torch.device | None) -> torch.device:
    """``cpu`` / ``cuda`` / ``0`` / ``cuda:1`` → a ``torch.device`` (CUDA indices checked)."""
    if isinstance(device, torch.device):
        return device
    text = str(device if device is not None else "cpu").strip().lower()
    if text in ("", "cpu"):
        return torch.device("cpu")
    if text.isdigit():
        text = f"cuda:{text}"
    if text.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device {device!r} requested but CUDA is not available; use --device cpu")
    return torch.device(text)


def save_metric_plots(results: dict[str, Any], folder: str | Path) -> list[Path]:
    """PR / F1 / P / R curves and the confusion matrix of a :meth:`Validator.run` result."""
    from fruitnet.engine.plots_metrics import plot_metrics

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    return list(plot_metrics(results, folder) or [])


def format_metrics_table(metrics: dict[str, Any]) -> str:
    """Per-class and overall P, R (Ultralytics, at max mean F1), mAP50 and mAP50-95 (COCO-style,
    with the Ultralytics-style values alongside) as a text table."""
    head = f"{'class':<20}{'images':>7}{'labels':>8}{'P':>8}{'R':>8}{'mAP50':>8}{'mAP50-95':>10}"
    head += f"{'ul_mAP50':>10}{'ul_mAP50-95':>13}"
    n_img = metrics.get("n_images", 0)

    def row(name: str, n_gt: int, p: float, r: float, m50: float, m: float, u50, u) -> str:
        cells = f"{name:<20.20}{n_img:>7}{n_gt:>8}{p:>8.3f}{r:>8.3f}{m50:>8.3f}{m:>10.3f}"
        return cells + f"{u50:>10.3f}{u:>13.3f}"

    per_class = metrics.get("per_class", {})
    lines = [head, row(
        "all", int(metrics.get("n_gt", 0)), metrics["ul_precision"], metrics["ul_recall"],
        metrics["map50"], metrics["map50_95"], metrics["ul_map50"], metrics["ul_map50_95"],
    )]  # fmt: skip
    for c in per_class.values():
        lines.append(row(
            c["name"], int(c["n_gt"]), c.get("ul_precision", 0.0), c.get("ul_recall", 0.0),
            max(c["map50"], 0.0), max(c["map50_95"], 0.0), c.get("ul_ap50", 0.0),
            c.get("ul_ap50_95", 0.0),
        ))  # fmt: skip
    speed = metrics.get("speed_ms")
    if speed:
        lines.append(
            f"speed: {speed[0]:.1f} ms pre-process, {speed[1]:.1f} ms inference, "
            f"{speed[2]:.1f} ms NMS per image"
        )
    return "\n".join(lines)
