"""Run logging: ``results.csv`` (one row per epoch) and the tqdm progress bar of an epoch."""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

from tqdm import tqdm

from fruitnet.engine.trainer_state import write_error, write_text_atomic

#: Metric columns of results.csv, after epoch and the train losses: name → key in the metrics dict.
#: P and R are Ultralytics' (at the confidence of maximum mean F1; COCO defines no single P/R);
#: mAP50 and mAP50-95 are COCO-style (pycocotools-exact), ul_mAP* the Ultralytics-style ones.
METRIC_COLUMNS = {
    "precision": "ul_precision",
    "recall": "ul_recall",
    "mAP50": "map50",
    "mAP50-95": "map50_95",
    "ul_mAP50": "ul_map50",
    "ul_mAP50-95": "ul_map50_95",
    "fitness": "fitness",
}
#: The mask columns a mask model's results.csv adds before ``fitness`` (COCO ``segm``, exact).
MASK_COLUMNS = {"mask_mAP50": "mask_map50", "mask_mAP50-95": "mask_map50_95"}


def csv_columns(loss_names: Sequence[str], masks: bool = False) -> list[str]:
    """``epoch, train/<loss>..., lr, precision, recall, mAP50, mAP50-95, ul_..., [mask_mAP50,
    mask_mAP50-95,] fitness, time``."""
    metrics = [c for c in METRIC_COLUMNS if c != "fitness"]
    extra = list(MASK_COLUMNS) if masks else []
    return ["epoch", *(f"train/{n}" for n in loss_names), "lr", *metrics, *extra, "fitness", "time"]


def metric_columns(masks: bool = False) -> dict[str, str]:
    """results.csv metric column → key of the validator's metrics dict."""
    return {**METRIC_COLUMNS, **(MASK_COLUMNS if masks else {})}


class ResultsCSV:
    """Append-only ``results.csv``; on resume, rows after the resumed epoch are dropped.

    A failed write leaves the file as it was and raises an ``OSError`` naming it.
    """

    def __init__(
        self, path: str | Path, loss_names: Sequence[str], keep_until: int = -1, masks: bool = False
    ):
        self.path = Path(path)
        self.columns = csv_columns(loss_names, masks)
        rows = self.read(self.path) if keep_until >= 0 and self.path.is_file() else []
        rows = [r for r in rows if int(float(r["epoch"])) <= keep_until]
        text = io.StringIO(newline="")
        writer = csv.DictWriter(text, self.columns, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
        write_text_atomic(self.path, text.getvalue())

    def append(self, values: Mapping[str, float]) -> int:
        """Write one epoch's row (missing columns stay empty).

        Returns:
            The file's size before the row, for :meth:`truncate`.
        """
        row = {c: _fmt(values.get(c, "")) for c in self.columns}
        size = self.path.stat().st_size
        try:
            with self.path.open("a", newline="") as fh:
                csv.DictWriter(fh, self.columns).writerow(row)
        except OSError as err:
            self.truncate(size)
            raise write_error(self.path, err) from None
        return size

    def truncate(self, size: int) -> None:
        """Drop what was appended after ``size`` bytes (a row whose checkpoint failed)."""
        try:
            os.truncate(self.path, size)
        except OSError:
            pass  # the write error that brought us here is the one to report

    @staticmethod
    def read(path: str | Path) -> list[dict[str, str]]:
        """All rows of a results.csv."""
        with Path(path).open(newline="") as fh:
            return list(csv.DictReader(fh))


def _fmt(value: object) -> object:
    return f"{value:.6g}" if isinstance(value, float) else value


def progress(iterable: Iterable, total: int, enabled: bool) -> Iterable:
    """A tqdm bar (``enabled`` on the main process only) or the iterable itself."""
    if not enabled:
        return iterable
    return tqdm(iterable, total=total, bar_format="{l_bar}{bar:12}{r_bar}", dynamic_ncols=True)


def describe(epoch: int, epochs: int, loss_names: Sequence[str], mean_losses, n_inst: int) -> str:
    """The progress bar's description: ``epoch 3/30 box 1.23 cls 0.98 dfl 1.10 inst 57``."""
    parts = " ".join(f"{n} {v:.3f}" for n, v in zip(loss_names, mean_losses))
    return f"{epoch + 1}/{epochs} {parts} inst {n_inst}"


def metrics_line(metrics: Mapping[str, float]) -> str:
    """One summary line of validation metrics."""
    keys = [("P", "ul_precision"), ("R", "ul_recall"), ("mAP50", "map50"), ("mAP50-95", "map50_95")]
    if "mask_map50" in metrics:
        keys += [("mask mAP50", "mask_map50"), ("mask mAP50-95", "mask_map50_95")]
    return "  ".join(f"{label} {float(metrics.get(k, 0.0)):.4f}" for label, k in keys)
