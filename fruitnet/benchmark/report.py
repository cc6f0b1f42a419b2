"""Benchmark tables: the Markdown table (with the conventions it uses) and the CSV of all fields."""

from __future__ import annotations

import csv
from dataclasses import asdict
from pathlib import Path

import numpy as np

from fruitnet.benchmark.speed import BenchResult
from fruitnet.models.complexity import FLOPS_CONVENTION

MD_COLUMNS = (
    ("Model", "model"), ("Runtime", "runtime"), ("Params", "params"), ("GFLOPs", "gflops"),
    ("Weights (MB)", "weight_mb"), ("Threads", "threads"), ("Pre (ms)", "pre_ms"),
    ("Inference median (ms)", "infer_ms"), ("Inference p90 (ms)", "infer_p90_ms"),
    ("NMS (ms)", "post_ms"), ("Total (ms)", "total_ms"), ("FPS", "fps"),
    ("FPS (inference)", "fps_infer"),
)  # fmt: skip
#: Shown after "NMS (ms)" when any row is a mask model.
MASK_COLUMNS = (("Masks (ms)", "mask_ms"), ("Instances", "masks"))


def _columns(rows: list[BenchResult]) -> tuple[tuple[str, str], ...]:
    if not any(r.mask_count for r in rows):
        return MD_COLUMNS
    at = [key for _, key in MD_COLUMNS].index("post_ms") + 1
    return MD_COLUMNS[:at] + MASK_COLUMNS + MD_COLUMNS[at:]


def to_markdown(rows: list[BenchResult], source_hw: tuple[int, int] = (720, 1280)) -> str:
    """A Markdown table plus the conventions it uses (mask columns only with a mask model)."""
    columns = _columns(rows)
    lines = [
        "| " + " | ".join(title for title, _ in columns) + " |",
        "|" + "---|" * len(columns),
    ]
    for row in rows:
        values = asdict(row)
        cells = [f"{values[key]:,}" if key == "params" else str(values[key]) for _, key in columns]
        lines.append("| " + " | ".join(cells) + " |")
    masks = ""
    if columns is not MD_COLUMNS:
        masks = (" Masks = assembly of the kept detections' masks at the frame's size "
                 "(coefficients @ prototypes, crop, threshold; visible and amodal), Instances = "
                 "detections per image it assembled; included in Total.")  # fmt: skip
    if rows:
        r = rows[0]
        lines += [
            "",
            f"Input {r.imgsz}×{r.imgsz}, batch {r.batch}, times per image: pre-process = letterbox "
            f"+ normalise of a {source_hw[1]}×{source_hw[0]} frame; inference median and p90 over "
            f"{r.runs} runs after warm-up; NMS = non_max_suppression + scale_boxes. FPS = 1000 / "
            f"total. GFLOPs: {FLOPS_CONVENTION}, unfused. Weights: fp16 state dict as saved "
            f"(MB = 10^6 bytes).{masks}",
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


def latency_table(samples: dict[str, np.ndarray], header: str = "") -> str:
    """Median, p90 and mean latency (ms) and the median's FPS per model, as a Markdown table."""
    lines = [header, ""] if header else []
    lines += ["| model | median (ms) | p90 (ms) | mean (ms) | FPS (median) |",
              "|---|---|---|---|---|"]  # fmt: skip
    for name, s in samples.items():
        med = float(np.median(s))
        lines.append(f"| {name} | {med:.2f} | {np.percentile(s, 90):.2f} | {s.mean():.2f} | "
                     f"{1000 / med:.1f} |")  # fmt: skip
    return "\n".join(lines) + "\n"
