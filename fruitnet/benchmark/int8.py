"""INT8 against FP32 for one exported model: the speed-up and the change of mAP.

Speed: median latency of alternating blocks of runs on a letterboxed 1280×720 frame
(:func:`fruitnet.benchmark.timing.time_side_by_side`), in ONNX Runtime or OpenVINO. Accuracy:
COCO-style mAP50 / mAP50-95 of both graphs from the project's validator (conf 0.001, IoU 0.7) on
a data YAML's val split.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path

import numpy as np
import torch

from fruitnet.benchmark.timing import frame_blob, time_side_by_side
from fruitnet.evaluation.validator import validate
from fruitnet.inference.onnx_runtime import OrtModule


def int8_report(
    fp32: str | Path,
    int8: str | Path,
    data: str | Path | None = None,
    runs: int = 30,
    threads: int | None = None,
    warmup: int = 5,
    runtime: str = "onnx",
) -> dict[str, float]:
    """Speed-up of an INT8 model over its FP32 source, and its mAP change on ``data``'s val set
    (module docstring; accuracy only with ``data``).

    Args:
        runtime: ``onnx`` (two ``.onnx`` files, ONNX Runtime) or ``openvino`` (two IRs).

    Returns:
        ``fp32_ms``, ``int8_ms`` (medians), ``fp32_p90_ms``, ``int8_p90_ms``, ``speedup``,
        ``threads``; with ``data`` also ``{fp32,int8}_{map50,map50_95,precision,recall}`` and
        ``map50_change_points``.
    """
    threads = threads or os.cpu_count() or 1
    if runtime == "onnx":
        load = OrtModule.from_path
    elif runtime == "openvino":
        from fruitnet.inference.openvino_runtime import OvModule

        load = OvModule.from_path
    else:
        raise ValueError(f"int8_report: unknown runtime {runtime!r}; use onnx or openvino")
    modules = {"fp32": load(fp32, threads), "int8": load(int8, threads)}
    meta = modules["fp32"].metadata
    h, w = int(meta["imgsz"][0]), int(meta["imgsz"][-1])
    batch = int(meta.get("batch", 1))
    x = torch.from_numpy(frame_blob((h, w), batch))
    times = time_side_by_side({k: functools.partial(m, x) for k, m in modules.items()}, runs,
                              warmup)  # fmt: skip
    out: dict[str, float] = {}
    for name, samples in times.items():
        out[f"{name}_ms"] = float(np.median(samples))
        out[f"{name}_p90_ms"] = float(np.percentile(samples, 90))
    out["speedup"] = out["fp32_ms"] / out["int8_ms"]
    out["threads"] = threads
    if data is not None:
        for name, module in modules.items():
            m = validate(module, data=str(data), imgsz=max(h, w), batch=batch)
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
