"""Training of the direction model (seed 000: MSE, Adam lr 1e-4, batch 16, 15 epochs, 8:2 split).

:func:`train_direction` uses fruitnet's engine pieces: a run folder (``project/name``, the next
free ``name2`` ...), the resolved config in ``config.yaml``, the head's output bias set to the
training labels' mean (so training starts at the mean-label baseline), a tqdm bar per epoch,
``results.csv`` (one row per epoch), ``weights/best.pt`` (lowest validation MSE) and
``weights/last.pt`` (with the optimiser state) written atomically, and the plots ``loss.png``
(train and validation MSE against the mean-label baseline) and ``results.png`` (every column).
Runs are reproducible from ``seed`` (model initialisation, split, shuffling, augmentation).

Validation metrics (:func:`direction_metrics`), per epoch:

* ``val/mse``: MSE of the 9 outputs in grid units (``label / label_scale_mm``), the loss;
* ``val/rmse_mm``: its root in millimetres;
* ``val/cos1``: mean cosine between the predicted and the labelled first step (samples whose
  label moves; a label that stays has no direction);
* ``val/hit``: best-view hit rate, the share of samples whose three predicted steps, summed and
  rounded to the grid (and clipped to it), land on the label's best view.
"""

from __future__ import annotations

import csv
import io
import math
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn as nn
from torch.utils.data import DataLoader

from fruitnet.active.dataset import DirectionDataset, GridInfo, load_samples, split_samples
from fruitnet.active.direction import (
    DirectionModel,
    build_direction_model,
    save_direction_checkpoint,
)
from fruitnet.config import Override
from fruitnet.device import cpu_threads, resolve_device, torch_threads
from fruitnet.engine import logger
from fruitnet.engine.logger import ResultsCSV
from fruitnet.engine.trainer_state import (
    check_project,
    init_seeds,
    new_run_dir,
    prepare_run_dir,
    remove_unfinished_run,
    write_error,
    write_text_atomic,
)
from fruitnet.errors import ConfigError, TrainingError
from fruitnet.plots.canvas import new_figure, save_figure
from fruitnet.plots.training import plot_results

__all__ = ["COLUMNS", "direction_metrics", "evaluate_direction", "train_direction"]

#: results.csv of a direction run.
COLUMNS = ("epoch", "train/mse", "val/mse", "val/rmse_mm", "val/cos1", "val/hit", "lr", "time")


class DirectionResultsCSV(ResultsCSV):
    """:class:`~fruitnet.engine.logger.ResultsCSV` (append, truncate, read) with the columns
    of a direction run instead of a detector's."""

    def __init__(self, path: str | Path) -> None:  # noqa: D107
        self.path = Path(path)
        self.columns = list(COLUMNS)
        text = io.StringIO(newline="")
        csv.DictWriter(text, self.columns).writeheader()
        write_text_atomic(self.path, text.getvalue())


def direction_metrics(
    pred_mm: np.ndarray,
    label_mm: np.ndarray,
    best_offset_mm: np.ndarray,
    grid: GridInfo | None = None,
    label_scale_mm: float = 30.0,
) -> dict[str, float]:
    """Validation metrics of predicted steps (module docstring).

    Args:
        pred_mm: ``[N, 3 · steps]`` predicted steps, mm.
        label_mm: ``[N, 3 · steps]`` labelled steps, mm.
        best_offset_mm: ``[N, 3]`` offsets of the best views, mm.
        grid: The dataset's grid (spacing and extent for the hit rate).
        label_scale_mm: The grid unit of ``mse``.

    Returns:
        ``{"mse", "rmse_mm", "cos1", "hit"}`` (``cos1`` is NaN when no label moves).
    """
    grid = grid or GridInfo()
    pred, label = np.asarray(pred_mm, np.float64), np.asarray(label_mm, np.float64)
    mse = float(np.mean(((pred - label) / label_scale_mm) ** 2))
    p1, l1 = pred[:, :3], label[:, :3]
    moves = np.linalg.norm(l1, axis=1) > 1e-9
    cos = (p1 * l1).sum(1) / (np.linalg.norm(p1, axis=1) * np.linalg.norm(l1, axis=1) + 1e-12)
    total = pred.reshape(len(pred), -1, 3).sum(1)
    view = np.clip(np.round(total / grid.spacing_mm) * grid.spacing_mm, -grid.extent_mm,
                   grid.extent_mm)  # fmt: skip
    hit = np.all(np.abs(view - np.asarray(best_offset_mm, np.float64)) < 1e-6, axis=1)
    return {"mse": mse, "rmse_mm": math.sqrt(mse) * label_scale_mm,
            "cos1": float(cos[moves].mean()) if moves.any() else math.nan,
            "hit": float(hit.mean())}  # fmt: skip


@torch.no_grad()
def evaluate_direction(
    model: DirectionModel, loader: DataLoader, best_offset_mm: np.ndarray, grid: GridInfo
) -> tuple[dict[str, float], np.ndarray]:
    """:func:`direction_metrics` of ``model`` on a loader of :class:`DirectionDataset`
    (not augmented); also returns the ``[N, 3 · steps]`` predictions in mm."""
    model.eval()
    device = next(model.parameters()).device
    preds, labels = [], []
    for images, target, _ in loader:
        preds.append(model(images.to(device)).float().cpu())
        labels.append(target)
    scale = model.label_scale_mm
    pred = torch.cat(preds).numpy().astype(np.float64) * scale
    label = torch.cat(labels).numpy().astype(np.float64) * scale
    return direction_metrics(pred, label, best_offset_mm, grid, scale), pred


def _check(epochs: int, batch: int, lr: float, workers: int) -> None:
    for key, value in (("epochs", epochs), ("batch", batch)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ConfigError(f"train_direction: {key} must be a positive integer, got {value!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
        raise ConfigError(f"train_direction: workers must be an integer >= 0, got {workers!r}")
    if not (isinstance(lr, (int, float)) and math.isfinite(lr) and lr > 0):
        raise ConfigError(f"train_direction: lr must be a finite number > 0, got {lr!r}")


def _plot_losses(rows: list[dict[str, Any]], baseline: float, out: Path) -> Path:
    """Train and validation MSE per epoch, with the mean-label baseline."""
    fig = new_figure((5.0, 3.4))
    ax = fig.subplots()
    epochs = [r["epoch"] for r in rows]
    ax.plot(epochs, [r["train/mse"] for r in rows], marker=".", label="train")
    ax.plot(epochs, [r["val/mse"] for r in rows], marker=".", label="val")
    ax.axhline(baseline, color="grey", linestyle="--", linewidth=1, label="val, mean label")
    ax.set_xlabel("epoch")
    ax.set_ylabel("MSE (grid units²)")
    ax.set_title("direction model: loss", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return save_figure(fig, out, 120)


def _data_paths(data: str | Path | Sequence[str | Path]) -> str | list[str]:
    """What ``config.yaml`` records as the data: one absolute path, or a list of them."""
    if isinstance(data, (str, Path)):
        return str(Path(data).resolve())
    return [str(Path(d).resolve()) for d in data]


def train_direction(
    data: str | Path | Sequence[str | Path],
    model: str | Path | Mapping[str, Any] | None = None,
    *,
    epochs: int = 15,
    batch: int = 16,
    lr: float = 1e-4,
    project: str | Path = "runs/active",
    name: str | None = None,
    exist_ok: bool = False,
    seed: int = 0,
    device: str = "cpu",
    workers: int = 2,
    pretrained: str | Path | None = None,
    val_fraction: float = 0.2,
    progress: bool = True,
    overrides: Iterable[Override] = (),
    augment: bool = True,
    weight_decay: float = 0.0,
    plots: bool = True,
) -> Path:
    """Train a direction model on a dataset folder and return its run folder (module docstring).

    Args:
        data: Dataset folder (:mod:`fruitnet.active.dataset`), or several collected on one
            grid (:func:`~fruitnet.active.dataset.load_samples`).
        model: Config name, path or mapping (``None``: ``direction.DEFAULT_CONFIG``).
        epochs: Epochs.
        batch: Batch size.
        lr: Adam learning rate.
        project: Folder of runs.
        name: Run name (default ``exp``; taken names get a number).
        exist_ok: Reuse ``project/name`` if it exists.
        seed: Seeds the model, the split, the shuffling and the augmentation.
        device: ``cpu``, ``cuda``, ``0``, ...
        workers: Data-loader worker processes (0: in this process).
        pretrained: Weights file for the backbone (ImageNet weights, or a detector checkpoint
            for ``direction-detector.yaml``).
        val_fraction: Share of the samples (whole scenes when labelled) used for validation.
        progress: Show the tqdm bar.
        overrides: Config overrides (``imgsz=128``, ``crop_scale=2.5``).
        augment: Colour jitter and horizontal flips on the training side.
        weight_decay: Adam weight decay.
        plots: Write ``loss.png`` and ``results.png``.

    Returns:
        The run folder (``weights/best.pt``, ``weights/last.pt``, ``results.csv``,
        ``config.yaml``, plots).

    Raises:
        DataConfigError: A dataset that fails :func:`~fruitnet.active.dataset.load_samples`.
        ModelConfigError, ConfigError, CheckpointError: A bad config, setting or weights file,
            all before the run folder is created.
        TrainingError: A non-finite loss (the last good ``last.pt`` is kept).
        OSError: A run folder that cannot be written (the message names it).
    """
    _check(epochs, batch, lr, workers)
    dev = resolve_device(device)
    init_seeds(seed)
    dataset = load_samples(data)
    net = build_direction_model(model, pretrained=pretrained, overrides=overrides).to(dev)
    train_idx, val_idx = split_samples(dataset.samples, val_fraction, seed)
    params = [p for p in net.parameters() if p.requires_grad]
    if not params:
        raise ConfigError("train_direction: the model has no trainable parameters")
    check_project(project)
    sets = {
        split: DirectionDataset([dataset.samples[i] for i in idx], net.imgsz, net.crop_scale,
                                net.label_scale_mm, augment=augment and split == "train")
        for split, idx in (("train", train_idx), ("val", val_idx))
    }  # fmt: skip
    loader_rng = torch.Generator().manual_seed(int(seed))
    train_loader = DataLoader(sets["train"], batch_size=batch, shuffle=True, num_workers=workers,
                              generator=loader_rng, persistent_workers=workers > 0)  # fmt: skip
    val_loader = DataLoader(sets["val"], batch_size=max(batch, 32), shuffle=False)
    best_offsets = np.stack([dataset.samples[i].best_offset_mm for i in val_idx])
    mean_label = sets["train"].labels.mean(0)
    baseline = float(((sets["val"].labels - mean_label) ** 2).mean())
    head = net.model[-1]
    if hasattr(head, "init_bias"):  # epoch 0 predicts the mean label, not zero
        head.init_bias(mean_label.to(dev))
    by_scene = all(s.group is not None for s in dataset.samples)
    cfg = {
        "task": "direction", "data": _data_paths(data), "model": net.config(),
        "pretrained": None if pretrained is None else str(pretrained),
        "train": {"epochs": epochs, "batch": batch, "lr": lr, "weight_decay": weight_decay,
                  "seed": seed, "device": str(dev), "workers": workers,
                  "val_fraction": val_fraction, "augment": augment, "project": str(project),
                  "name": name, "exist_ok": exist_ok},
        "split": {"train": len(train_idx), "val": len(val_idx),
                  "by": "scene" if by_scene else "sample"},
    }  # fmt: skip
    optimizer = torch.optim.Adam(params, lr=lr, weight_decay=weight_decay)
    criterion = nn.MSELoss()
    run_dir, created = new_run_dir(project, name, exist_ok)
    cfg["train"]["name"] = run_dir.name
    try:
        prepare_run_dir(run_dir, cfg)
        results = DirectionResultsCSV(run_dir / "results.csv")
        weights = run_dir / "weights"
        n_params = sum(p.numel() for p in net.parameters())
        print(f"direction {cfg['model'].get('yaml_file', 'model')}: {n_params:,} parameters "
              f"({sum(p.numel() for p in params):,} trained), {len(train_idx)} train / "
              f"{len(val_idx)} val (split by {cfg['split']['by']}), input {net.imgsz}, "
              f"epochs {epochs}, batch {batch}, Adam lr {lr:g}, device {dev} -> {run_dir}",
              flush=True)  # fmt: skip
        rows: list[dict[str, Any]] = []
        best_mse, t0 = math.inf, time.time()
        with torch_threads(cpu_threads(workers)):
            for epoch in range(epochs):
                net.train()
                total, seen = 0.0, 0
                bar = logger.progress(train_loader, len(train_loader), progress)
                for i, (images, labels, _) in enumerate(bar):
                    loss = criterion(net(images.to(dev)), labels.to(dev))
                    if not math.isfinite(float(loss.detach())):
                        raise TrainingError(
                            f"non-finite loss at epoch {epoch + 1}, batch {i + 1}; training "
                            "stopped, the last good checkpoint is kept. Try a lower lr or "
                            "check the labels"
                        )
                    optimizer.zero_grad(set_to_none=True)
                    loss.backward()
                    optimizer.step()
                    total += float(loss.detach()) * len(images)
                    seen += len(images)
                    if progress:
                        bar.set_description(f"{epoch + 1}/{epochs} mse {total / seen:.4f}",
                                            refresh=False)  # fmt: skip
                metrics, _ = evaluate_direction(net, val_loader, best_offsets, dataset.grid)
                row = {"epoch": epoch + 1, "train/mse": total / max(seen, 1),
                       **{f"val/{k}": v for k, v in metrics.items()}, "lr": float(lr),
                       "time": round(time.time() - t0, 1)}  # fmt: skip
                rows.append(row)
                print(f"epoch {epoch + 1}/{epochs}  train mse {row['train/mse']:.4f}  val mse "
                      f"{metrics['mse']:.4f} (mean label {baseline:.4f})  rmse "
                      f"{metrics['rmse_mm']:.1f} mm  cos1 {metrics['cos1']:.3f}  hit "
                      f"{metrics['hit']:.3f}", flush=True)  # fmt: skip
                size = results.append(row)
                improved = metrics["mse"] < best_mse
                if improved:
                    best_mse = metrics["mse"]
                extra = {"epoch": epoch, "metrics": {**metrics, "baseline_mse": baseline},
                         "best_val_mse": best_mse, "train_cfg": cfg}  # fmt: skip
                saves = [(weights / "best.pt", None)] if improved else []
                for path, opt in [*saves, (weights / "last.pt", optimizer.state_dict())]:
                    try:
                        save_direction_checkpoint(path, net, optimizer=opt, **extra)
                    except OSError as err:
                        results.truncate(size)
                        raise write_error(path, err) from None
    except BaseException:
        if created:
            remove_unfinished_run(run_dir)
        raise
    if plots:
        try:
            _plot_losses(rows, baseline, run_dir / "loss.png")
            plot_results(run_dir / "results.csv")
        except OSError as err:
            print(f"warning: plots not written ({err}); the weights are in {weights}", flush=True)
    best = min(rows, key=lambda r: r["val/mse"])
    print(f"best epoch {best['epoch']}: val mse {best['val/mse']:.4f} (mean label "
          f"{baseline:.4f}), rmse {best['val/rmse_mm']:.1f} mm, cos1 {best['val/cos1']:.3f}, "
          f"hit {best['val/hit']:.3f} -> {weights / 'best.pt'}", flush=True)  # fmt: skip
    return run_dir
