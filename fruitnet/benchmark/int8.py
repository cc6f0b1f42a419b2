"""INT8 against FP32 for one exported model: the speed-up and the change of mAP.

Speed: median latency of alternating blocks of runs on a letterboxed 1280×720 frame
(:func:`fruitnet.benchmark.timing.time_onnx_side_by_side`). Accuracy: COCO-style mAP50 /
mAP50-95 of both graphs from the project's validator (conf 0.001, IoU 0.7) on a data YAML's val
split.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from fruitnet.benchmark.timing import frame_blob, time_onnx_side_by_side
from fruitnet.evaluation.validator import validate
from fruitnet.export.metadata import read_metadata
from fruitnet.inference.onnx_runtime import OrtModule


def int8_report(
    fp32: str | Path,
    int8: str | Path,
    data: str | Path | None = None,
    runs: int = 30,
    threads: int | None = None,
    warmup: int = 5,
) -> dict[str, float]:
    """Speed-up of an INT8 model over its FP32 source, and its mAP change on ``data``'s val set
    (module docstring; accuracy only with ``data``).

    Returns:
        ``fp32_ms``, ``int8_ms`` (medians), ``fp32_p90_ms``, ``int8_p90_ms``, ``speedup``,
        ``threads``; with ``data`` also ``{fp32,int8}_{map50,map50_95,precision,recall}`` and
        ``map50_change_points``.
    """
    meta = read_metadata(fp32)
    h, w = int(meta["imgsz"][0]), int(meta["imgsz"][-1])
    batch = int(meta.get("batch", 1))
    threads = threads or os.cpu_count() or 1
    paths = {"fp32": Path(fp32), "int8": Path(int8)}
    times = time_onnx_side_by_side(paths, frame_blob((h, w), batch), runs, warmup, threads)
    out: dict[str, float] = {}
    for name, samples in times.items():
        out[f"{name}_ms"] = float(np.median(samples))
        out[f"{name}_p90_ms"] = float(np.percentile(samples, 90))
    out["speedup"] = out["fp32_ms"] / out["int8_ms"]
    out["threads"] = threads
    if data is not None:
        for name, path in paths.items():
            m = validate(OrtModule.from_path(path, threads), data=str(data), imgsz=max(h, w),
                         batch=batch)  # fmt: skip
            for key, metric in (
                ("map50", "map50"),
                ("map50_95", "map50_95"),
                ("precision", "ul_precision"),
                ("recall", "ul_recall"),
            ):
                out[f"{name}_{key}"] = float(m[metric])  # fmt: skip
        out["map50_change_points"] = 100 * (out["int8_map50"] - out["fp32_map50"])
    return out


def format_int8_report(report: dict[str, float], data: str | Path | None = None) -> str:
    """One line: the speed-up (and, with ``data``, the mAP50 change) of an :func:`int8_report`."""
    r = report
    line = (f"INT8 speed-up {r['speedup']:.2f}x ({r['fp32_ms']:.1f} -> {r['int8_ms']:.1f} ms "
            f"median, {r['threads']} threads)")  # fmt: skip
    if data is not None:
        line += (
            f"; mAP50 {r['fp32_map50']:.4f} -> {r['int8_map50']:.4f} "
            f"({r['map50_change_points']:+.2f} points) on the val split of {data}"
        )
    return line
