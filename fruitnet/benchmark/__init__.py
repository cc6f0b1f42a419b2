"""Benchmarks of detectors: params, GFLOPs, weight size and latency, timed side by side.

Example:
    >>> from fruitnet.benchmark import benchmark_models, to_markdown
    >>> print(to_markdown(benchmark_models(["yolov8n.yaml"], nc=1)))  # doctest: +SKIP
"""

from fruitnet.benchmark.report import to_markdown, write_csv
from fruitnet.benchmark.speed import BenchResult, benchmark_models

__all__ = ["BenchResult", "benchmark_models", "to_markdown", "write_csv"]
