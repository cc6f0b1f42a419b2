"""Validation: run a detector over a validation loader and measure it with DetectionMetrics.

Per batch: uint8 images → float ``/255`` → eval forward (decoded predictions) → NMS (conf 0.001,
IoU 0.7, max_det 300: the validation settings of Ultralytics' ``default.yaml``; the rows of an
NMS-free head, :attr:`fruitnet.heads.base.Head.nms_free`, are only cut at conf and max_det) →
boxes mapped back to original image pixels through each sample's ``ratio_pad`` →
:class:`~fruitnet.evaluation.metrics.DetectionMetrics`, fed with the ground truth in the same
original pixels.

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

from fruitnet.config import check_imgsz, check_thresholds, fill_defaults
from fruitnet.data.config import load_data_config, resolve_data
from fruitnet.data.dataset import build_dataset
from fruitnet.data.letterbox import scale_boxes
from fruitnet.data.loader import build_dataloader, to_model_input
from fruitnet.data.masks import record_masks
from fruitnet.device import resolve_device
from fruitnet.errors import DataConfigError
from fruitnet.evaluation.metrics import DetectionMetrics
from fruitnet.models.checkpoint import load_checkpoint, model_from_checkpoint
from fruitnet.ops.masks import process_masks
from fruitnet.ops.nms import non_max_suppression
from fruitnet.precision import Precision, as_float, half_precision, resolve_precision

PLOT_IMAGES = 16


def fitness(metrics: Mapping[str, float]) -> float:
    """Model fitness ``0.1·mAP50 + 0.9·mAP50-95`` (YOLOv5's; Ultralytics 8.4 ranks by mAP50-95),
    plus the same of the mask mAPs for a mask model (as Ultralytics' ``SegmentMetrics``)."""
    box = 0.1 * float(metrics.get("map50", 0.0)) + 0.9 * float(metrics.get("map50_95", 0.0))
    if "mask_map50" not in metrics:
        return box
    return box + 0.1 * float(metrics["mask_map50"]) + 0.9 * float(metrics["mask_map50_95"])


def new_metrics(names: Mapping[int, str]) -> DetectionMetrics:
    """A fresh :class:`DetectionMetrics` for these class names."""
    return DetectionMetrics(dict(names))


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


def gt_masks_of(dataset, index: int, gt_boxes: np.ndarray) -> np.ndarray:
    """Visible GT masks of dataset image ``index`` at its original size, in target order
    (boxes filled for a record without polygons)."""
    rec = dataset.labels[index]
    masks = record_masks(rec)
    if masks is not None:
        return masks
    h, w = rec.shape
    out = np.zeros((len(gt_boxes), h, w), bool)
    for k, (x1, y1, x2, y2) in enumerate(np.round(gt_boxes).astype(int)):
        out[k, max(y1, 0) : y2, max(x1, 0) : x2] = True
    return out


class Validator:
    """Runs models over one validation loader.

    Args:
        dataloader: Yields :func:`fruitnet.data.collate` batches (no augmentation).
        names: Class id → name.
        device: Where the model runs.
        conf: NMS confidence floor.
        iou: NMS IoU threshold.
        max_det: Detections kept per image.
        precision: The forward pass's precision (:mod:`fruitnet.precision`): a
            :class:`~fruitnet.precision.Precision`, or an ``amp`` request resolved for
            ``device``; default fp32. Boxes are decoded and scored in fp32 in every mode.

    Raises:
        ConfigError: ``conf`` or ``iou`` not a number in ``[0, 1]``, ``max_det`` below 1.
    """

    def __init__(
        self,
        dataloader,
        names: Mapping[int, str],
        device: str | torch.device = "cpu",
        conf: float | None = None,
        iou: float | None = None,
        max_det: int | None = None,
        precision: Precision | bool | str | None = None,
    ) -> None:
        self.dataloader = dataloader
        self.names = dict(names)
        self.device = torch.device(device)
        self.precision = (
            precision
            if isinstance(precision, Precision)
            else resolve_precision(precision, self.device)
        )
        self.conf, self.iou, self.max_det = fill_defaults(
            "train", val_conf=conf, val_iou=iou, max_det=max_det
        )
        check_thresholds("val", conf=self.conf, iou=self.iou, max_det=self.max_det)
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
        head = model.head
        channels_last = next(model.parameters()).is_contiguous(memory_format=torch.channels_last)
        self.metrics = new_metrics(self.names)
        self.plot_batch = None
        times, n_images, image_id = np.zeros(3), 0, 0
        for batch in self.dataloader:
            t0 = time.perf_counter()
            x = to_model_input(batch["img"], self.device, channels_last)
            t1 = time.perf_counter()
            with self.precision.autocast():
                pred = model(x)
            t2 = time.perf_counter()
            pred = as_float(pred)
            if head.nms_free:  # final rows already (Head.nms_free): no NMS
                dets = [det[det[:, 4] > self.conf][: self.max_det] for det in pred]
                anchors = None  # rows carry no anchor index (no mask head is NMS-free)
            else:
                boxes, scores = head.split_decoded(pred)
                dets, anchors = non_max_suppression(
                    boxes, scores, self.conf, self.iou, self.max_det, multi_label=True,
                    return_indices=True,
                )  # fmt: skip
            masks = head.split_masks(pred) if head.mask_count else None
            times += (t1 - t0, t2 - t1, time.perf_counter() - t2)
            targets = batch["targets"]
            for i, det in enumerate(dets):
                ori, rp = batch["ori_shapes"][i], batch["ratio_pad"][i]
                extra = {}
                if masks is not None:
                    t3 = time.perf_counter()
                    extra = self._masks(masks, i, anchors[i], det, x.shape[2:], ori, rp)
                    extra["gt_masks"] = gt_masks_of(
                        self.dataloader.dataset, batch["indices"][i],
                        gt_in_original_pixels(targets, i, x.shape[2:], ori, rp)[0],
                    )  # fmt: skip
                    times[2] += time.perf_counter() - t3
                det = det.cpu()
                boxes = scale_boxes(det[:, :4], tuple(ori), ratio_pad=rp).numpy()
                gt_boxes, gt_cls = gt_in_original_pixels(targets, i, x.shape[2:], ori, rp)
                self.metrics.update(
                    boxes, det[:, 4].numpy(), det[:, 5].numpy().astype(np.int64),
                    gt_boxes, gt_cls, image_id=image_id, **extra,
                )  # fmt: skip
                image_id += 1
            if keep_plot_batch and self.plot_batch is None:
                self.plot_batch = {
                    "img": batch["img"][:PLOT_IMAGES],
                    "pred": [d.cpu() for d in dets[:PLOT_IMAGES]],
                    "targets": targets[targets[:, 0] < PLOT_IMAGES],
                    "masks": None if masks is None else [
                        self._masks(masks, i, anchors[i], dets[i], x.shape[2:], x.shape[2:],
                                    ((1.0, 1.0), (0.0, 0.0)))["pred_masks"]
                        for i in range(min(len(dets), PLOT_IMAGES))
                    ],  # at the network input, where the grid draws
                }  # fmt: skip
            n_images += len(dets)
        model.train(was_training)
        out = dict(self.metrics.compute())
        out["fitness"] = fitness(out)
        out["n_images"] = n_images
        out["speed_ms"] = (times / max(n_images, 1) * 1000).round(2).tolist()
        return out

    @staticmethod
    def _masks(masks, i: int, anchors, det, input_hw, ori, ratio_pad) -> dict[str, np.ndarray]:
        """Visible predicted masks of image ``i`` at its original size (``pred_masks``)."""
        coeffs, protos = masks
        nm = protos.shape[1]
        pred = process_masks(
            protos[i], coeffs[i, anchors, :nm], det[:, :4], tuple(input_hw), tuple(ori), ratio_pad
        )
        return {"pred_masks": pred}


def _model_from(model_or_weights: nn.Module | str | Path, device: torch.device):
    if isinstance(model_or_weights, nn.Module):
        return model_or_weights, None
    from fruitnet.inference import exported_format, load_exported

    if exported_format(model_or_weights):  # .onnx / OpenVINO IR: its runtime, its input size
        module = load_exported(model_or_weights).model
        return module, {"imgsz": max(module.metadata["imgsz"])}
    ckpt = load_checkpoint(model_or_weights)
    return model_from_checkpoint(ckpt).fuse().to(device), ckpt


def _classes(names: Mapping[int, str], shown: int = 20) -> str:
    """``3 classes (a, b, c)``; lists longer than ``shown`` end with ``... (N more)``."""
    values = list(names.values())
    listed = ", ".join(values[:shown]) + (f", ... ({len(values) - shown} more)" if
                                          len(values) > shown else "")  # fmt: skip
    return f"{len(values)} class{'es' if len(values) != 1 else ''} ({listed})"


def validate(
    model_or_weights: nn.Module | str | Path,
    data: str | Path | None = None,
    imgsz: int | None = None,
    batch: int = 16,
    conf: float | None = None,
    iou: float | None = None,
    max_det: int | None = None,
    device: str = "cpu",
    workers: int = 0,
    split: str = "val",
    half: bool = False,
) -> dict[str, Any]:
    """Validate a model or a checkpoint on a data YAML's split.

    Args:
        model_or_weights: A :class:`~fruitnet.models.model.DetectionModel` or a fruitnet checkpoint.
        data: Data YAML; default: the one the checkpoint was trained on, else the embedded
            synthetic dataset.
        imgsz: Network input size; default: the checkpoint's training size, else 640.
        batch: Images per batch.
        conf: Confidence floor (default ``train.val_conf`` of ``configs/defaults.yaml``).
        iou: NMS IoU threshold (default ``train.val_iou``).
        max_det: Detections kept per image (default ``train.max_det``).
        device: ``cpu``, ``cuda`` or an index such as ``0``.
        workers: Loader workers.
        split: ``val`` or ``test``.
        half: Reduced precision: bf16 autocast on a CPU, fp16 on CUDA
            (:func:`fruitnet.precision.half_precision`).

    Returns:
        The metrics dict (COCO-style ``map50_95``/``map50``, per class, Ultralytics-style
        ``ul_*``, ``fitness``, ``speed_ms``).

    Raises:
        CheckpointError: The weights are not a fruitnet checkpoint.
        DataConfigError: The data YAML or a folder it names is missing, or its class count
            differs from the model's (the model's numbers would be reported under other names).
        ConfigError: ``imgsz`` not an integer in ``[1, 8192]`` (one that is not a multiple of
            the model stride is rounded up, with a notice), or bad thresholds.
    """
    dev = resolve_device(device)
    model, ckpt = _model_from(model_or_weights, dev)
    train_cfg = (ckpt or {}).get("train_cfg") or {}
    data = resolve_data(data if data is not None else train_cfg.get("data"))
    if imgsz is None:
        imgsz = int((ckpt or {}).get("imgsz") or train_cfg.get("train", {}).get("imgsz") or 640)
    cfg = load_data_config(data)
    if len(model.names) != cfg.nc:
        raise DataConfigError(
            f"{cfg.source or data}: the model has {_classes(model.names)} but the dataset has "
            f"{_classes(cfg.names)}; validate with the data YAML the model was trained on"
        )
    stride = int(model.stride.max())
    imgsz = check_imgsz(imgsz, stride, "imgsz")
    dataset = build_dataset(cfg, split, imgsz=imgsz, training=False, stride=stride)
    loader = build_dataloader(dataset, batch_size=batch, workers=workers, shuffle=False)
    precision = half_precision(dev) if half else None
    validator = Validator(loader, model.names, dev, conf, iou, max_det, precision)
    return validator.run(model.to(dev))
