"""Training under bad input and faults: a one-line error or a stated correction, never a traceback,
a silent wrong answer or a half-written run folder."""

from __future__ import annotations

import csv
import errno
import os
import re
import shutil
from pathlib import Path

import pytest
import torch
import yaml

from fruitnet.cli import main
from fruitnet.data import generate_dataset
from fruitnet.device import resolve_device
from fruitnet.engine.trainer import train
from fruitnet.errors import ConfigError, TrainingError
from fruitnet.models.checkpoint import load_checkpoint

pytestmark = pytest.mark.usefixtures("one_torch_thread")
TINY = ["imgsz=64", "batch=4", "workers=0", "threads=1", "plots=false", "seed=3"]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("reliability_train")
    return generate_dataset(root / "ds", train=8, val=4, imgsz=64, workers=0)


@pytest.fixture(scope="module")
def finished_run(tiny, tmp_path_factory) -> Path:
    """A run that finished its one epoch (weights/last.pt and best.pt)."""
    project = tmp_path_factory.mktemp("finished")
    return _train(tiny, project, "epochs=1", name="done").run_dir


def _train(data: Path, project: Path, *extra: str, name: str = "x", **kw):
    return train(None, [*TINY, f"data={data}", f"project={project}", f"name={name}", *extra], **kw)


def _cli(capsys, *argv: str) -> tuple[int, str, str]:
    """``fruitnet train ARGV`` in-process: (exit code, stdout, stderr)."""
    code = main(["train", *argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def _new_run_args(data: Path, project: Path, *extra: str) -> list[str]:
    return [*TINY, "epochs=1", f"data={data}", "--project", str(project), *extra]


def _copy_data(tiny: Path, dest: Path) -> Path:
    shutil.copytree(tiny.parent, dest, ignore=shutil.ignore_patterns("*.fruitnet-cache.json"))
    return dest / tiny.name


def _copy_run(run: Path, dest: Path) -> Path:
    shutil.copytree(run, dest)
    return dest


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def _no_run_left(project: Path) -> bool:
    return not project.exists() or not any(project.iterdir())


def _one_error_line(err: str) -> str:
    """The one ``error:`` line stderr ends with (the progress bar of a started run may precede it),
    with no traceback."""
    lines = [line for line in err.splitlines() if line.startswith("error: ")]
    assert len(lines) == 1 and err.endswith(lines[0] + "\n") and "Traceback" not in err, err
    return lines[0]


def _epochs(run: Path) -> list[str]:
    with (run / "results.csv").open(newline="") as fh:
        return [row["epoch"] for row in csv.DictReader(fh)]


# ---------------------------------------------------------------- 1: the data it trains on
def test_training_prints_the_validation_summary_of_both_splits(tiny, tmp_path, capsys):
    data = _copy_data(tiny, tmp_path / "ds")
    (data.parent / "images/train/000001.jpg").write_bytes(b"not a jpeg")
    label = data.parent / "labels/train/000002.txt"
    label.write_text(label.read_text() + "5 0.5 0.5 0.1 0.1\n")
    bad_line = len(label.read_text().splitlines())
    _train(data, tmp_path / "runs", "epochs=1")
    out = capsys.readouterr().out
    assert "[train] 8 images, 7 usable, 1 skipped" in out
    assert "image_unreadable: 1" in out and "label_class_range: 1" in out
    assert f"{label}:{bad_line}: class id 5 >= nc=1; row dropped" in out
    assert f"run `fruitnet check {data}` for the full list" in out
    assert "[val] 4 images, 4 usable, 0 skipped" in out


@pytest.mark.parametrize("split", ["train", "val"])
def test_a_split_without_a_usable_image_is_refused_before_the_run_starts(
    tiny, tmp_path, capsys, split
):
    data = _copy_data(tiny, tmp_path / "ds")
    for image in (data.parent / "images" / split).iterdir():
        image.write_bytes(b"")
    project = tmp_path / "runs"
    code, out, err = _cli(capsys, *_new_run_args(data, project))
    assert code == 2
    _one_error_line(err)
    assert f"{data}: the {split} split has no usable image" in err
    assert "image_empty: " in err and f"fruitnet check {data}" in err
    assert "done" not in out
    assert _no_run_left(project)


def test_a_train_split_whose_label_rows_are_all_dropped_is_refused(tiny, tmp_path, capsys):
    data = _copy_data(tiny, tmp_path / "ds")
    for label in (data.parent / "labels/train").iterdir():
        label.write_text("3 0.5 0.5 0.2 0.2\n")  # nc is 1
    project = tmp_path / "runs"
    code, _, err = _cli(capsys, *_new_run_args(data, project))
    assert code == 2
    assert "the train split has no label row left" in _one_error_line(err)
    assert "label_class_range: 8" in err
    assert _no_run_left(project)


# ---------------------------------------------------------------- 9: resume
def test_resume_from_best_pt_is_refused_before_touching_the_run(finished_run, tmp_path, capsys):
    run = _copy_run(finished_run, tmp_path / "runs" / "exp")
    before = _files(run)
    code, _, err = _cli(capsys, "--resume", str(run / "weights" / "best.pt"))
    assert code == 2
    _one_error_line(err)
    assert "best.pt holds no optimiser state" in err and "last.pt" in err
    assert _files(run) == before


def test_resume_from_a_last_pt_outside_a_run_folder_is_refused(finished_run, tmp_path, capsys):
    copy = tmp_path / "copies" / "last.pt"  # resuming would write into tmp_path, not a run
    copy.parent.mkdir()
    shutil.copy(finished_run / "weights" / "last.pt", copy)
    code, _, err = _cli(capsys, "--resume", str(copy), "--epochs", "2")
    assert code == 2
    assert "RUN/weights/" in _one_error_line(err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["copies"]


def test_resume_with_epochs_extends_the_run_to_that_many_epochs(finished_run, tmp_path, capsys):
    run = _copy_run(finished_run, tmp_path / "runs" / "exp")
    code, out, _ = _cli(capsys, "--resume", str(run), "--epochs", "2")
    assert code == 0, out
    assert "epochs 1 -> 2" in out
    last = load_checkpoint(run / "weights" / "last.pt")
    assert last["epoch"] == 1 and last["train_cfg"]["train"]["epochs"] == 2
    assert _epochs(run) == ["1", "2"]
    assert yaml.safe_load((run / "config.yaml").read_text())["train"]["epochs"] == 2


def test_resume_of_a_finished_run_without_more_epochs_is_refused(finished_run, tmp_path, capsys):
    run = _copy_run(finished_run, tmp_path / "runs" / "exp")
    before = _files(run)
    code, _, err = _cli(capsys, "--resume", str(run))
    assert code == 2
    assert "already finished 1 of 1 epochs" in _one_error_line(err) and "--epochs" in err
    assert _files(run) == before


@pytest.mark.parametrize(
    ("argv", "key"), [(["--imgsz", "96"], "train.imgsz"), (["lr0=0.5"], "train.lr0")]
)
def test_resume_refuses_settings_it_cannot_change(finished_run, tmp_path, capsys, argv, key):
    run = _copy_run(finished_run, tmp_path / "runs" / "exp")
    before = _files(run)
    code, _, err = _cli(capsys, "--resume", str(run), "--epochs", "2", *argv)
    assert code == 2
    assert f"{key} cannot change on --resume" in _one_error_line(err) and "new run" in err
    assert _files(run) == before


# ---------------------------------------------------------------- 10: unwritable project
def test_a_project_under_a_file_is_one_error_line_naming_the_path(tiny, tmp_path, capsys):
    blocker = tmp_path / "some_file"
    blocker.write_text("mine")
    code, _, err = _cli(capsys, *_new_run_args(tiny, blocker / "runs"))
    assert code == 2
    _one_error_line(err)
    assert str(blocker / "runs") in err and "Not a directory" in err and "--project" in err
    assert blocker.read_text() == "mine"


@pytest.mark.parametrize(("failing_save", "file"), [(1, "best.pt"), (3, "last.pt")])
def test_a_full_disk_names_the_file_and_leaves_nothing_half_written(
    tiny, tmp_path, capsys, monkeypatch, failing_save, file
):
    """Saves are best.pt, last.pt (epoch 1), last.pt (epoch 2): fail the first or the third."""
    real_save, calls = torch.save, []

    def save(obj, f, *args, **kwargs):
        calls.append(1)
        if len(calls) == failing_save:
            f.write(b"half a checkpoint")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_save(obj, f, *args, **kwargs)

    monkeypatch.setattr(torch, "save", save)
    project = tmp_path / "runs"
    code, _, err = _cli(capsys, *_new_run_args(tiny, project, "--epochs", "2", "--name", "x"))
    assert code == 2
    _one_error_line(err)
    assert f"{project / 'x' / 'weights' / file}" in err and "No space left on device" in err
    if failing_save == 1:  # nothing trained survives: no run folder
        assert _no_run_left(project)
    else:  # epoch 1 is whole, epoch 2 left no trace
        run = project / "x"
        assert load_checkpoint(run / "weights" / "last.pt")["epoch"] == 0
        assert sorted(p.name for p in (run / "weights").iterdir()) == ["best.pt", "last.pt"]
        assert _epochs(run) == ["1"]


# ---------------------------------------------------------------- 11: sizes and devices
def test_imgsz_off_the_model_stride_is_rounded_up_with_a_notice(tiny, tmp_path, capsys):
    result = _train(tiny, tmp_path / "runs", "epochs=1", "imgsz=70")
    err = capsys.readouterr().err
    assert "note: train.imgsz 70 is not a multiple of the model stride 32; using 96" in err
    assert load_checkpoint(result.last)["imgsz"] == 96
    assert yaml.safe_load((result.run_dir / "config.yaml").read_text())["train"]["imgsz"] == 96


def test_imgsz_above_the_limit_is_refused_before_the_run_starts(tiny, tmp_path, capsys):
    project = tmp_path / "runs"
    code, _, err = _cli(capsys, *_new_run_args(tiny, project, "--imgsz", "9000"))
    assert code == 2
    assert "train.imgsz must be an integer in [1, 8192], got 9000" in _one_error_line(err)
    assert _no_run_left(project)


@pytest.mark.parametrize("device", ["banana", "0,1"])
def test_an_unknown_device_is_refused_before_the_run_starts(tiny, tmp_path, capsys, device):
    project = tmp_path / "runs"
    code, _, err = _cli(capsys, *_new_run_args(tiny, project, "--device", device))
    assert code == 2
    assert f"device {device!r}" in _one_error_line(err) and "cpu" in err
    assert _no_run_left(project)


def test_resolve_device_names():
    assert resolve_device(" CPU ") == torch.device("cpu")
    for bad in ("banana", "cuda:x", "cuda:-1", "0,1", "cpu:0:1"):
        with pytest.raises(ConfigError, match=re.escape(f"device {bad!r}")):
            resolve_device(bad)
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="CUDA is not available"):
            resolve_device("0")
    else:
        with pytest.raises(ConfigError, match="out of range"):
            resolve_device(f"cuda:{torch.cuda.device_count()}")


# ---------------------------------------------------------------- 14: leftovers
def test_stale_checkpoint_temp_files_are_removed_when_a_run_resumes(finished_run, tmp_path, capsys):
    run = _copy_run(finished_run, tmp_path / "runs" / "exp")
    stale = run / "weights" / ".last.pt.k2j3h4.tmp"
    stale.write_bytes(b"half a checkpoint from a killed save")
    mine = run / "weights" / "notes.txt"
    mine.write_text("not the trainer's")
    code, out, _ = _cli(capsys, "--resume", str(run), "--epochs", "2")
    assert code == 0
    assert not stale.exists() and mine.read_text() == "not the trainer's"
    assert "removed 1 stale temporary file" in out


def test_a_run_that_fails_in_its_first_epoch_leaves_no_folder(tiny, tmp_path):
    def plant_nan(trainer):
        with torch.no_grad():
            next(trainer.model.parameters()).fill_(float("nan"))

    project = tmp_path / "runs"
    with pytest.raises(TrainingError, match="non-finite loss at epoch 1"):
        _train(tiny, project, "epochs=1", callbacks={"on_batch_start": [plant_nan]})
    assert _no_run_left(project)


def test_a_resumed_run_that_fails_keeps_its_folder_and_checkpoints(finished_run, tmp_path):
    run = _copy_run(finished_run, tmp_path / "runs" / "exp")
    before = (run / "weights" / "last.pt").read_bytes()

    def plant_nan(trainer):
        with torch.no_grad():
            next(trainer.model.parameters()).fill_(float("nan"))

    with pytest.raises(TrainingError, match="non-finite loss at epoch 2"):
        train(
            resume=run / "weights" / "last.pt",
            overrides=["epochs=2"],
            callbacks={"on_batch_start": [plant_nan]},
        )
    assert (run / "weights" / "last.pt").read_bytes() == before
    assert (run / "weights" / "best.pt").is_file() and _epochs(run) == ["1"]


def test_plots_that_cannot_be_written_warn_and_keep_the_finished_run(
    tiny, tmp_path, capsys, monkeypatch
):
    import fruitnet.engine.final_plots as final_plots

    monkeypatch.setattr(final_plots.cv2, "imwrite", lambda *args, **kwargs: False)
    result = _train(tiny, tmp_path / "runs", "epochs=1", "plots=true")
    err = capsys.readouterr().err
    assert "warning: plots not written (cannot write" in err and "val_predictions.jpg" in err
    assert load_checkpoint(result.last)["epoch"] == 0 and result.best is not None
