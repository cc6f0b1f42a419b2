"""Bad input to the train / val / predict CLIs: one line on stderr, exit code 2, no traceback.

The CLI processes are started together (one module fixture) since each spends most of its time
importing torch; the tests then check their results.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, subprocess.CompletedProcess]:
    import fruitnet
    from fruitnet.models.checkpoint import save_checkpoint

    tmp = tmp_path_factory.mktemp("cli")
    data = tmp / "data.yaml"
    data.write_text("path: .\ntrain: images/train\nval: images/val\nnames: [apple]\n")
    foreign = tmp / "foreign.pt"
    torch.save({"model": {"w": torch.zeros(2)}}, foreign)  # a torch file, but not fruitnet's
    junk = tmp / "junk.pt"
    junk.write_bytes(b"\x00garbage")
    model = fruitnet.build_model("yolov8n.yaml", nc=1)
    weights = tmp / "w.pt"
    save_checkpoint(weights, {"model_yaml": model.config(), "state_dict": model.state_dict(),
                              "names": model.names, "imgsz": 64})  # fmt: skip
    broken = tmp / "broken.jpg"
    broken.write_bytes(b"\xff\xd8\xff garbage that is not a jpeg")
    commands = {
        "missing_folder": ["train.py", "--data", str(data), "--epochs", "1", "--project", str(tmp)],
        "unknown_override": ["train.py", "epochz=3"],
        "val_foreign": ["val.py", "--weights", str(foreign)],
        "predict_junk": ["predict.py", "--weights", str(junk), "--source", str(broken)],
        "predict_broken": ["predict.py", "--weights", str(weights), "--source", str(broken),
                           "--out", str(tmp / "out")],
    }  # fmt: skip
    procs = {
        name: subprocess.Popen(
            [sys.executable, str(REPO / "tools" / args[0]), *args[1:]],
            cwd=tmp,
            text=True,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )  # fmt: skip
        for name, args in commands.items()
    }
    out = {}
    for name, proc in procs.items():
        stdout, stderr = proc.communicate(timeout=300)
        out[name] = subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr)
    return out


def _assert_one_line_error(proc: subprocess.CompletedProcess, *words: str) -> None:
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    assert "Traceback" not in proc.stderr
    for w in words:
        assert w in lines[0], lines[0]


def test_train_data_yaml_with_missing_folder(runs):
    _assert_one_line_error(runs["missing_folder"], "data.yaml", "images/train")


def test_train_unknown_override(runs):
    _assert_one_line_error(runs["unknown_override"], "epochz", "epochs")


def test_val_weights_not_a_checkpoint(runs):
    _assert_one_line_error(runs["val_foreign"], "not a fruitnet checkpoint")


def test_predict_weights_not_a_checkpoint(runs):
    _assert_one_line_error(runs["predict_junk"], "not a fruitnet checkpoint")


def test_predict_undecodable_image(runs):
    _assert_one_line_error(runs["predict_broken"], "broken.jpg", "cannot decode")
