"""Speed and size benchmark of detectors, side by side: torch eager and ONNX Runtime.

For each model (a config → random init, or a fruitnet checkpoint) and runtime the benchmark
reports parameters, GFLOPs (:data:`fruitnet.engine.complexity.FLOPS_CONVENTION`, unfused, at
``imgsz``), the size of the fp16 state dict as ``torch.save`` writes it (MB = 10^6 bytes), and per
image: pre-process (the predictor's letterbox + normalise of a real-size ``source_hw`` image,
default 1280×720), inference (median and p90 over ``runs`` timed runs after ``warmup``), post
(NMS at ``conf``/``iou`` + ``scale_boxes``) and the resulting FPS. Torch runs the fused model in
eval mode under ``no_grad``; ONNX Runtime a static-shape export with full graph optimisation; both
with the same ``threads``.
"""

from __future__ import annotations

import contextlib
import copy
import csv
import functools
import os
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from fruitnet.engine.complexity import FLOPS_CONVENTION, profile
from fruitnet.engine.postprocess import non_max_suppression, scale_boxes

RUNTIMES = ("torch", "onnx")


@dataclass
class BenchResult:
    """One (model, runtime) row. Times are milliseconds per image."""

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


def weight_size_mb(model: torch.nn.Module) -> float:
    """Size in MB (10^6 bytes) of the model's fp16 state dict saved with ``torch.save``."""
    state = {k: v.half() if v.is_floating_point() else v for k, v in model.state_dict().items()}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "weights.pt"
        torch.save(state, path)
        return path.stat().st_size / 1e6


def sample_frame(source_hw: tuple[int, int] = (720, 1280), seed: int = 0) -> np.ndarray:
    """A real-size BGR frame (a synthetic orchard scene stretched to ``source_hw``)."""
    import cv2

    from fruitnet.data.synthetic import render_scene

    rgb, _, _ = render_scene(seed, imgsz=max(source_hw) // 2)
    return cv2.resize(rgb[..., ::-1], (source_hw[1], source_hw[0]), interpolation=cv2.INTER_LINEAR)


def frame_blob(hw: int | tuple[int, int], batch: int = 1) -> np.ndarray:
    """:func:`sample_frame` letterboxed to ``hw`` as the float32 ``[batch, 3, H, W]`` network
    input in ``[0, 1]`` (RGB), for timing exported models directly."""
    from fruitnet.data.letterbox import letterbox

    h, w = (hw, hw) if isinstance(hw, int) else hw
    boxed = letterbox(np.ascontiguousarray(sample_frame()[..., ::-1]), (h, w))[0]
    blob = boxed.transpose(2, 0, 1)[None].astype(np.float32) / 255
    return np.ascontiguousarray(np.repeat(blob, batch, 0))


def _timed(fn, runs: int, warmup: int) -> np.ndarray:
    for _ in range(warmup):
        fn()
    out = np.empty(runs)
    for i in range(runs):
        t = time.perf_counter()
        fn()
        out[i] = (time.perf_counter() - t) * 1000
    return out


def time_side_by_side(
    fns: dict[str, Callable[[], Any]], runs: int, warmup: int, block: int = 10
) -> dict[str, np.ndarray]:
    """Time several callables in alternating blocks, so load drift hits all of them alike.

    Each takes turns for ``block`` runs (the order reversed every round; the first call after a
    switch is untimed): single-run alternation would let one runtime's still-spinning worker
    threads compete with the next.

    Returns:
        Milliseconds per call, per name (``runs`` samples each).
    """
    samples: dict[str, list[float]] = {name: [] for name in fns}
    names = list(fns)
    for name in names:
        for _ in range(warmup):
            fns[name]()
    for i in range(max(1, -(-runs // block))):
        for name in names if i % 2 == 0 else names[::-1]:
            fns[name]()
            for _ in range(min(block, runs - len(samples[name]))):
                t = time.perf_counter()
                fns[name]()
                samples[name].append((time.perf_counter() - t) * 1000)
    return {name: np.array(v) for name, v in samples.items()}


def time_onnx_side_by_side(
    paths: dict[str, Path], blob: np.ndarray, runs: int, warmup: int, threads: int, block: int = 10
) -> dict[str, np.ndarray]:
    """:func:`time_side_by_side` of ONNX models on the same input, every session with the same
    options (:func:`fruitnet.deploy.onnx_detector.session_options`)."""
    import onnxruntime as ort

    from fruitnet.deploy.onnx_detector import session_options

    fns = {}
    for name, path in paths.items():
        session = ort.InferenceSession(str(path), sess_options=session_options(threads),
                                       providers=["CPUExecutionProvider"])  # fmt: skip
        fns[name] = functools.partial(session.run, None, {session.get_inputs()[0].name: blob})
    return time_side_by_side(fns, runs, warmup, block)


def _pre_post(predictor, model_fn, image: np.ndarray, batch: int, runs: int):
    """(pre ms, network input, post ms) per image for one predictor-like object."""
    rgb = predictor._to_rgb(image, True)  # BGR → RGB, as predict() does
    pre = _timed(
        lambda: predictor.preprocess([predictor._to_rgb(image, True)]), max(runs // 2, 5), 2
    )
    x, ratio_pads = predictor.preprocess([rgb] * batch)
    pred = model_fn(x)

    def post() -> None:
        dets = non_max_suppression(
            pred.float(), predictor.output_format, predictor.conf, predictor.iou, predictor.max_det
        )
        for det, rp in zip(dets, ratio_pads):
            scale_boxes(det[:, :4], rgb.shape[:2], ratio_pad=rp)

    post_ms = _timed(post, max(runs // 2, 5), 2) / batch
    return float(np.median(pre)), x, float(np.median(post_ms))


def _row(name, runtime, imgsz, batch, threads, info, pre, infer, post, runs) -> BenchResult:
    med = float(np.median(infer))
    total = pre + med + post
    return BenchResult(
        name, runtime, imgsz, batch, threads, int(info["params"]), round(info["gflops"], 2),
        round(info["weight_mb"], 2), round(pre, 2), round(med, 2),
        round(float(np.percentile(infer, 90)), 2), round(post, 2), round(total, 2),
        round(1000 / total, 1), round(1000 / med, 1), runs,
    )  # fmt: skip


def _label(source: str | Path) -> str:
    """``yolov8n.yaml``; ``runs/train/exp/weights/best.pt`` → ``exp/best.pt``."""
    path = Path(str(source))
    if path.parent.name == "weights" and path.parent.parent.name:
        return f"{path.parent.parent.name}/{path.name}"
    return path.name


@contextlib.contextmanager
def _torch_threads(threads: int):
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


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
    conf: float = 0.25,
    iou: float = 0.7,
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
        One row per (model, runtime), models in order, runtimes in ``runtimes`` order.
    """
    from fruitnet.deploy.onnx_detector import OnnxDetector
    from fruitnet.engine.export import export_onnx, load_model
    from fruitnet.engine.predictor import Predictor

    bad = [r for r in runtimes if r not in RUNTIMES]
    if bad:
        raise ValueError(f"unknown runtime {bad[0]!r}; choose from {', '.join(RUNTIMES)}")
    threads = int(threads or os.cpu_count() or 1)
    image = sample_frame() if image is None else image
    labels = list(names) if names is not None else [_label(s) for s in sources]
    if len(set(labels)) != len(labels):
        raise ValueError(f"benchmark: duplicate model names {labels}; pass distinct names")
    models, infos = {}, {}
    for label, source in zip(labels, sources):
        model = load_model(source, nc=nc).model.float().eval()
        models[label] = model
        infos[label] = {**profile(model, imgsz), "weight_mb": weight_size_mb(model)}
    rows: dict[tuple[str, str], BenchResult] = {}
    with tempfile.TemporaryDirectory() as tmp, _torch_threads(threads), torch.no_grad():
        for runtime in runtimes:
            fns, pre_post = {}, {}
            for i, (label, model) in enumerate(models.items()):
                if runtime == "torch":
                    runner = Predictor(copy.deepcopy(model).fuse(), imgsz, "cpu", conf, iou)
                else:
                    path = export_onnx(copy.deepcopy(model), Path(tmp) / f"m{i}.onnx",
                                       imgsz=imgsz, batch=batch)  # fmt: skip
                    runner = OnnxDetector(path, conf=conf, iou=iou, threads=threads)
                pre, x, post = _pre_post(runner, runner.model, image, batch, runs)
                fns[label], pre_post[label] = functools.partial(runner.model, x), (pre, post)
            samples = time_side_by_side(fns, runs, warmup)
            for label in models:
                pre, post = pre_post[label]
                rows[label, runtime] = _row(label, runtime, imgsz, batch, threads, infos[label],
                                            pre, samples[label] / batch, post, runs)  # fmt: skip
    return [rows[label, runtime] for label in models for runtime in runtimes]


def benchmark_model(source: str | Path, *, name: str | None = None, **kwargs: Any):
    """:func:`benchmark_models` of one model (``name``: its row label)."""
    return benchmark_models([source], names=[name] if name else None, **kwargs)


MD_COLUMNS = (
    ("Model", "model"), ("Runtime", "runtime"), ("Params", "params"), ("GFLOPs", "gflops"),
    ("Weights (MB)", "weight_mb"), ("Threads", "threads"), ("Pre (ms)", "pre_ms"),
    ("Inference median (ms)", "infer_ms"), ("Inference p90 (ms)", "infer_p90_ms"),
    ("NMS (ms)", "post_ms"), ("Total (ms)", "total_ms"), ("FPS", "fps"),
    ("FPS (inference)", "fps_infer"),
)  # fmt: skip


def to_markdown(rows: list[BenchResult], source_hw: tuple[int, int] = (720, 1280)) -> str:
    """A Markdown table plus the conventions it uses."""
    lines = [
        "| " + " | ".join(title for title, _ in MD_COLUMNS) + " |",
        "|" + "---|" * len(MD_COLUMNS),
    ]
    for row in rows:
        values = asdict(row)
        cells = [
            f"{values[key]:,}" if key == "params" else str(values[key]) for _, key in MD_COLUMNS
        ]
        lines.append("| " + " | ".join(cells) + " |")
    if rows:
        r = rows[0]
        lines += [
            "",
            f"Input {r.imgsz}×{r.imgsz}, batch {r.batch}, times per image: pre-process = letterbox "
            f"+ normalise of a {source_hw[1]}×{source_hw[0]} frame; inference median and p90 over "
            f"{r.runs} runs after warm-up; NMS = non_max_suppression + scale_boxes. FPS = 1000 / "
            f"total. GFLOPs: {FLOPS_CONVENTION}, unfused. Weights: fp16 state dict as saved "
            "(MB = 10^6 bytes).",
        ]
    return "\n".join(lines) + "\n"


def write_csv(rows: list[BenchResult], path: str | Path) -> Path:
    """All fields of every row as CSV."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(BenchResult.__dataclass_fields__))
        writer.writeheader()
        writer.writerows(asdict(r) for r in rows)
    return path
