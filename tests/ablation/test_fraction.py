"""Cheaper trials: a fixed subset of the training images (--fraction), and the dry run."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from fruitnet.ablation.runner import run_ablation
from fruitnet.ablation.spec import expand, load_ablation
from fruitnet.ablation.subset import check_fraction, subset_data
from fruitnet.ablation.trial import check_settings, trial_settings
from fruitnet.data import build_dataset, load_data_config
from fruitnet.data.config import resolve_data
from fruitnet.errors import AblationError

pytestmark = pytest.mark.usefixtures("one_torch_thread")

ROOT = Path(__file__).resolve().parents[2]


def test_subset_is_fixed_nested_and_keeps_the_full_validation_split(tmp_path):
    data = resolve_data({"synthetic": {"train": 10, "val": 2, "imgsz": 64}}, tmp_path)
    third = subset_data(data, 0.3, tmp_path / "subsets")
    half = subset_data(data, 0.5, tmp_path / "subsets")
    listed = {f: (f.parent / "train.txt").read_text().split() for f in (third, half)}
    assert len(listed[third]) == 3 and len(listed[half]) == 5  # ceil(F · 10), 0.3 · 10 = 3
    assert set(listed[third]) < set(listed[half])  # nested: one shuffle, its first images
    assert subset_data(data, 0.3, tmp_path / "again").parent.joinpath("train.txt").read_text() \
        .split() == listed[third]  # fmt: skip
    cfg, full = load_data_config(third), load_data_config(data)
    assert cfg.val == full.val and cfg.names == full.names
    subset = build_dataset(cfg, "train", imgsz=64, training=False)
    assert len(subset) == 3 and sum(len(r) for r in subset.labels) > 0  # labels found


@pytest.mark.parametrize("value", [0, -0.5, 1.5, "half", True])
def test_a_fraction_outside_0_1_is_refused(value):
    with pytest.raises(AblationError, match=r"x.yaml: fraction .* must be a number in \(0, 1\]"):
        check_fraction(value, "x.yaml")
    assert check_fraction(1, "x.yaml") is None and check_fraction(0.25, "x.yaml") == 0.25


def test_fraction_is_a_setting_so_a_trial_of_another_fraction_is_not_reused():
    full = load_ablation(ROOT / "configs" / "ablations" / "faster_se.yaml")
    quarter = load_ablation(full["source"], ["fraction=0.25"])
    base = expand(full)[0]
    assert "fraction" not in trial_settings(full, base, 0)  # trials made before it still match
    assert trial_settings(quarter, base, 0)["fraction"] == 0.25
    assert "fraction" not in trial_settings(quarter, base, None)  # complexity: no training
    tenth = trial_settings(load_ablation(full["source"], ["fraction=0.1"]), base, 0)
    for current in (tenth, trial_settings(full, base, 0)):
        with pytest.raises(AblationError, match=r"seed0.json: .*differing: fraction\)"):
            check_settings(trial_settings(quarter, base, 0), current, Path("seed0.json"), "f")


def test_a_fraction_sweep_trains_on_the_subset_and_refuses_another_fraction(
    tmp_path, tiny_ablation
):
    spec, logs = tiny_ablation, []
    (done,) = run_ablation(spec, tmp_path / "out", seeds=[0], only="baseline", fraction=0.5,
                           cpus_per_trial=1, log=logs.append)  # fmt: skip
    assert done["status"] == "done" and done["settings"]["fraction"] == 0.5
    config = (Path(done["run_dir"]) / "config.yaml").read_text()
    assert "subset-" in config  # trained on the subset's data YAML
    assert "0.5 of the training images" in (tmp_path / "out" / "results.md").read_text()
    run_ablation(spec, tmp_path / "out", seeds=[0], only="baseline",
                 overrides=["fraction=0.5"], log=logs.append)  # fmt: skip
    assert logs[-1].startswith("skip baseline seed 0")
    for other in (["fraction=0.25"], []):
        with pytest.raises(AblationError, match=r"seed0.json: .*differing: fraction\)"):
            run_ablation(spec, tmp_path / "out", seeds=[0], only="baseline", overrides=other)


def test_dry_run_prints_one_command_per_trial_with_fraction_and_threads(
    tmp_path, load_tool, capsys, tiny_ablation
):
    spec, out = tiny_ablation, tmp_path / "out"
    argv = [str(spec), "--out", str(out), "--dry-run", "--seeds", "0,1,2", "--fraction", "0.5",
            "--cpus-per-trial", "1", "--set", "train.epochs=2"]  # fmt: skip
    assert load_tool("ablate").main(argv) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 6  # 2 variants × 3 seeds
    for line in lines:
        train, measure = line.split(" && ")
        assert " -m fruitnet train " in train and "train.channels_last=true" in train
        assert "train.threads=1" in train and "train.seed=" in train
        assert measure.endswith("--set train.epochs=2 --set fraction=0.5 --cpus-per-trial 1")
    experiment = (out / "trials" / "+SE" / "experiment.yaml").read_text()
    assert "subset-" in experiment and "f0.5" in experiment
    stamp = json.loads((out / "trials" / "+SE" / "seed2.settings.json").read_text())
    assert stamp["fraction"] == 0.5 and stamp["seed"] == 2 and stamp["train"]["epochs"] == 2
    assert load_tool("ablate").main([*argv[:-2], "--set", "train.epochs=3"]) == 2  # refused
    assert "differing: train" in capsys.readouterr().err
