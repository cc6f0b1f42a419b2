"""What a finished run draws: ``results.png``, the best weights' PR / F1 / confusion plots and a
grid of validation predictions (``val_predictions.jpg``)."""

from __future__ import annotations

from pathlib import Path

import cv2
import torch

from fruitnet.evaluation.validator import Validator
from fruitnet.models.checkpoint import model_from_checkpoint
from fruitnet.plots.metrics import plot_metrics
from fruitnet.plots.training import plot_results, prediction_grid


def final_plots(
    run_dir: Path, weights: Path | None, validator: Validator | None, device: torch.device
) -> list[Path]:
    """Draw the run's plots into ``run_dir``; the metric plots need ``weights`` and a validator.

    Returns:
        The written files.

    Raises:
        OSError: A plot that cannot be written.
    """
    out: list[Path] = []
    png = plot_results(run_dir / "results.csv")
    if png is not None:
        out.append(png)
    if weights is None or validator is None:
        return out
    model = model_from_checkpoint(weights).to(device)
    out += plot_metrics(validator.run(model, keep_plot_batch=True), run_dir)
    pb = validator.plot_batch
    if pb is not None:
        grid = prediction_grid(
            pb["img"], pb["pred"], pb["targets"], dict(model.names), masks=pb.get("masks")
        )
        path = run_dir / "val_predictions.jpg"
        if not cv2.imwrite(str(path), cv2.cvtColor(grid, cv2.COLOR_RGB2BGR)):
            raise OSError(f"cannot write {path} (OpenCV could not write the file)")
        out.append(path)
    return out
