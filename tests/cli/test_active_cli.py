"""``fruitnet active collect|train|eval|frames`` and ``tools/active.py``: flags, outputs, errors."""

from __future__ import annotations

import json
import sys
import types
from pathlib import Path

import pytest
import yaml

import fruitnet.active.evaluate
from fruitnet.cli import main
from fruitnet.cli.active import ACTIONS


@pytest.fixture(scope="module")
def tool(load_tool):
    return load_tool("active").main


def test_help_lists_the_actions_and_each_has_its_own(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["active", "--help"])
    out = capsys.readouterr().out
    assert exit_.value.code == 0 and all(f"    {a} " in out for a in ACTIONS)
    for action in ACTIONS:
        with pytest.raises(SystemExit) as exit_:
            main(["active", action, "--help"])
        assert exit_.value.code == 0
        assert capsys.readouterr().out.startswith(f"usage: fruitnet active {action}")


def test_usage_errors_and_the_single_error_path(tool, capsys, tmp_path):
    with pytest.raises(SystemExit) as exit_:
        main(["active", "collect", "--out", "x", "--n", "3", "--score", "sharpness"])
    assert exit_.value.code == 2 and "invalid choice: 'sharpness'" in capsys.readouterr().err
    assert tool(["eval", "--episodes", "0"]) == 2
    assert capsys.readouterr().err.strip() == "error: --episodes must be >= 1, got 0"
    assert tool(["collect", "--out", str(tmp_path / "x"), "--n", "2", "--score", "confidence"]) == 2
    assert "needs a detector (--detector WEIGHTS)" in capsys.readouterr().err
    assert tool(["train", "--data", str(tmp_path), "--project", str(tmp_path)]) == 2
    assert "no dataset.json" in capsys.readouterr().err
    assert tool(["eval", "--weights", str(tmp_path / "no.pt"), "--episodes", "1"]) == 2
    assert "--weights" in capsys.readouterr().err


def test_eval_flags_reach_the_evaluation(monkeypatch, tool, capsys, tmp_path):
    seen = {}

    def fake_evaluate(episodes, seed, **kw):
        seen.update(kw, episodes=episodes, seed=seed)
        return {"stay": {"success_rate": 0.0, "success_ci95": [0, 1], "mean_moves": 0.0,
                         "mean_path_mm": 0.0, "visibility_gain": 0.0, "final_occlusion": 0.5,
                         "views_rendered": 1.0, "episodes_per_s": 3.0}}  # fmt: skip

    monkeypatch.setattr(fruitnet.active.evaluate, "evaluate", fake_evaluate)
    assert tool(["eval", "--episodes", "7", "--seed", "3", "--policies", "stay,scan", "greedy",
                 "--max-moves", "4", "--explore-confidence", "0.5", "--stop-confidence", "0.9",
                 "--confidence-only", "--robot", "--imgsz", "256", "--unbounded"]) == 0  # fmt: skip
    env, sim = seen["env"], seen["sim_config"]
    assert (seen["episodes"], seen["seed"]) == (7, 3)
    assert seen["policies"] == ["stay", "scan", "greedy"] and seen["weights"] is None
    assert env.max_moves == 4 and env.params.explore_confidence == 0.5
    assert env.params.stop_confidence == 0.9 and env.params.explore_occlusion == 0.4
    assert not env.stop_needs_occlusion and env.workspace_mm is None
    assert sim.robot and sim.image_size == 256
    assert "| stay | 0.0% |" in capsys.readouterr().out


def test_train_calls_the_direction_trainer(monkeypatch, tool, capsys, tmp_path):
    seen = {}

    def train_direction(data, model=None, **kw):
        seen.update(kw, data=data, model=model)
        return Path(kw["project"]) / kw["name"]

    monkeypatch.setitem(sys.modules, "fruitnet.active.train",
                        types.SimpleNamespace(train_direction=train_direction))  # fmt: skip
    (tmp_path / "nbv").mkdir()
    (tmp_path / "nbv" / "dataset.json").write_text("{}")
    assert tool(["train", "--data", str(tmp_path / "nbv"), "--project", str(tmp_path / "runs"),
                 "--name", "r18", "--epochs", "2", "--batch", "8", "--lr", "0.001",
                 "--pretrained", "r50.pth", "--model", "direction-r18.yaml"]) == 0  # fmt: skip
    assert seen["data"] == str(tmp_path / "nbv") and seen["model"] == "direction-r18.yaml"
    assert (seen["epochs"], seen["batch"], seen["lr"]) == (2, 8, 0.001)
    assert seen["pretrained"] == "r50.pth" and seen["seed"] == 0 and seen["val_fraction"] == 0.2
    out = capsys.readouterr().out
    assert str(tmp_path / "runs" / "r18" / "weights" / "best.pt") in out
    (tmp_path / "more").mkdir()
    (tmp_path / "more" / "dataset.json").write_text("{}")
    two = [str(tmp_path / "nbv"), str(tmp_path / "more")]
    assert tool(["train", "--data", *two, "--project", str(tmp_path / "runs"), "--name", "x"]) == 0
    assert seen["data"] == two  # several folders: one dataset
    assert tool(["train", "--data", two[0], str(tmp_path), "--project", str(tmp_path)]) == 2


def test_eval_end_to_end_in_the_simulator(tool, capsys, tmp_path):
    out = tmp_path / "m.json"
    assert tool(["eval", "--episodes", "1", "--seed", "0", "--policies", "learned", "stay",
                 "scan", "--json", str(out), "--no-progress", "--imgsz", "128"]) == 0  # fmt: skip
    captured = capsys.readouterr()
    assert "learned policy skipped" in captured.err
    metrics = json.loads(out.read_text())
    assert list(metrics) == ["stay", "scan"]
    assert metrics["stay"]["mean_moves"] == 0 and metrics["stay"]["episodes"] == 1
    assert {"success_rate", "mean_moves", "visibility_gain", "final_occlusion"} <= set(
        metrics["scan"]
    )
    assert "| scan |" in captured.out


def test_collect_and_frames_end_to_end_in_the_simulator(tool, capsys, tmp_path):
    out = str(tmp_path / "nbv")
    assert main(["active", "collect", "--out", out, "--n", "1", "--workers", "1", "--imgsz",
                 "64", "--score-size", "32", "--no-progress"]) == 0  # fmt: skip
    manifest = json.loads((tmp_path / "nbv" / "dataset.json").read_text())
    assert (
        manifest["n"] == 1 and manifest["image_size"] == 64 and manifest["sim"]["image_size"] == 64
    )
    label = json.loads((tmp_path / "nbv" / "labels" / "000000.json").read_text())
    assert len(label["scores"]) == 75 and len(label["direction_mm"]) == 9
    assert "wrote 1 samples" in capsys.readouterr().out
    assert main(["active", "collect", "--out", out, "--n", "2", "--workers", "1", "--imgsz",
                 "64", "--score-size", "32", "--no-progress"]) == 0  # fmt: skip
    # the resumed run counts (and times) only the sample it wrote
    assert "wrote 1 samples" in (said := capsys.readouterr().out), said
    assert "1 were already there; 2 in all" in said
    assert label == json.loads((tmp_path / "nbv" / "labels" / "000000.json").read_text())
    assert tool(["frames", "--out", str(tmp_path / "fr"), "--n", "2", "--workers", "1",
                 "--imgsz", "64", "--no-progress"]) == 0  # fmt: skip
    data = yaml.safe_load((tmp_path / "fr" / "data.yaml").read_text())
    assert data["names"] == {0: "fruit"} and data["active_frames"]["val"] == 1
    assert "wrote 2 frames" in capsys.readouterr().out
