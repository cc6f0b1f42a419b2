"""Ablation tables in the papers' layout: Markdown and CSV, mean ± std over seeds.

Columns: variant, one ✓/× column per factor (or per named patch for groups), overall P, R, mAP50,
mAP50-95, per class P, R, mAP50 (when ``per_class``), then weights (MB), GFLOPs, params and FPS per
benchmarked runtime — Zhang et al., Sensors 2026, Table 2 / Zhuang et al., Horticulturae 2026
(YOLOv8s-ECC), Table 1. Trials run without training show only the complexity columns.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fruitnet.models.complexity import FLOPS_CONVENTION

METRICS = ("P", "R", "mAP50", "mAP50-95")
CLASS_METRICS = ("P", "R", "mAP50")


def _stats(values: list[float]) -> tuple[float, float] | None:
    values = [v for v in values if v is not None]
    if not values:
        return None
    return float(np.mean(values)), float(np.std(values, ddof=1)) if len(values) > 1 else 0.0


def aggregate(variants: Sequence[Any], results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per variant (in variant order) with ``(mean, std)`` per numeric column."""
    rows = []
    for variant in variants:
        mine = [r for r in results if r["variant"] == variant.name]
        if not mine:
            continue
        trained = [r for r in mine if r.get("status") == "done"]
        row: dict[str, Any] = {"variant": variant.name, "levels": variant.levels,
                               "seeds": [r["seed"] for r in trained]}  # fmt: skip
        for key in ("weight_mb", "gflops", "params"):
            row[key] = _stats([mine[0][key]])
        for metric in METRICS:
            row[metric] = _stats([r["overall"][metric] for r in trained])
        row["class_cols"] = []
        for name in trained[0]["per_class"] if trained else {}:
            for metric in CLASS_METRICS:
                key = f"{name} {metric}"
                row[key] = _stats([r["per_class"].get(name, {}).get(metric) for r in trained])
                row["class_cols"].append(key)
        runtimes = sorted({rt for r in trained for rt in r.get("speed", {})})
        for rt in runtimes:
            row[f"FPS ({rt})"] = _stats(
                [r["speed"][rt]["fps"] for r in trained if rt in r["speed"]]
            )
        rows.append(row)
    return rows


def _cell(value: Any, key: str) -> str:
    if value is None:
        return "–"
    mean, std = value
    if key == "params":
        return f"{int(mean):,}"
    digits = 1 if key.startswith("FPS") else (2 if key in ("weight_mb", "gflops") else 3)
    return f"{mean:.{digits}f}" + (f" ± {std:.{digits}f}" if std else "")


def columns(spec: dict[str, Any], rows: list[dict[str, Any]]) -> list[tuple[str, str]]:
    """(title, key) of every column, in table order."""
    cols = [("Network" if "factors" in spec else "Group", "variant")]
    if rows:
        cols += [(name, f"level:{name}") for name in rows[0]["levels"]]
    if any(row["seeds"] for row in rows):
        cols += [(m, m) for m in METRICS]
        if spec.get("per_class", True):
            class_cols = dict.fromkeys(k for row in rows for k in row["class_cols"])
            cols += [(k, k) for k in class_cols]
    cols += [("Weights (MB)", "weight_mb"), ("GFLOPs", "gflops"), ("Parameters", "params")]
    fps_cols = dict.fromkeys(k for row in rows for k in row if k.startswith("FPS"))
    return cols + [(k, k) for k in fps_cols]


def to_markdown(spec: dict[str, Any], rows: list[dict[str, Any]]) -> str:
    cols = columns(spec, rows)
    lines = ["| " + " | ".join(t for t, _ in cols) + " |", "|" + "---|" * len(cols)]
    for row in rows:
        cells = []
        for _, key in cols:
            if key == "variant":
                cells.append(row["variant"])
            elif key.startswith("level:"):
                cells.append(row["levels"][key[6:]])
            else:
                cells.append(_cell(row.get(key), key))
        lines.append("| " + " | ".join(cells) + " |")
    seeds = sorted({s for row in rows for s in row["seeds"]})
    bench = spec.get("benchmark") or {}
    train = spec.get("train") or {}
    note = [
        "",
        f"{spec['name']}: base {spec['model']['cfg']} scale {spec['model'].get('scale', '-')}; "
        f"{train.get('epochs', '?')} epochs at {train.get('imgsz', '?')}² "
        f"(batch {train.get('batch', '?')}), seeds {seeds or 'none (no training)'}"
        + ("; mean ± sample std over seeds" if len(seeds) > 1 else "")
        + ". "
        "P, R at the max-F1 confidence, mAP50 / mAP50-95 Ultralytics-style (validation set). "
        f"GFLOPs at {bench.get('imgsz', 640)}² ({FLOPS_CONVENTION}); weights = fp16 state dict "
        "(MB = 10^6 bytes); FPS = 1000 / (letterbox + inference + NMS) per 1280×720 frame, "
        f"batch 1, at {bench.get('imgsz', 640)}².",
    ]
    return "\n".join(lines + note) + "\n"


def _num(value: float) -> str:
    return str(int(value)) if float(value).is_integer() else f"{value:.6g}"


def write_tables(spec, variants, results, out: Path) -> tuple[Path, Path]:
    """Rewrite ``out/results.md`` and ``out/results.csv`` from the finished results."""
    rows = aggregate(variants, results)
    md = Path(out) / "results.md"
    md.write_text(to_markdown(spec, rows))
    path = Path(out) / "results.csv"
    cols = columns(spec, rows)
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        header = []
        for title, key in cols:
            header += (
                [title] if key == "variant" or key.startswith("level:") else [title, f"{title} std"]
            )
        writer.writerow(header + ["seeds"])
        for row in rows:
            line = []
            for _, key in cols:
                if key == "variant":
                    line.append(row["variant"])
                elif key.startswith("level:"):
                    line.append(row["levels"][key[6:]])
                else:
                    value = row.get(key)
                    line += ["", ""] if value is None else [_num(value[0]), _num(value[1])]
            writer.writerow(line + [" ".join(map(str, row["seeds"]))])
    return md, path
