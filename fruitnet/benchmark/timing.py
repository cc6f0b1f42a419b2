"""Timing: repeated runs, side-by-side alternation of several models, and the test frame.

All latency numbers fruitnet reports come from these functions, so every table uses the same
warm-up, the same alternation (models take turns in blocks, so machine-load drift hits all of
them alike) and the same input: a synthetic orchard frame at 1280×720, letterboxed like a
predictor does.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from fruitnet.data.letterbox import letterbox
from fruitnet.data.synthetic import render_scene
from fruitnet.inference.onnx_runtime import ort_session


def sample_frame(source_hw: tuple[int, int] = (720, 1280), seed: int = 0) -> np.ndarray:
    """A real-size BGR frame (a synthetic orchard scene stretched to ``source_hw``)."""
    rgb, _, _ = render_scene(seed, imgsz=max(source_hw) // 2)
    return cv2.resize(rgb[..., ::-1], (source_hw[1], source_hw[0]), interpolation=cv2.INTER_LINEAR)


def frame_blob(hw: int | tuple[int, int], batch: int = 1) -> np.ndarray:
    """:func:`sample_frame` letterboxed to ``hw`` as the float32 ``[batch, 3, H, W]`` network
    input in ``[0, 1]`` (RGB), for timing exported models directly."""
    h, w = (hw, hw) if isinstance(hw, int) else hw
    boxed = letterbox(np.ascontiguousarray(sample_frame()[..., ::-1]), (h, w))[0]
    blob = boxed.transpose(2, 0, 1)[None].astype(np.float32) / 255
    return np.ascontiguousarray(np.repeat(blob, batch, 0))


def timed(fn, runs: int, warmup: int) -> np.ndarray:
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
    options (:func:`fruitnet.inference.onnx_runtime.ort_session`)."""
    fns = {}
    for name, path in paths.items():
        session = ort_session(path, threads)
        fns[name] = functools.partial(session.run, None, {session.get_inputs()[0].name: blob})
    return time_side_by_side(fns, runs, warmup, block)
