"""Metric plots: PR curve, F1 / precision / recall against confidence, confusion matrix.

Each ``plot_*`` function draws with matplotlib's Agg canvas (no display, no global backend change)
and saves one PNG. :func:`plot_metrics` draws all of them from
:meth:`fruitnet.evaluation.metrics.DetectionMetrics.compute`'s result.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from fruitnet.evaluation.metrics import smooth
from fruitnet.plots.canvas import new_figure, save_figure

_MAX_LEGEND = 20  # per-class legend entries; above this, classes are drawn grey


def _figure(size: tuple[float, float] = (9, 6)) -> tuple[Figure, object]:
    fig = new_figure(size)
    return fig, fig.add_subplot(1, 1, 1)


def plot_pr_curve(
    px: np.ndarray, pr_curve: np.ndarray, ap50: np.ndarray, names: list[str],
    path: str | os.PathLike,
) -> Path:  # fmt: skip
    """Precision against recall at IoU 0.5, per class and their mean.

    Args:
        px: ``[P]`` recall values.
        pr_curve: ``[C, P]`` precision of each class at ``px``.
        ap50: ``[C]`` AP50 of each class (legend).
        names: ``C`` class names.
        path: PNG to write.

    Returns:
        The written path.
    """
    fig, ax = _figure()
    for y, ap, name in zip(pr_curve, ap50, names):
        if len(names) <= _MAX_LEGEND:
            ax.plot(px, y, linewidth=1, label=f"{name} {ap:.3f}")
        else:
            ax.plot(px, y, linewidth=1, color="grey")
    if len(pr_curve):
        mean_ap = float(np.mean(ap50))
        ax.plot(px, pr_curve.mean(0), linewidth=3, color="blue", label=f"all {mean_ap:.3f} mAP50")
    ax.set(xlabel="Recall", ylabel="Precision", xlim=(0, 1), ylim=(0, 1.01))
    ax.set_title("Precision-Recall curve")
    ax.legend(bbox_to_anchor=(1.04, 1), loc="upper left")
    return save_figure(fig, path)


def plot_metric_curve(
    px: np.ndarray, curve: np.ndarray, names: list[str], path: str | os.PathLike,
    ylabel: str = "F1",
) -> Path:  # fmt: skip
    """A metric (F1, precision or recall) against confidence, per class and smoothed mean.

    Args:
        px: ``[P]`` confidence values.
        curve: ``[C, P]`` metric of each class at ``px``.
        names: ``C`` class names.
        path: PNG to write.
        ylabel: Metric name.

    Returns:
        The written path.
    """
    fig, ax = _figure()
    for y, name in zip(curve, names):
        if len(names) <= _MAX_LEGEND:
            ax.plot(px, y, linewidth=1, label=name)
        else:
            ax.plot(px, y, linewidth=1, color="grey")
    if len(curve):
        y = smooth(curve.mean(0))
        best = int(y.argmax())
        label = f"all {y[best]:.2f} at {px[best]:.3f}"
        ax.plot(px, y, linewidth=3, color="blue", label=label)
    ax.set(xlabel="Confidence", ylabel=ylabel, xlim=(0, 1), ylim=(0, 1.01))
    ax.set_title(f"{ylabel}-Confidence curve")
    ax.legend(bbox_to_anchor=(1.04, 1), loc="upper left")
    return save_figure(fig, path)


def plot_confusion_matrix(
    matrix: np.ndarray, names: list[str], path: str | os.PathLike, normalize: bool = True
) -> Path:
    """Confusion matrix ``[predicted, true]`` as a heat map, columns normalised if asked.

    Args:
        matrix: ``[C + 1, C + 1]`` counts, background last.
        names: ``C + 1`` labels (background last).
        path: PNG to write.
        normalize: Divide each column (true class) by its total.

    Returns:
        The written path.
    """
    m = np.asarray(matrix, dtype=np.float64)
    if normalize:
        m = m / np.maximum(m.sum(0, keepdims=True), 1e-9)
    n = len(names)
    fig, ax = _figure((max(6.0, 0.5 * n + 3), max(5.0, 0.45 * n + 2.5)))
    image = ax.imshow(np.where(m > 0, m, np.nan), cmap="Blues", vmin=0, vmax=m.max() or 1)
    fig.colorbar(image, ax=ax, fraction=0.046)
    if n <= 30:
        for (i, j), v in np.ndenumerate(m):
            if v > 0:
                text = f"{v:.2f}" if normalize else f"{int(v)}"
                color = "white" if v > 0.5 * (m.max() or 1) else "black"
                ax.text(j, i, text, ha="center", va="center", fontsize=8, color=color)
    ax.set_xticks(range(n), names, rotation=90)
    ax.set_yticks(range(n), names)
    ax.set(xlabel="True", ylabel="Predicted")
    ax.set_title("Confusion matrix" + (" (normalised)" if normalize else ""))
    return save_figure(fig, path)


def plot_metrics(results: dict, out_dir: str | os.PathLike, prefix: str = "") -> list[Path]:
    """All metric plots of a :meth:`DetectionMetrics.compute` result.

    Args:
        results: The dict returned by ``DetectionMetrics.compute()``.
        out_dir: Folder for ``PR_curve.png``, ``F1_curve.png``, ``P_curve.png``, ``R_curve.png``,
            ``confusion_matrix.png`` and ``confusion_matrix_normalized.png``.
        prefix: Prepended to each file name.

    Returns:
        The written paths.
    """
    out = Path(out_dir)
    names = [results["per_class"][int(c)]["name"] for c in results["curve_classes"]]
    px = results["px"]
    paths = [plot_pr_curve(px, results["pr_curve"], results["ul_ap"][:, 0], names,
                           out / f"{prefix}PR_curve.png")]  # fmt: skip
    for key, label, file in (("f1_curve", "F1", "F1"), ("p_curve", "Precision", "P"),
                             ("r_curve", "Recall", "R")):  # fmt: skip
        paths.append(plot_metric_curve(px, results[key], names, out / f"{prefix}{file}_curve.png",
                                       label))  # fmt: skip
    for normalize, suffix in ((False, ""), (True, "_normalized")):
        file = out / f"{prefix}confusion_matrix{suffix}.png"
        paths.append(plot_confusion_matrix(
            results["confusion_matrix"], results["confusion_names"], file, normalize))  # fmt: skip
    return paths
