"""What the benchmark scripts share: one-core runs and how a report is printed and saved.

The scripts run as ``python benchmarks/<name>.py``, so this folder is on ``sys.path`` and they
``import common``. Timing itself is fruitnet's (:mod:`fruitnet.benchmark.timing`), so every table
uses the same warm-up and side-by-side alternation.
"""

from __future__ import annotations

import os
from pathlib import Path


def one_core_environment() -> None:
    """Call before numpy loads: its BLAS (OpenMP, OpenBLAS, MKL) must not spawn threads."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")


def single_core() -> None:
    """OpenCV and torch on one thread: per-fruit timings comparable across machines."""
    import cv2
    import torch

    cv2.setNumThreads(1)
    torch.set_num_threads(1)


def publish(text: str, md: Path | None = None) -> int:
    """Print a report, also write it to ``md`` when given; the script's exit status (0)."""
    text = text if text.endswith("\n") else text + "\n"
    print(text, end="")
    if md is not None:
        Path(md).write_text(text)
    return 0
