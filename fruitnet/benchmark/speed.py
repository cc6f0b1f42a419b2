"""Speed and size benchmark of detectors, side by side: torch eager and ONNX Runtime.

For each model (a config → random init, or a fruitnet checkpoint) and runtime the benchmark
reports parameters, GFLOPs (:data:`fruitnet.models.complexity.FLOPS_CONVENTION`, unfused, at
``imgsz``), the size of the fp16 state dict as ``torch.save`` writes it (MB = 10^6 bytes), and per
image: pre-process (the predictor's letterbox + normalise of a real-size ``source_hw`` image,
default 1280×720), inference (median and p90 over ``runs`` timed runs after ``warmup``), post
(NMS at ``conf``/``iou`` + ``scale_boxes``), for a mask model (``head.mask_count`` > 0) the mask
assembly on its own (:meth:`~fruitnet.inference.predictor.Predictor.assemble_masks` of the kept
detections at the source frame's size; ``masks`` says how many instances, visible and amodal
masks counted once per instance) and the resulting FPS. Torch runs the fused model in
eval mode under ``no_grad``; ONNX Runtime a static-shape export with full graph optimisation; both
with the same ``threads``.
"""

from __future__ import annotations

import copy
import functools
import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from fruitnet.benchmark.timing import sample_frame, time_side_by_side, timed
from fruitnet.config import check_imgsz, check_thresholds
from fruitnet.data.letterbox import scale_boxes
from fruitnet.device import torch_threads
from fruitnet.errors import ConfigError
from fruitnet.export.onnx_export import export_onnx
from fruitnet.inference.onnx_runtime import OnnxDetector
from fruitnet.inference.predictor import Predictor
from fruitnet.models.checkpoint import load_model
from fruitnet.models.complexity import profile, weight_size_mb

RUNTIMES = ("torch", "onnx")


@dataclass
class BenchResult:
    """One (model, runtime) row. Times are milliseconds per image; ``mask_count`` is the head's
    masks per instance (0: a box model, whose ``mask_ms`` and ``masks`` stay 0)."""

    model: str
    runtime: str
    imgsz: int
    batch: int
    threads: int
    params: int
    gflops: float
    weight_mb: float
    pre_ms: float
    infer_ms: float
    infer_p90_ms: float
    post_ms: float
    total_ms: float
    fps: float
    fps_infer: float
    runs: int
    mask_count: int = 0
    mask_ms: float = 0.0
    masks: float = 0.0


def _pre_post(predictor, model_fn, image: np.ndarray, batch: int, runs: int):
    """(pre ms, network input, post ms, mask ms, instances) per image for one predictor-like
    object (mask ms and instances 0 for a box model)."""
    rgb = predictor._to_rgb(image, True)  # BGR → RGB, as predict() does
    pre = timed(
        lambda: predictor.preprocess([predictor._to_rgb(image, True)]), max(runs // 2, 5), 2
    )
    x, ratio_pads = predictor.preprocess([rgb] * batch)
    pred = model_fn(x)

    def post() -> None:
        dets = predictor.postprocess(pred)
        for det, rp in zip(dets, ratio_pads):
            scale_boxes(det[:, :4], rgb.shape[:2], ratio_pad=rp)

    post_ms = timed(post, max(runs // 2, 5), 2) / batch
    mask_ms, instances = 0.0, 0.0
    if predictor.mask_count:
        dets, protos = predictor.postprocess(pred), predictor.protos(pred)

        def assemble() -> None:
            for b, (det, rp) in enumerate(zip(dets, ratio_pads)):
                predictor.assemble_masks(det.cpu(), protos[b].cpu(), rgb.shape[:2], rp)

        mask_ms = float(np.median(timed(assemble, max(runs // 2, 5), 2) / batch))
        instances = sum(len(d) for d in dets) / batch
    return float(np.median(pre)), x, float(np.median(post_ms)), mask_ms, instances


def _row(name, runtime, imgsz, batch, threads, info, pre, infer, post, runs,
         mask=(0, 0.0, 0.0)) -> BenchResult:  # fmt: skip
    med = float(np.median(infer))
    total = pre + med + post + mask[1]
    return BenchResult(
        name, runtime, imgsz, batch, threads, int(info["params"]), round(info["gflops"], 2),
        round(info["weight_mb"], 2), round(pre, 2), round(med, 2),
        round(float(np.percentile(infer, 90)), 2), round(post, 2), round(total, 2),
        round(1000 / total, 1), round(1000 / med, 1), runs, mask[0], round(mask[1], 2),
        round(mask[2], 1),
    )  # fmt: skip


def _label(source: str | Path) -> str:
    """``yolov8n.yaml``; ``runs/train/exp/weights/best.pt`` → ``exp/best.pt``."""
    path = Path(str(source))
    if path.parent.name == "weights" and path.parent.parent.name:
        return f"{path.parent.parent.name}/{path.name}"
    return path.name


def benchmark_models(
    sources: Sequence[str | Path],
    *,
    imgsz: int = 640,
    batch: int = 1,
    runtimes: tuple[str, ...] = RUNTIMES,
    runs: int = 50,
    warmup: int = 10,
    nc: int | None = None,
    threads: int | None = None,
    conf: float | None = None,
    iou: float | None = None,
    image: np.ndarray | None = None,
    names: Sequence[str] | None = None,
) -> list[BenchResult]:
    """Benchmark models side by side in each of ``runtimes`` (see module docstring).

    All models of one runtime are loaded together and their inference is timed in alternating
    blocks (:func:`time_side_by_side`), so a change of machine load cannot favour one of them.

    Args:
        sources: Model YAMLs (random init) or fruitnet checkpoints.
        imgsz: Square network input.
        batch: Images per inference call (times are reported per image).
        runtimes: Any of ``"torch"``, ``"onnx"``.
        runs: Timed inference runs per model.
        warmup: Untimed runs first.
        nc: Classes for a config.
        threads: Compute threads for both runtimes (default: all cores).
        conf: Score threshold of the post-process.
        iou: NMS IoU threshold.
        image: BGR test frame (default :func:`sample_frame`, 1280×720).
        names: Row labels (default: the sources' file names).

    Returns:
        One row per (model, runtime), models in order, runtimes in ``runtimes`` order; ``imgsz``
        rounded up to the largest model stride (a notice on stderr when it changes).

    Raises:
        ConfigError: ``imgsz`` not an integer in ``[1, 8192]``; ``runs``, ``batch`` or
            ``threads`` below 1, ``warmup`` below 0; ``conf`` / ``iou`` not in ``[0, 1]`` (all
            checked before any model is read).
        ValueError: An unknown runtime, or duplicate row labels.
    """
    bad = [r for r in runtimes if r not in RUNTIMES]
    if bad:
        raise ValueError(f"unknown runtime {bad[0]!r}; choose from {', '.join(RUNTIMES)}")
    check_imgsz(imgsz, 1, "imgsz")
    for name, value, least in (("runs", runs, 1), ("batch", batch, 1), ("warmup", warmup, 0),
                               ("threads", 1 if threads is None else threads, 1)):  # fmt: skip
        if isinstance(value, bool) or not isinstance(value, int) or value < least:
            what = "a positive integer" if least else "an integer >= 0"
            raise ConfigError(f"{name} must be {what}, got {value!r}")
    check_thresholds("benchmark", conf=conf, iou=iou)
    threads = int(threads or os.cpu_count() or 1)
    image = sample_frame() if image is None else image
    labels = list(names) if names is not None else [_label(s) for s in sources]
    if len(set(labels)) != len(labels):
        raise ValueError(f"benchmark: duplicate model names {labels}; pass distinct names")
    models, infos = {}, {}
    for label, source in zip(labels, sources):
        model = load_model(source, nc=nc).model.float().eval()
        models[label] = model
    # one size for every model and runtime: rounded up to the largest stride among them
    imgsz = check_imgsz(imgsz, max(int(m.stride.max()) for m in models.values()), "imgsz")
    for label, model in models.items():
        infos[label] = {**profile(model, imgsz), "weight_mb": weight_size_mb(model)}
    rows: dict[tuple[str, str], BenchResult] = {}
    with tempfile.TemporaryDirectory() as tmp, torch_threads(threads), torch.no_grad():
        for runtime in runtimes:
            fns, pre_post = {}, {}
            for i, (label, model) in enumerate(models.items()):
                if runtime == "torch":
                    runner = Predictor(copy.deepcopy(model).fuse(), imgsz, "cpu", conf, iou)
                else:
                    path = export_onnx(copy.deepcopy(model), Path(tmp) / f"m{i}.onnx",
                                       imgsz=imgsz, batch=batch)  # fmt: skip
                    runner = OnnxDetector(path, conf=conf, iou=iou, threads=threads)
                pre, x, post, mask_ms, n = _pre_post(runner, runner.model, image, batch, runs)
                fns[label] = functools.partial(runner.model, x)
                pre_post[label] = (pre, post, (runner.mask_count, mask_ms, n))
            samples = time_side_by_side(fns, runs, warmup)
            for label in models:
                pre, post, mask = pre_post[label]
                rows[label, runtime] = _row(label, runtime, imgsz, batch, threads, infos[label],
                                            pre, samples[label] / batch, post, runs,
                                            mask)  # fmt: skip
    return [rows[label, runtime] for label in models for runtime in runtimes]


def benchmark_model(source: str | Path, *, name: str | None = None, **kwargs: Any):
    """:func:`benchmark_models` of one model (``name``: its row label)."""
    return benchmark_models([source], names=[name] if name else None, **kwargs)
