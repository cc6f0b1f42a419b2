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
eval mode under ``no_grad``; ONNX Runtime a static-shape export with full graph optimisation;
OpenVINO the IR converted from that export (:mod:`fruitnet.export.openvino_export`), compiled in
latency mode; all with the same ``threads``.

Runtimes (:data:`RUNTIME_BUILDERS`, name → the function that builds its runner): ``torch``
(fused, fp32), ``torch-cl`` (channels-last), ``torch-bf16`` / ``torch-bf16-cl`` (bf16 autocast,
:mod:`fruitnet.precision`: fast only with native bf16), ``torch-compile`` (``torch.compile``; the
warm-up pays the compile), ``onnx``, ``onnx-int8`` (QDQ,
:func:`fruitnet.export.quantize.quantize_int8`), ``openvino`` (f32), ``openvino-bf16`` (the bf16
inference hint; f32 where the CPU has no native bf16) and ``openvino-int8`` (NNCF). The INT8
runtimes calibrate on ``calib`` (a folder of images), by default on ``calib_images`` synthetic
orchard frames (:func:`sample_frame` with other seeds); their rows measure speed, not accuracy.
"""

from __future__ import annotations

import copy
import functools
import os
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
import torch.nn as nn

from fruitnet.benchmark.timing import sample_frame, time_side_by_side, timed
from fruitnet.config import check_imgsz, check_thresholds
from fruitnet.data.letterbox import scale_boxes
from fruitnet.device import torch_threads
from fruitnet.errors import ConfigError
from fruitnet.export.onnx_export import export_onnx
from fruitnet.export.openvino_export import onnx_to_openvino
from fruitnet.export.quantize import quantize_int8
from fruitnet.inference.onnx_runtime import OnnxDetector
from fruitnet.inference.openvino_runtime import OpenVinoDetector
from fruitnet.inference.predictor import Predictor
from fruitnet.models.checkpoint import load_model
from fruitnet.models.complexity import profile, weight_size_mb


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


@dataclass
class BuildContext:
    """What a runtime builder needs besides the model: the benchmark's settings, a scratch
    folder, and the exports and calibration frames already made (shared between runtimes)."""

    imgsz: int
    batch: int
    threads: int
    conf: float | None
    iou: float | None
    tmp: Path
    calib: Path | None = None
    calib_images: int = 16
    _onnx: dict[str, Path] = field(default_factory=dict)

    def onnx(self, label: str, model: nn.Module) -> Path:
        """The model's float32 static-shape ONNX export (made once per model)."""
        if label not in self._onnx:
            path = self.tmp / f"m{len(self._onnx)}.onnx"
            self._onnx[label] = export_onnx(copy.deepcopy(model), path, imgsz=self.imgsz,
                                            batch=self.batch)  # fmt: skip
        return self._onnx[label]

    def calibration(self) -> Path:
        """``calib``, else a folder of :attr:`calib_images` synthetic frames (made once)."""
        if self.calib is None:
            self.calib = self.tmp / "calib"
            self.calib.mkdir()
            for seed in range(1, self.calib_images + 1):  # seed 0 is the timed frame
                cv2.imwrite(str(self.calib / f"{seed:03d}.png"), sample_frame(seed=seed))
        return self.calib


Builder = Callable[[str, nn.Module, BuildContext], Any]


def _torch(label: str, model: nn.Module, ctx: BuildContext, **options: bool) -> Predictor:
    return Predictor(copy.deepcopy(model).fuse(), ctx.imgsz, "cpu", ctx.conf, ctx.iou, **options)


def _onnx(label: str, model: nn.Module, ctx: BuildContext, int8: bool = False) -> OnnxDetector:
    path = ctx.onnx(label, model)
    if int8:
        path = quantize_int8(path, path.with_name(path.stem + "_int8.onnx"), ctx.calibration(),
                             n_images=ctx.calib_images)  # fmt: skip
    return OnnxDetector(path, conf=ctx.conf, iou=ctx.iou, threads=ctx.threads)


def _openvino(label: str, model: nn.Module, ctx: BuildContext,
              precision: str = "f32") -> OpenVinoDetector:  # fmt: skip
    path = ctx.onnx(label, model)
    calib = ctx.calibration() if precision == "int8" else None
    xml = onnx_to_openvino(path, path.with_name(f"{path.stem}_{precision}.xml"),
                           precision=precision, calib=calib,
                           calib_images=ctx.calib_images)  # fmt: skip
    return OpenVinoDetector(xml, conf=ctx.conf, iou=ctx.iou, threads=ctx.threads)


#: Runtime name → ``builder(label, model, ctx)``, which returns a predictor-like runner
#: (``preprocess``/``postprocess``/``mask_count`` of :class:`Predictor`, ``model(x)`` timed).
RUNTIME_BUILDERS: dict[str, Builder] = {
    "torch": _torch,
    "torch-cl": functools.partial(_torch, channels_last=True),
    "torch-bf16": functools.partial(_torch, half=True),
    "torch-bf16-cl": functools.partial(_torch, half=True, channels_last=True),
    "torch-compile": functools.partial(_torch, compile=True),
    "onnx": _onnx,
    "onnx-int8": functools.partial(_onnx, int8=True),
    "openvino": _openvino,
    "openvino-bf16": functools.partial(_openvino, precision="bf16"),
    "openvino-int8": functools.partial(_openvino, precision="int8"),
}
RUNTIMES = tuple(RUNTIME_BUILDERS)
#: What :func:`benchmark_models` and ``fruitnet benchmark`` time when no runtime is named.
DEFAULT_RUNTIMES = ("torch", "onnx")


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
    runtimes: tuple[str, ...] = DEFAULT_RUNTIMES,
    runs: int = 50,
    warmup: int = 10,
    nc: int | None = None,
    threads: int | None = None,
    conf: float | None = None,
    iou: float | None = None,
    image: np.ndarray | None = None,
    names: Sequence[str] | None = None,
    calib: str | Path | None = None,
    calib_images: int = 16,
) -> list[BenchResult]:
    """Benchmark models side by side in each of ``runtimes`` (see module docstring).

    All models of one runtime are loaded together and their inference is timed in alternating
    blocks (:func:`time_side_by_side`), so a change of machine load cannot favour one of them.

    Args:
        sources: Model YAMLs (random init) or fruitnet checkpoints.
        imgsz: Square network input.
        batch: Images per inference call (times are reported per image).
        runtimes: Any of :data:`RUNTIMES` (module docstring).
        runs: Timed inference runs per model.
        warmup: Untimed runs first.
        nc: Classes for a config.
        threads: Compute threads for both runtimes (default: all cores).
        conf: Score threshold of the post-process.
        iou: NMS IoU threshold.
        image: BGR test frame (default :func:`sample_frame`, 1280×720).
        names: Row labels (default: the sources' file names).
        calib: Calibration image folder of the INT8 runtimes (default: synthetic frames).
        calib_images: Calibration images the INT8 runtimes use.

    Returns:
        One row per (model, runtime), models in order, runtimes in ``runtimes`` order; ``imgsz``
        rounded up to the largest model stride (a notice on stderr when it changes).

    Raises:
        ConfigError: ``imgsz`` not an integer in ``[1, 8192]``; ``runs``, ``batch``,
            ``threads`` or ``calib_images`` below 1, ``warmup`` below 0; ``conf`` / ``iou`` not
            in ``[0, 1]``; ``calib`` not a folder (all checked before any model is read).
        ValueError: An unknown runtime, or duplicate row labels.
    """
    bad = [r for r in runtimes if r not in RUNTIMES]
    if bad:
        raise ValueError(f"unknown runtime {bad[0]!r}; choose from {', '.join(RUNTIMES)}")
    check_imgsz(imgsz, 1, "imgsz")
    for name, value, least in (("runs", runs, 1), ("batch", batch, 1), ("warmup", warmup, 0),
                               ("threads", 1 if threads is None else threads, 1),
                               ("calib_images", calib_images, 1)):  # fmt: skip
        if isinstance(value, bool) or not isinstance(value, int) or value < least:
            what = "a positive integer" if least else "an integer >= 0"
            raise ConfigError(f"{name} must be {what}, got {value!r}")
    check_thresholds("benchmark", conf=conf, iou=iou)
    if calib is not None and any(r.endswith("-int8") for r in runtimes):
        if not Path(calib).is_dir():
            raise ConfigError(f"calib {calib}: not a folder of calibration images")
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
        ctx = BuildContext(imgsz, batch, threads, conf, iou, Path(tmp),
                           Path(calib) if calib is not None else None, calib_images)  # fmt: skip
        for runtime in runtimes:
            fns, pre_post = {}, {}
            for label, model in models.items():
                runner = RUNTIME_BUILDERS[runtime](label, model, ctx)
                pre, x, post, mask_ms, n = _pre_post(runner, runner.run_model, image, batch, runs)
                fns[label] = functools.partial(runner.run_model, x)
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
