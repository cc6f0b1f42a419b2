"""Ablation tables in the papers' layout, with statistics over seeds: Markdown and CSV.

Columns: variant, one ✓/× column per factor (or per named patch for groups), overall P, R, mAP50,
mAP50-95, per class P, R, mAP50 (when ``per_class``), then weights (MB), GFLOPs, params and FPS per
benchmarked runtime — Zhang et al., Sensors 2026, Table 2 / Zhuang et al., Horticulturae 2026
(YOLOv8s-ECC), Table 1. Trials run without training show only the complexity columns.

With two or more seeds a cell is ``mean ± sample std``, marked ``*`` where the variant differs
from the baseline (paired t-test over seeds, :mod:`fruitnet.ablation.stats`), and two more tables
follow: the 95 % confidence interval of each mean and each variant's difference to the baseline
with its own 95 % interval and p-value. FPS samples are the timing rounds of every seed
(``--rebench`` times all trials side by side, ``benchmark.repeats`` rounds), paired by seed and
round. ``results.csv`` keeps one row per trial (variant × seed), ``results_summary.csv`` one row
per variant and column with n, mean, std, CI, difference, the difference's CI and p.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from fruitnet.ablation.stats import ALPHA, CONFIDENCE, TEST_NAME, paired_test, summarize
from fruitnet.models.complexity import FLOPS_CONVENTION

METRICS = ("P", "R", "mAP50", "mAP50-95")
CLASS_METRICS = ("P", "R", "mAP50")
COMPLEXITY = ("weight_mb", "gflops", "params")


def _fps_samples(trial: dict[str, Any], runtime: str) -> dict[Any, float]:
    speed = trial.get("speed", {}).get(runtime)
    if not speed:
        return {}
    rounds = speed.get("fps_rounds") or [speed["fps"]]
    return {(trial["seed"], i): fps for i, fps in enumerate(rounds)}


def _baseline(variants: Sequence[Any]) -> str | None:
    names = [v.name for v in variants]
    return "baseline" if "baseline" in names else (names[0] if names else None)


def aggregate(variants: Sequence[Any], results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per variant (in variant order) with its per-sample values and their statistics.

    A row holds ``samples`` (column → {seed or (seed, round): value}), ``stats`` (column →
    :class:`~fruitnet.ablation.stats.Summary`), ``diff`` (column →
    :class:`~fruitnet.ablation.stats.Paired`, against the variant named ``baseline``, else the
    first), ``seeds`` (of the finished trials) and ``failed`` (``(seed, error, tries)`` of the
    failed ones).
    """
    rows = []
    for variant in variants:
        mine = [r for r in results if r["variant"] == variant.name]
        if not mine:
            continue
        trained = sorted((r for r in mine if r.get("status") == "done"), key=lambda r: r["seed"])
        measured = next((r for r in mine if "params" in r), None)
        row: dict[str, Any] = {
            "variant": variant.name, "levels": variant.levels,
            "seeds": [r["seed"] for r in trained], "samples": {}, "class_cols": [],
            "failed": sorted(((r["seed"], r.get("error", "failed"), r.get("attempts", 1))
                              for r in mine if r.get("status") == "failed"),
                             key=lambda f: str(f[0])),
        }  # fmt: skip
        for key in COMPLEXITY:
            row["samples"][key] = {} if measured is None else {None: measured[key]}
        for metric in METRICS:
            row["samples"][metric] = {r["seed"]: r["overall"][metric] for r in trained}
        for name in dict.fromkeys(n for r in trained for n in r["per_class"]):
            for metric in CLASS_METRICS:
                key = f"{name} {metric}"
                row["samples"][key] = {
                    r["seed"]: r["per_class"].get(name, {}).get(metric) for r in trained
                }
                row["class_cols"].append(key)
        for rt in sorted({rt for r in trained for rt in r.get("speed", {})}):
            row["samples"][f"FPS ({rt})"] = {k: v for r in trained
                                             for k, v in _fps_samples(r, rt).items()}  # fmt: skip
        row["fps_rounds"] = max(
            (len(s.get("fps_rounds") or []) for r in trained for s in r.get("speed", {}).values()),
            default=0,
        )
        row["stats"] = {k: summarize(v.values()) for k, v in row["samples"].items()}
        rows.append(row)
    base = next((r for r in rows if r["variant"] == _baseline(variants)), None)
    for row in rows:
        row["baseline"] = row is base
        row["diff"] = {} if base is None or row is base else {
            k: paired_test(v, base["samples"].get(k, {}))
            for k, v in row["samples"].items() if k not in COMPLEXITY
        }  # fmt: skip
    return rows


def _digits(key: str) -> int:
    return 1 if key.startswith("FPS") else (2 if key in ("weight_mb", "gflops") else 3)


def _number(value: float, key: str, sign: bool = False) -> str:
    if key == "params":
        return f"{int(value):,}"
    return f"{value:{'+' if sign else ''}.{_digits(key)}f}"


def _cell(row: dict[str, Any], key: str) -> str:
    summary = row["stats"].get(key)
    if summary is None:
        return "–"
    text = _number(summary.mean, key)
    if summary.std is not None:
        text += f" ± {_number(summary.std, key)}"
    diff = row.get("diff", {}).get(key)
    return text + (" *" if diff is not None and diff.significant else "")


def _p(p: float | None) -> str:
    return "–" if p is None else ("< 0.001" if p < 0.001 else f"{p:.3f}")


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
    fps_cols = dict.fromkeys(k for row in rows for k in row["samples"] if k.startswith("FPS"))
    return cols + [(k, k) for k in fps_cols]


def _markdown_table(titles: list[str], lines: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(titles) + " |", "|" + "---|" * len(titles)]
    return out + ["| " + " | ".join(cells) + " |" for cells in lines]


def _split(cols: list[tuple[str, str]]) -> tuple[list[tuple[str, str]], list[tuple[str, str]]]:
    """The leading columns (variant, factor levels) and the value columns."""
    lead = [(t, k) for t, k in cols if k == "variant" or k.startswith("level:")]
    return lead, cols[len(lead) :]


def _lead(row: dict[str, Any], cols: list[tuple[str, str]]) -> list[str]:
    return [row["variant"] if k == "variant" else row["levels"][k[6:]] for _, k in cols]


def _notes(spec: dict[str, Any], rows: list[dict[str, Any]]) -> list[str]:
    seeds = sorted({s for row in rows for s in row["seeds"]})
    several = len(seeds) > 1
    bench, train = spec.get("benchmark") or {}, spec.get("train") or {}
    fraction = spec.get("fraction")
    rounds = max((row["fps_rounds"] for row in rows), default=0)
    note = (
        f"{spec['name']}: base {spec['model']['cfg']} scale {spec['model'].get('scale', '-')}; "
        f"{train.get('epochs', '?')} epochs at {train.get('imgsz', '?')}² "
        f"(batch {train.get('batch', '?')})"
        + (f", {fraction:g} of the training images" if fraction else "")
        + f", seeds {seeds or 'none (no training)'}"
        + (f"; mean ± sample std over seeds, * = differs from the baseline ({TEST_NAME} over "
           f"seeds, p < {ALPHA:g}; not corrected for multiple comparisons)" if several else "")
        + ". P, R at the max-F1 confidence, mAP50 / mAP50-95 Ultralytics-style (validation set). "
        f"GFLOPs at {bench.get('imgsz', 640)}² ({FLOPS_CONVENTION}); weights = fp16 state dict "
        "(MB = 10^6 bytes); FPS = 1000 / (letterbox + inference + NMS) per 1280×720 frame, "
        f"batch 1, at {bench.get('imgsz', 640)}²"
        + (f", timed side by side (--rebench, {rounds} round{'s' * (rounds > 1)} per trial; "
           "FPS ± and * over seeds × rounds, paired by seed and round)" if rounds else
           ", timed after each trial's training (not side by side: use --rebench)"
           if seeds else "")
        + "."
    )  # fmt: skip
    out = ["", note]
    failed = [f"{row['variant']}{'' if seed is None else f' seed {seed}'} ({error}; "
              f"{tries} tr{'ies' if tries > 1 else 'y'})"
              for row in rows for seed, error, tries in row["failed"]]  # fmt: skip
    if failed:
        out += ["", f"Failed trials (not in the statistics; a re-run tries them again): "
                f"{'; '.join(failed)}."]  # fmt: skip
    return out


def to_markdown(spec: dict[str, Any], rows: list[dict[str, Any]]) -> str:
    """The table (and, with several seeds, the CI and difference tables) with their notes."""
    lead, values = _split(columns(spec, rows))
    titles = [t for t, _ in lead + values]
    lines = _markdown_table(titles, [_lead(r, lead) + [_cell(r, k) for _, k in values]
                                     for r in rows])  # fmt: skip
    stat_cols = [(t, k) for t, k in values if k in _measured(rows)
                 and any(r["stats"].get(k) and r["stats"][k].n > 1 for r in rows)]  # fmt: skip
    lines += _notes(spec, rows)
    several = bool(stat_cols)
    if several:
        head = [t for t, _ in lead + stat_cols]
        ci = [_lead(r, lead) + [_ci(r, k) for _, k in stat_cols] for r in rows]
        lines += ["", f"{CONFIDENCE:.0%} confidence interval of the mean (Student's t, "
                  "scipy.stats.t; n = seeds, FPS: seeds × rounds):", ""]  # fmt: skip
        lines += _markdown_table(head, ci)
        diffs = [_lead(r, lead) + [_diff(r, k) for _, k in stat_cols]
                 for r in rows if not r["baseline"]]  # fmt: skip
        base = next((r["variant"] for r in rows if r["baseline"]), "baseline")
        lines += ["", f"Difference to {base} (variant − {base}, mean over paired seeds), its "
                  f"{CONFIDENCE:.0%} confidence interval and p of the {TEST_NAME}; "
                  f"* = p < {ALPHA:g}; – = no test (fewer than 2 pairs, or no difference in "
                  "any pair):", ""]  # fmt: skip
        lines += _markdown_table(head, diffs)
    return "\n".join(lines) + "\n"


def _measured(rows: list[dict[str, Any]]) -> set[str]:
    return {k for row in rows for k in row["samples"] if k not in COMPLEXITY}


def _ci(row: dict[str, Any], key: str) -> str:
    summary = row["stats"].get(key)
    if summary is None or summary.ci is None:
        return "–"
    return f"[{_number(summary.ci[0], key)}, {_number(summary.ci[1], key)}]"


def _diff(row: dict[str, Any], key: str) -> str:
    paired = row["diff"].get(key)
    if paired is None:
        return "–"
    mark = " *" if paired.significant else ""
    ci = ""
    if paired.p is not None:
        low, high = (_number(v, key, sign=True) for v in paired.ci)
        ci = f" [{low}, {high}]"
    return f"{_number(paired.diff, key, sign=True)}{ci} (p {_p(paired.p)}){mark}"


def _num(value: float | None) -> str:
    if value is None:
        return ""
    return str(int(value)) if float(value).is_integer() else f"{value:.10g}"


def _trial_rows(spec, variants, results, rows) -> tuple[list[str], list[list[str]]]:
    lead, values = _split(columns(spec, rows))
    header = [t for t, _ in lead] + ["seed", "status"] + [t for t, _ in values]
    header += [f"{t} rounds" for t, k in values if k.startswith("FPS")] + ["attempts", "error"]
    order = {v.name: i for i, v in enumerate(variants)}
    out = []
    for r in sorted(results, key=lambda r: (order.get(r["variant"], 0), str(r["seed"]))):
        by_name = next(row for row in rows if row["variant"] == r["variant"])
        line = _lead(by_name, lead) + ["" if r["seed"] is None else str(r["seed"]),
                                       r.get("status", "done")]  # fmt: skip
        for _, key in values:
            if key in COMPLEXITY:
                line.append(_num(r.get(key)))
            elif key.startswith("FPS"):
                speed = r.get("speed", {}).get(key[5:-1])
                line.append(_num(speed["fps"]) if speed else "")
            elif key in METRICS:
                line.append(_num((r.get("overall") or {}).get(key)))
            else:
                name, metric = key.rsplit(" ", 1)
                line.append(_num((r.get("per_class") or {}).get(name, {}).get(metric)))
        for _, key in values:
            if key.startswith("FPS"):
                speed = r.get("speed", {}).get(key[5:-1]) or {}
                line.append(" ".join(_num(v) for v in speed.get("fps_rounds") or []))
        out.append(line + [str(r.get("attempts", "")), r.get("error", "")])
    return header, out


def write_tables(spec, variants, results, out: Path) -> tuple[Path, Path]:
    """Rewrite ``results.md``, ``results.csv`` (one row per trial) and ``results_summary.csv``
    (one row per variant and column: n, mean, std, CI, difference to the baseline, p)."""
    rows = aggregate(variants, results)
    md = Path(out) / "results.md"
    md.write_text(to_markdown(spec, rows))
    path = Path(out) / "results.csv"
    header, lines = _trial_rows(spec, variants, results, rows)
    with path.open("w", newline="") as fh:
        csv.writer(fh).writerows([header, *lines])
    with (Path(out) / "results_summary.csv").open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["variant", "column", "n", "mean", "std", "ci_low", "ci_high",
                         "diff_to_baseline", "diff_ci_low", "diff_ci_high", "p",
                         "significant"])  # fmt: skip
        for row in rows:
            for title, key in columns(spec, rows):
                s = row["stats"].get(key)
                if s is None:
                    continue
                d = row["diff"].get(key)
                ci = s.ci or (None, None)
                dci = (d and d.ci) or (None, None)
                writer.writerow([row["variant"], title, s.n, _num(s.mean), _num(s.std),
                                 _num(ci[0]), _num(ci[1]), _num(d and d.diff), _num(dci[0]),
                                 _num(dci[1]), _num(d and d.p),
                                 "" if d is None else d.significant])  # fmt: skip
    return md, path
