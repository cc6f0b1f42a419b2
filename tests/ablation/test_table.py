"""The ablation table: mean ± std, confidence intervals, paired tests, failures, per-seed CSV."""

from __future__ import annotations

import csv

import pytest

from fruitnet.ablation.spec import Variant
from fruitnet.ablation.table import aggregate, to_markdown, write_tables

SPEC = {"name": "t", "model": {"cfg": "yolov8.yaml", "scale": "n"}, "factors": {"SE": {}},
        "train": {"epochs": 5, "imgsz": 320, "batch": 16}}  # fmt: skip
VARIANTS = [Variant("baseline", {"SE": "×"}), Variant("+SE", {"SE": "✓"})]


def result(variant, seed, map50, recall, fps_rounds=None):
    overall = {"P": 0.5, "R": recall, "mAP50": map50, "mAP50-95": map50 / 2}
    per_class = {"calyx": {"P": 0.6, "R": 0.3, "mAP50": 0.2, "mAP50-95": 0.1}}
    speed = {"fps": sum(fps_rounds) / len(fps_rounds), "fps_rounds": fps_rounds} if fps_rounds \
        else {"fps": 50.0}  # fmt: skip
    return {"variant": variant, "seed": seed, "status": "done", "params": 3_011_043,
            "gflops": 8.137, "weight_mb": 6.15, "overall": overall, "per_class": per_class,
            "speed": {"torch": speed}}  # fmt: skip


THREE_SEEDS = [
    result("baseline", 0, 0.80, 0.40, [50.0, 52.0]), result("+SE", 0, 0.81, 0.50, [49.0, 51.0]),
    result("baseline", 1, 0.90, 0.50, [51.0, 53.0]), result("+SE", 1, 0.92, 0.61, [50.0, 52.0]),
    result("baseline", 2, 0.85, 0.45, [52.0, 54.0]), result("+SE", 2, 0.86, 0.55, [51.0, 53.0]),
]  # fmt: skip


def _row(table: str, start: str, after: int = 0) -> str:
    return [line for line in table.splitlines() if line.startswith(start)][after]


def test_several_seeds_give_mean_std_interval_and_marked_paired_differences():
    rows = aggregate(VARIANTS, THREE_SEEDS)
    assert [r["seeds"] for r in rows] == [[0, 1, 2], [0, 1, 2]]
    table = to_markdown(SPEC, rows)
    assert table.splitlines()[0] == (
        "| Network | SE | P | R | mAP50 | mAP50-95 | calyx P | calyx R | calyx mAP50 "
        "| Weights (MB) | GFLOPs | Parameters | FPS (torch) |"
    )
    # main table: mean ± sample std; R of +SE differs (differences 0.10, 0.11, 0.10: p 0.001),
    # mAP50 does not (0.01, 0.02, 0.01: p 0.057); constant columns: ± 0, no test
    assert _row(table, "| baseline |") == (
        "| baseline | × | 0.500 ± 0.000 | 0.450 ± 0.050 | 0.850 ± 0.050 | 0.425 ± 0.025 "
        "| 0.600 ± 0.000 | 0.300 ± 0.000 | 0.200 ± 0.000 | 6.15 | 8.14 | 3,011,043 | 52.0 ± 1.4 |"
    )
    assert _row(table, "| +SE |").startswith(
        "| +SE | ✓ | 0.500 ± 0.000 | 0.553 ± 0.055 * | 0.863 ± 0.055 | 0.432 ± 0.028 |"
    )
    # FPS: 6 samples (3 seeds × 2 rounds) paired by seed and round, every one 1.0 lower
    assert _row(table, "| +SE |").endswith("| 51.0 ± 1.4 * |")
    half = 4.302653 * 0.05 / 3**0.5  # t(0.975, 2) · s / √n
    assert f"| baseline | × | [0.500, 0.500] | [{0.45 - half:.3f}, {0.45 + half:.3f}] |" in table
    assert "95% confidence interval of the mean (Student's t, scipy.stats.t" in table
    diff = _row(table, "| +SE |", after=2)
    # the interval of the mean difference: d̄ ± t(0.975, 2) · s_d / √3, s_d = 0.01 / √3
    d_half = 4.302653 * (0.01 / 3**0.5) / 3**0.5
    assert diff.startswith(
        f"| +SE | ✓ | +0.000 (p –) | +0.103 [{0.31 / 3 - d_half:+.3f}, {0.31 / 3 + d_half:+.3f}]"
        f" (p 0.001) * | +0.013 [{0.04 / 3 - d_half:+.3f}, {0.04 / 3 + d_half:+.3f}] (p 0.057) |"
    )
    assert "+0.013 [-0.001, +0.028] (p 0.057)" in diff  # the interval holds 0: not significant
    assert diff.endswith("| -1.0 [-1.0, -1.0] (p < 0.001) * |")  # constant: no spread
    assert "paired t-test (scipy.stats.ttest_rel, two-sided)" in table
    assert "mean ± sample std over seeds, * = differs from the baseline" in table
    assert "timed side by side (--rebench, 2 rounds per trial" in table


def test_one_seed_shows_plain_values_and_no_test():
    single = [result("baseline", 0, 0.8, 0.4), result("+SE", 0, 0.81, 0.5)]
    table = to_markdown(SPEC, aggregate(VARIANTS, single))
    assert _row(table, "| +SE |") == (
        "| +SE | ✓ | 0.500 | 0.500 | 0.810 | 0.405 | 0.600 | 0.300 | 0.200 | 6.15 | 8.14 "
        "| 3,011,043 | 50.0 |"
    )
    assert "±" not in table and "*" not in table and "confidence interval" not in table
    assert "seeds [0]." in table and "timed after each trial's training (not side by side" in table
    # one seed timed in 2 rounds: only FPS has a spread, an interval and a paired test
    table = to_markdown(SPEC, aggregate(VARIANTS, THREE_SEEDS[:2]))
    assert _row(table, "| +SE |").startswith("| +SE | ✓ | 0.500 | 0.500 | 0.810 | 0.405 | 0.600 |")
    assert _row(table, "| +SE |").endswith("| 3,011,043 | 50.0 ± 1.4 * |")
    assert _row(table, "| Network |", after=1) == "| Network | SE | FPS (torch) |"
    assert _row(table, "| +SE |", after=2) == "| +SE | ✓ | -1.0 [-1.0, -1.0] (p < 0.001) * |"
    assert "mean ± sample std over seeds" not in table


def test_failed_trials_are_listed_and_the_csv_keeps_one_row_per_seed(tmp_path):
    failed = {"variant": "+SE", "seed": 3, "levels": {"SE": "✓"}, "status": "failed",
              "error": "RuntimeError: boom", "attempts": 2}  # fmt: skip
    write_tables(SPEC, VARIANTS, [*THREE_SEEDS, failed], tmp_path)
    table = (tmp_path / "results.md").read_text()
    assert (
        "\n\nFailed trials (not in the statistics; a re-run tries them again): +SE seed 3 "
        "(RuntimeError: boom; 2 tries).\n\n95% confidence interval" in table
    )
    with (tmp_path / "results.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["Network"], r["seed"], r["status"]) for r in rows] == [
        ("baseline", "0", "done"), ("baseline", "1", "done"), ("baseline", "2", "done"),
        ("+SE", "0", "done"), ("+SE", "1", "done"), ("+SE", "2", "done"), ("+SE", "3", "failed"),
    ]  # fmt: skip
    assert rows[4]["R"] == "0.61" and rows[4]["calyx mAP50"] == "0.2" and rows[4]["SE"] == "✓"
    assert rows[0]["Parameters"] == "3011043" and rows[0]["FPS (torch)"] == "51"
    assert rows[0]["FPS (torch) rounds"] == "50 52" and rows[6]["error"] == "RuntimeError: boom"
    with (tmp_path / "results_summary.csv").open() as fh:
        summary = {(r["variant"], r["column"]): r for r in csv.DictReader(fh)}
    r = summary[("+SE", "R")]
    assert r["n"] == "3" and float(r["diff_to_baseline"]) == pytest.approx(0.31 / 3)
    d_half = 4.302653 * (0.01 / 3**0.5) / 3**0.5
    assert float(r["diff_ci_low"]) == pytest.approx(0.31 / 3 - d_half, abs=1e-6)
    assert float(r["diff_ci_high"]) == pytest.approx(0.31 / 3 + d_half, abs=1e-6)
    assert float(r["p"]) == pytest.approx(1 - 31 / (2 + 31**2) ** 0.5)
    assert r["significant"] == "True"
    assert summary[("baseline", "R")]["p"] == "" and summary[("baseline", "Parameters")]["n"] == "1"
