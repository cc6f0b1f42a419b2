"""The ``fruitnet`` command: every mode has --help, typed flags stay typed, one error path."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

import fruitnet.engine.trainer
from fruitnet.cli import COMMANDS, main
from fruitnet.engine.experiment import load_experiment


@pytest.mark.parametrize("mode", list(COMMANDS))
def test_every_mode_has_help(mode, capsys):
    with pytest.raises(SystemExit) as exit_:
        main([mode, "--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: fruitnet {mode}") and "Example" in out


def test_top_level_help_lists_the_modes_and_refuses_unknown_ones(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert all(f"  {mode} " in out for mode in COMMANDS)
    with pytest.raises(SystemExit) as exit_:
        main(["trian"])
    assert exit_.value.code == 2 and "invalid choice: 'trian'" in capsys.readouterr().err


def test_typed_flags_reach_the_config_typed(monkeypatch, capsys):
    seen = {}

    def fake_train(config, overrides=(), **_):
        seen["config"], seen["overrides"] = config, list(overrides)
        return fruitnet.engine.trainer.TrainResult(run_dir=None, last=None, best=None)

    monkeypatch.setattr(fruitnet.engine.trainer, "train", fake_train)
    assert main(["train", "yolov8n.yaml", "--name", "001", "lr0=0.02", "--epochs", "3",
                 "train.project=007"]) == 0  # fmt: skip
    assert ("train.name", "001") in seen["overrides"] and ("train.epochs", 3) in seen["overrides"]
    cfg = load_experiment(seen["config"], seen["overrides"])
    assert cfg["train"]["name"] == "001" and cfg["train"]["epochs"] == 3
    assert cfg["train"]["lr0"] == 0.02 and cfg["train"]["project"] == 7  # key=value is YAML
    assert cfg["model"]["scale"] == "n" and cfg["model"]["cfg"].endswith("models/yolov8.yaml")


def test_expected_errors_are_one_line_and_debug_shows_the_traceback(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("backbone: [[-1, 1, SPFF, [16]]]\nhead: []\n")
    command = [sys.executable, "-m", "fruitnet", "info", str(bad)]
    plain = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert plain.returncode == 2
    assert (
        plain.stderr.strip() == f"error: {bad}: layer 0: unknown module 'SPFF'; did you mean SPPF?"
    )
    debug = subprocess.run(command, capture_output=True, text=True, timeout=300,
                           env={**os.environ, "FRUITNET_DEBUG": "1"})  # fmt: skip
    assert debug.returncode != 0 and "Traceback" in debug.stderr
    assert "ModelConfigError" in debug.stderr


def test_info_lists_registered_modules(capsys):
    assert main(["info", "--modules"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert any(line.split() == ["C2f", "block"] for line in out)
    assert any(line.split() == ["Detect", "head"] for line in out)
