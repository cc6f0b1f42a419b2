"""Training plots: loss and metric curves from ``results.csv``; a grid of validation predictions."""

from __future__ import annotations

import csv
from pathlib import Path

import cv2
import numpy as np
import torch

from fruitnet.plots.canvas import new_figure, save_figure
from fruitnet.plots.masks import draw_masks

GT_COLOUR, PRED_COLOUR = (0, 200, 0), (255, 60, 30)  # RGB


def plot_results(csv_path: str | Path, out: str | Path | None = None) -> Path | None:
    """One panel per column of a results.csv (train losses, P, R, mAPs) against epoch."""
    with Path(csv_path).open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return None
    columns = [c for c in rows[0] if c not in ("epoch", "time") and any(r[c] for r in rows)]
    epochs = [int(float(r["epoch"])) for r in rows]
    ncol = 4
    nrow = (len(columns) + ncol - 1) // ncol
    fig = new_figure((3.2 * ncol, 2.6 * nrow))
    axes = fig.subplots(nrow, ncol, squeeze=False)
    for ax, col in zip(axes.flat, columns):
        pts = [(e, float(r[col])) for e, r in zip(epochs, rows) if r[col] != ""]
        ax.plot(*zip(*pts), marker=".", linewidth=1.5)
        ax.set_title(col, fontsize=9)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(columns) :]:
        ax.axis("off")
    return save_figure(fig, Path(out) if out else Path(csv_path).with_name("results.png"), 110)


def prediction_grid(
    images: torch.Tensor,
    preds: list[torch.Tensor],
    targets: torch.Tensor | None = None,
    names: dict[int, str] | None = None,
    conf: float = 0.25,
    columns: int = 4,
    masks: list[np.ndarray | None] | None = None,
) -> np.ndarray:
    """Tile network-input images (uint8 ``[B, 3, H, W]`` RGB) with GT (green) and predictions.

    Args:
        images: The validation batch as loaded.
        preds: Per image ``[n, 6]`` (x1, y1, x2, y2, score, class) in network-input pixels.
        targets: ``[N, 6]`` (image, class, cx, cy, w, h) normalised, or ``None``.
        names: Class names for the labels.
        conf: Predictions below this score are not drawn.
        columns: Tiles per row.
        masks: Per image the predictions' bool masks ``[n, H, W]`` at the network input (mask
            models), drawn under the boxes; ``None`` for a box model.

    Returns:
        An RGB uint8 mosaic.
    """
    names = names or {}
    b, _, h, w = images.shape
    rows = (b + columns - 1) // columns
    grid = np.full((rows * h, columns * w, 3), 255, np.uint8)
    for i in range(b):
        tile = np.ascontiguousarray(images[i].permute(1, 2, 0).numpy())
        if masks is not None and masks[i] is not None and len(masks[i]):
            shown = (preds[i][:, 4] >= conf).numpy()
            tile = draw_masks(tile, masks[i][shown], [PRED_COLOUR] * int(shown.sum()))
        if targets is not None:
            for t in targets[targets[:, 0] == i].tolist():
                cx, cy, bw, bh = t[2] * w, t[3] * h, t[4] * w, t[5] * h
                p1 = (int(cx - bw / 2), int(cy - bh / 2))
                p2 = (int(cx + bw / 2), int(cy + bh / 2))
                cv2.rectangle(tile, p1, p2, GT_COLOUR, 1)
        for x1, y1, x2, y2, score, cls in preds[i].tolist():
            if score < conf:
                continue
            cv2.rectangle(tile, (int(x1), int(y1)), (int(x2), int(y2)), PRED_COLOUR, 2)
            label = f"{names.get(int(cls), int(cls))} {score:.2f}"
            cv2.putText(
                tile, label, (int(x1), max(int(y1) - 3, 9)), cv2.FONT_HERSHEY_SIMPLEX, 0.35,
                PRED_COLOUR, 1, cv2.LINE_AA,
            )  # fmt: skip
        r, c = divmod(i, columns)
        grid[r * h : (r + 1) * h, c * w : (c + 1) * w] = tile
    return grid
