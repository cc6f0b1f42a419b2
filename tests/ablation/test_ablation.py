"""Ablations: declarative patches, the shipped sweeps (no-train), tables, dry-run, re-run skips."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import yaml

import fruitnet
from fruitnet.ablation.patch import PatchError, apply_patches
from fruitnet.ablation.runner import dry_run_commands, run_ablation
from fruitnet.ablation.spec import expand, load_ablation, variant_model_yaml
from fruitnet.ablation.trial import check_settings, trial_settings
from fruitnet.errors import AblationError
from fruitnet.models.builder import load_model_yaml

ROOT = Path(__file__).resolve().parents[2]


pytestmark = pytest.mark.usefixtures("one_torch_thread")


ABLATIONS = ROOT / "configs" / "ablations"
FAST = ["benchmark.imgsz=64"]  # complexity columns at a small size: params do not depend on it
TINY = {
    "nc": 1,
    "backbone": [[-1, 1, "Conv", [16, 3, 2]], [-1, 1, "Conv", [32, 3, 2]],
                 [-1, 1, "Conv", [32, 3, 2]], [-1, 1, "Conv", [32, 3, 2]]],
    "head": [[-1, 1, "nn.Upsample", [None, 2, "nearest"]], [[-1, 2], 1, "Concat", [1]],
             [-1, 1, "Conv", [32, 3, 1]], [[-2, 6], 1, "Concat", [1]],
             [[5, 7, 3], 1, "Detect", ["nc"]]],
}  # fmt: skip


def test_insert_splices_the_module_into_the_layer_output():
    out = apply_patches(TINY, [{"insert": {"after": 2, "row": [-1, 1, "SE", [4]]}}])
    rows = out["backbone"] + out["head"]
    assert [r[2] for r in rows] == ["Conv", "Conv", "Conv", "SE", "Conv", "nn.Upsample",
                                    "Concat", "Conv", "Concat", "Detect"]  # fmt: skip
    assert rows[3][0] == -1 and rows[4][0] == -1  # the old next row now reads SE
    assert rows[6][0] == [-1, 3]  # absolute reference to layer 2 → the SE output
    assert rows[8][0] == [-2, 7]  # relative -2 keeps its target (the Concat, shifted with it)
    assert rows[9][0] == [6, 8, 4]  # Detect's list re-indexed
    assert len(out["backbone"]) == 5 and TINY["head"][-1][0] == [5, 7, 3]  # input untouched


def test_insert_after_several_layers_and_replace_and_set():
    out = apply_patches(TINY, [
        {"insert": {"after": {"module": "Conv", "section": "backbone"}, "row": [-1, 1, "ECA", []]}},
        {"replace": {"layers": "every Concat", "module": "Concat"}},
        {"set": {"layers": [6], "arg": 0, "value": 64}},
        {"set": {"layers": 6, "arg": "repeats", "value": 2}},
    ])  # fmt: skip
    rows = out["backbone"] + out["head"]
    assert [r[2] for r in rows[:8]] == ["Conv", "ECA"] * 4
    assert rows[9][0] == [-1, 5]  # the Concat reads the ECA spliced after layer 2
    assert rows[-1][0] == [9, 11, 7] and rows[10][3] == [64, 3, 1] and rows[10][1] == 2
    model = fruitnet.build_model(out)  # the patched graph builds
    assert model.stride.tolist() == [8.0, 8.0, 16.0]


@pytest.mark.parametrize(
    ("patch", "message"),
    [
        ({"insert": {"after": 40, "row": [-1, 1, "SE", []]}}, "out of range"),
        ({"replace": {"layers": "every C2f", "module": "C2fFaster"}}, "no layer matches"),
        ({"insert": {"after": 1, "row": [2, 1, "SE", []]}}, "row must be"),
        ({"set": {"layers": 1, "arg": 7, "value": 1}}, "no argument"),
        ({"delete": {"layers": 1}}, "unknown patch"),
    ],
)
def test_bad_patches_are_refused_with_a_reason(patch, message):
    with pytest.raises(PatchError, match=message):
        apply_patches(TINY, [patch])


def _modules(model) -> list[str]:
    return [type(m).__name__ for m in model.model]


@pytest.mark.parametrize("name", ["faster_se", "ecc"])
def test_patched_variants_equal_the_shipped_model_configs(name):
    spec = load_ablation(ABLATIONS / f"{name}.yaml")
    variants = {v.name: v for v in expand(spec)}
    assert len(variants) == {"faster_se": 4, "ecc": 8}[name]
    for variant_name, config in spec["reference"].items():
        patched = variant_model_yaml(spec, variants[variant_name])
        shipped = load_model_yaml(config)[0]
        assert patched["backbone"] + patched["head"] == shipped["backbone"] + shipped["head"]
    # The full variant builds into the same modules and parameter count as the shipped config.
    full = max(spec["reference"], key=lambda n: len(variants[n].patches))
    a = fruitnet.build_model(variant_model_yaml(spec, variants[full]), nc=2)
    b = fruitnet.build_model(spec["reference"][full], nc=2, scale=spec["model"]["scale"])
    assert a.scale == b.scale == spec["model"]["scale"]
    assert _modules(a) == _modules(b)
    assert fruitnet.profile(a, 64)["params"] == fruitnet.profile(b, 64)["params"]


def test_shipped_ablations_run_without_training(tmp_path):
    logs: list[str] = []
    fs = run_ablation(ABLATIONS / "faster_se.yaml", tmp_path / "fs", train=False, overrides=FAST,
                      log=logs.append)  # fmt: skip
    params = {r["variant"]: r["params"] for r in fs}
    assert params == {
        "baseline": 3_011_043,
        "+SE": 3_019_507,
        "+C2f-FasterBlock": 2_305_843,
        "+C2f-FasterBlock+SE": 2_314_307,
    }  # fmt: skip (nc=1, Ultralytics 8.4.190 counts)
    table = (tmp_path / "fs" / "results.md").read_text()
    assert table.splitlines()[0].startswith("| Network | C2f-FasterBlock | SE | Weights (MB)")
    assert "| +C2f-FasterBlock+SE | ✓ | ✓ |" in table and "2,314,307" in table
    ecc = run_ablation(ABLATIONS / "ecc.yaml", tmp_path / "ecc", train=False, overrides=FAST)
    assert [r["variant"] for r in ecc][0] == "baseline" and len(ecc) == 8
    assert ecc[0]["params"] == 11_135_987 + 2 * 387  # yolov8s nc=3: 3 levels × (128 + 1) per class
    with (tmp_path / "ecc" / "results.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["Group"] for r in rows][-1] == "+ECA+CA+CBAM" and rows[-1]["ECA"] == "✓"
    # a re-run skips every finished trial
    again = run_ablation(ABLATIONS / "faster_se.yaml", tmp_path / "fs", train=False,
                         overrides=FAST, log=logs.append)  # fmt: skip
    assert len(again) == 4 and sum(m.startswith("skip") for m in logs) == 4
    # ... but a finished trial made with other settings is an error, never a silent reuse
    with pytest.raises(AblationError, match=r"baseline.*differing: gflops_imgsz.*--out"):
        run_ablation(ABLATIONS / "faster_se.yaml", tmp_path / "fs", train=False,
                     overrides=["benchmark.imgsz=96"])  # fmt: skip


def test_trained_trial_settings_cover_model_data_schedule_and_seed():
    spec = load_ablation(ABLATIONS / "faster_se.yaml")
    base, se = expand(spec)[:2]
    ref = trial_settings(spec, base, 0)
    check_settings(json.loads(json.dumps(ref)), ref, Path("x.json"), "f.yaml")  # round trip
    longer = load_ablation(ABLATIONS / "faster_se.yaml", ["train.epochs=7"])
    changed = {
        "train": trial_settings(longer, base, 0),
        "seed": trial_settings(spec, base, 1),
        "model": trial_settings(spec, se, 0),
    }  # fmt: skip
    for key, settings in changed.items():
        with pytest.raises(AblationError, match=rf"x.json: .*differing: {key}\)"):
            check_settings(ref, settings, Path("x.json"), "f.yaml")
    with pytest.raises(AblationError, match="differing: augment, classes, data, model"):
        check_settings(None, ref, Path("x.json"), "f.yaml")  # older trial without settings


def test_dry_run_prints_one_self_contained_command_per_trial(tmp_path):
    spec = load_ablation(ABLATIONS / "faster_se.yaml", ["data.synthetic.train=2",
                         "data.synthetic.val=1", "data.synthetic.imgsz=64"])  # fmt: skip
    lines = dry_run_commands(spec, tmp_path, seeds=[1, 2])
    assert len(lines) == 8
    assert all("-m fruitnet train " in line and "train.seed=" in line and "&&" in line
               and "-m fruitnet ablate " in line for line in lines)  # fmt: skip
    model_yaml = tmp_path / "trials" / "+C2f-FasterBlock+SE" / "model.yaml"
    experiment = tmp_path / "trials" / "+C2f-FasterBlock+SE" / "experiment.yaml"
    assert model_yaml.is_file() and str(model_yaml.resolve()) in experiment.read_text()
    assert fruitnet.build_model(model_yaml, nc=1).model[10].type == "SE"


def test_bad_ablation_files_are_refused(tmp_path, load_tool):
    bad = tmp_path / "bad.yaml"
    bad.write_text("model: yolov8.yaml\nfactors: {SE: {on: [missing]}}\n")
    with pytest.raises(AblationError, match="unknown patch 'missing'"):
        load_ablation(bad)
    bad.write_text("model: yolov8.yaml\nfactors: {}\ngroups: []\n")
    with pytest.raises(AblationError, match="exactly one of"):
        load_ablation(bad)
    tool = load_tool("ablate")
    assert tool.main([str(bad), "--no-train"]) == 2
    assert tool.main([str(ABLATIONS / "ecc.yaml"), "--seeds", "a,b"]) == 2


TINY_TRIAL = ["data.synthetic.train=16", "data.synthetic.val=8", "data.synthetic.imgsz=96",
              "train.imgsz=96", "train.epochs=1", "train.batch=8", "benchmark.imgsz=96",
              "benchmark.runs=2", "benchmark.warmup=1"]  # fmt: skip


@pytest.mark.slow
def test_one_trial_end_to_end_with_a_tiny_schedule(tmp_path):
    tiny = TINY_TRIAL
    (result,) = run_ablation(ABLATIONS / "faster_se.yaml", tmp_path, only="+SE", overrides=tiny)
    assert result["status"] == "done" and result["params"] == 3_019_507
    saved = json.loads((tmp_path / "trials" / "+SE" / "seed0.json").read_text())
    assert (
        set(saved["overall"]) >= {"P", "R", "mAP50", "mAP50-95"} and "apple" in saved["per_class"]
    )
    assert saved["speed"]["torch"]["fps"] > 0
    assert "| +SE | × | ✓ |" in (tmp_path / "results.md").read_text()


@pytest.mark.slow
def test_parallel_trials_then_a_changed_schedule_is_refused(tmp_path):
    logs: list[str] = []
    tiny = [*TINY_TRIAL, "benchmark.runtime=torch"]
    results = run_ablation(ABLATIONS / "faster_se.yaml", tmp_path, jobs=2, overrides=tiny,
                           log=logs.append)  # fmt: skip
    assert sorted(r["variant"] for r in results) == sorted(v.name for v in expand(
        load_ablation(ABLATIONS / "faster_se.yaml")))  # fmt: skip
    assert all(r["status"] == "done" and r["settings"]["train"]["epochs"] == 1 for r in results)
    rows = (tmp_path / "results.md").read_text().splitlines()
    assert [r.split(" | ")[0] for r in rows[2:6]] == [
        "| baseline", "| +SE", "| +C2f-FasterBlock", "| +C2f-FasterBlock+SE"]  # fmt: skip
    # same settings: everything skipped; a longer schedule: refused, naming what changed
    again = run_ablation(ABLATIONS / "faster_se.yaml", tmp_path, overrides=tiny, log=logs.append)
    assert len(again) == 4 and sum(m.startswith("skip") for m in logs) == 4
    # --rebench: every finished trial re-timed side by side, json rewritten
    for r in again:
        r["speed"]["torch"]["fps"] = -1.0
        (tmp_path / "trials" / r["variant"] / "seed0.json").write_text(json.dumps(r))
    rebenched = run_ablation(ABLATIONS / "faster_se.yaml", tmp_path, overrides=tiny, rebench=True,
                             log=logs.append)  # fmt: skip
    for r in rebenched:
        saved = json.loads((tmp_path / "trials" / r["variant"] / "seed0.json").read_text())
        assert saved["speed"]["torch"]["fps"] > 0 and saved["speed"]["torch"]["imgsz"] == 96
    assert sum(m.startswith("re-benchmarked") for m in logs) == 4
    with pytest.raises(AblationError, match=r"seed0.json: .*differing: train\)"):
        run_ablation(ABLATIONS / "faster_se.yaml", tmp_path, overrides=[*tiny, "train.epochs=2"])


def test_groups_may_compare_different_models(tmp_path):
    zoo = tmp_path / "zoo.yaml"
    zoo.write_text(
        "name: zoo\nmodel: {cfg: yolov8.yaml, scale: n}\n"
        "data: {synthetic: {kind: apple, train: 2, val: 1, imgsz: 64, seed: 0}}\n"
        "groups:\n  - {name: yolov8n}\n  - {name: yolo11n, model: {cfg: yolo11.yaml, scale: n}}\n"
        "  - {name: yolo11s+SE, model: yolo11s.yaml,"
        " patches: [{insert: {after: 9, row: [-1, 1, SE, [16]]}}]}\n"
    )
    spec = load_ablation(zoo)
    rows = run_ablation(zoo, tmp_path / "out", train=False, overrides=FAST)
    params = {r["variant"]: r["params"] for r in rows}
    expected = {
        name: sum(p.numel() for p in fruitnet.build_model(variant_model_yaml(spec, v), nc=1)
                  .parameters())
        for name, v in ((v.name, v) for v in expand(spec))
    }  # fmt: skip
    assert params == expected
    assert params["yolov8n"] == 3_011_043 and params["yolo11n"] == 2_590_035  # Ultralytics nc=1
    assert params["yolo11s+SE"] > params["yolo11n"] * 3  # the s scale came from the file name
    dry_run_commands(spec, tmp_path / "dry", seeds=[0])  # writes the trials' files
    trial = yaml.safe_load((tmp_path / "dry" / "trials" / "yolo11n" / "model.yaml").read_text())
    assert "scale: n" in (tmp_path / "dry" / "trials" / "yolo11n" / "experiment.yaml").read_text()
    assert trial["scale"] == "n" and any(row[2] == "C3k2" for row in trial["backbone"])
    zoo.write_text(zoo.read_text().replace("model: yolo11s.yaml", "model: {file: yolo11s.yaml}"))
    with pytest.raises(AblationError, match=r"groups\[2\].model must be"):
        load_ablation(zoo)


def test_seed001_model_zoo_runs_without_training(tmp_path):
    rows = run_ablation(ABLATIONS / "seed001.yaml", tmp_path / "s1", train=False, overrides=FAST)
    params = {r["variant"]: r["params"] for r in rows}
    assert params == {
        "yolov8n": 3_011_043,
        "yolov10n": 2_707_430,  # Ultralytics 8.4.190, both branches
        "yolo11n": 2_590_035,
        "yolo12n": 2_568_243,
        "yolox-nano": 896_754,  # official YOLOX 0.3.0
        "yolox-c3k2-nano": 1_358_002,
    }  # fmt: skip (nc=1)
