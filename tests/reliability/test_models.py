"""Bad model YAMLs and broken checkpoints: a one-line error naming the layer, value or tensor."""

from __future__ import annotations

import copy
import random
import re
from pathlib import Path

import pytest
import torch
import yaml

import fruitnet
from fruitnet.cli import main
from fruitnet.errors import CheckpointError, ModelConfigError
from fruitnet.models.builder import MAX_CHANNELS, MAX_REPEATS
from fruitnet.models.checkpoint import load_checkpoint, model_from_checkpoint, save_checkpoint

pytestmark = pytest.mark.usefixtures("one_torch_thread")

#: Strides 8 and 16, with an Upsample and a Concat: builds in milliseconds.
TINY = {
    "nc": 2,
    "scales": {"n": [1.0, 1.0, 1024]},
    "backbone": [
        [-1, 1, "Conv", [16, 3, 2]],  # 0 /2
        [-1, 1, "Conv", [16, 3, 2]],  # 1 /4
        [-1, 1, "Conv", [16, 3, 2]],  # 2 /8
        [-1, 1, "Conv", [32, 3, 2]],  # 3 /16
    ],
    "head": [
        [-1, 1, "nn.Upsample", [None, 2, "nearest"]],  # 4
        [[-1, 2], 1, "Concat", [1]],  # 5
        [-1, 1, "C2f", [16]],  # 6
        [[6, 3], 1, "Detect", ["nc"]],  # 7
    ],
}


def _tiny(**changes) -> dict:
    cfg = copy.deepcopy(TINY)
    for key, value in changes.items():
        if key.startswith("layer"):
            index = int(key[5:])
            part, j = ("backbone", index) if index < 4 else ("head", index - 4)
            cfg[part][j] = value
        else:
            cfg[key] = value
    return cfg


def _write(tmp_path: Path, cfg: dict, name: str = "bad.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(cfg))
    return path


def test_tiny_model_builds():
    model = fruitnet.build_model(TINY)
    assert model.stride.tolist() == [8.0, 16.0]


# Each case: the YAML change, then what the message must say (after "<source>: ").
BAD_YAMLS = {
    "scales_not_a_list": (
        {"scales": {"n": 5}},
        r"scales\.n must be \[depth, width, max_channels\], got 5",
    ),
    "scales_two_numbers": (
        {"scales": {"n": [1.0, 1.0]}},
        r"scales\.n must be \[depth, width, max_channels\], got \[1\.0, 1\.0\]",
    ),
    "width_zero": ({"scales": {"n": [1.0, 0, 1024]}}, r"scales\.n: width must be > 0, got 0"),
    "width_negative": (
        {"scales": {"n": [1.0, -0.5, 1024]}},
        r"scales\.n: width must be > 0, got -0\.5",
    ),
    "width_nan": (
        {"scales": {"n": [1.0, float("nan"), 1024]}},
        r"scales\.n: width must be > 0, got nan",
    ),
    "max_channels_zero": (
        {"scales": {"n": [1.0, 1.0, 0]}},
        r"scales\.n: max_channels must be > 0, got 0",
    ),
    "width_multiple_zero": (
        {"scales": None, "width_multiple": 0.0},
        r"width_multiple must be > 0, got 0\.0",
    ),
    "depth_multiple_text": (
        {"scales": None, "depth_multiple": "a"},
        r"depth_multiple must be > 0, got 'a'",
    ),
    "nc_zero": ({"nc": 0}, r"nc must be an integer in \[1, 65536\], got 0"),
    "nc_negative": ({"nc": -3}, r"nc must be an integer in \[1, 65536\], got -3"),
    "kernel_zero": (
        {"layer1": [-1, 1, "Conv", [16, 0, 2]]},
        r"layer 1 \(Conv\): kernel_size 0 .*must be >= 1",
    ),
    "stride_zero": (
        {"layer1": [-1, 1, "Conv", [16, 3, 0]]},
        r"layer 1 \(Conv\): stride 0 .*must be >= 1",
    ),
    "concat_mismatch": (
        {"layer5": [[-1, 1], 1, "Concat", [1]]},
        r"layer 5 \(Concat\): .*\[1, 32, 32, 32\], \[1, 16, 64, 64\]",
    ),
    "upsample_zero": (
        {"layer4": [-1, 1, "nn.Upsample", [None, 0, "nearest"]]},
        r"layer 4 \(Upsample\): scale_factor must be in \(0, 64\], got 0",
    ),
    "upsample_huge": (
        {"layer4": [-1, 1, "nn.Upsample", [None, 1000000, "nearest"]]},
        r"layer 4 \(Upsample\): scale_factor must be in \(0, 64\], got 1000000",
    ),
    "repeats_huge": (
        {"layer6": [-1, 10_000_000, "C2f", [16]]},
        rf"layer 6 \(C2f\): 10000000 repeats .*more than {MAX_REPEATS}",
    ),
    "width_huge": (
        {"scales": {"n": [1.0, 1e5, 1024]}},
        rf"layer 0 \(Conv\): 1600000 output channels .*more than {MAX_CHANNELS}",
    ),
}


@pytest.mark.parametrize("change, message", BAD_YAMLS.values(), ids=BAD_YAMLS.keys())
def test_bad_model_yaml_names_file_layer_and_value(tmp_path, change, message):
    cfg = _tiny(**change)
    if cfg.get("scales") is None:
        cfg.pop("scales")
    path = _write(tmp_path, cfg)
    with pytest.raises(ModelConfigError) as err:
        fruitnet.build_model(path)
    text = str(err.value)
    assert text.startswith(f"{path}: "), text
    assert re.search(message, text), text
    assert "\n" not in text


def test_bad_model_yaml_on_the_command_line_is_one_line(tmp_path, capsys):
    path = _write(tmp_path, _tiny(layer5=[[-1, 1], 1, "Concat", [1]]))
    assert main(["info", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {path}: layer 5 (Concat): "), err


def test_info_imgsz_is_checked_and_rounded_to_the_stride(tmp_path, capsys):
    path = _write(tmp_path, TINY, "tiny.yaml")
    assert main(["info", str(path), "--imgsz", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: --imgsz must be an integer in [1, 8192], got 0"], err
    assert main(["info", str(path), "--imgsz", "100"]) == 0  # the Concat needs a multiple of 16
    out, err = capsys.readouterr()
    assert "--imgsz 100 is not a multiple of the model stride 16; using 112" in err
    assert "GFLOPs at 112:" in out


def test_repeats_and_channels_at_the_bounds_are_accepted():
    # The bounds refuse only what cannot be meant: the shipped models are far inside them.
    wide = _tiny(scales={"n": [1.0, 1.0, 1e9]}, layer3=[-1, 1, "Conv", [MAX_CHANNELS, 1, 2]])
    assert fruitnet.build_model(wide).model[3].conv.out_channels == MAX_CHANNELS
    deep = fruitnet.build_model(_tiny(layer6=[-1, MAX_REPEATS, "C2f", [16]]))
    assert len(deep.model[6].m) == MAX_REPEATS
    wide["backbone"][3] = [-1, 1, "Conv", [MAX_CHANNELS + 1, 1, 2]]
    with pytest.raises(ModelConfigError, match=rf"layer 3 \(Conv\): {MAX_CHANNELS + 8} output"):
        fruitnet.build_model(wide)
    with pytest.raises(ModelConfigError, match=rf"layer 6 \(C2f\): {MAX_REPEATS + 1} repeats"):
        fruitnet.build_model(_tiny(layer6=[-1, MAX_REPEATS + 1, "C2f", [16]]))


def test_training_a_model_without_head_is_one_line_exit_2(tmp_path, capsys):
    data = fruitnet.data.generate_dataset(tmp_path / "ds", train=4, val=2, imgsz=64, workers=0)
    headless = _write(
        tmp_path, {"nc": 1, "backbone": TINY["backbone"], "head": []}, "headless.yaml"
    )
    argv = ["train", str(headless), "--data", str(data), "--epochs", "1", "--imgsz", "64",
            "--batch", "2", "--workers", "0", "--project", str(tmp_path / "runs")]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"error: {headless}: the last layer must be a detection head"), err
    with pytest.raises(ModelConfigError, match="the last layer must be a detection head"):
        overrides = [f"data={data}", "epochs=1", "imgsz=64", f"project={tmp_path / 'runs'}"]
        fruitnet.engine.trainer.train(headless, overrides)


# ---------------------------------------------------------------------------------- checkpoints


@pytest.fixture(scope="module")
def tiny_payload() -> dict:
    torch.manual_seed(0)
    model = fruitnet.build_model(TINY, names=["apple", "leaf"])
    return {"model_yaml": model.config(), "state_dict": model.state_dict(), "names": model.names,
            "imgsz": 64}  # fmt: skip


def _save(tmp_path: Path, payload: dict, name: str = "w.pt") -> Path:
    return save_checkpoint(tmp_path / name, payload)


def test_good_checkpoint_round_trips(tmp_path, tiny_payload):
    path = _save(tmp_path, tiny_payload)
    model = model_from_checkpoint(path)
    assert model.names == {0: "apple", 1: "leaf"} and model.stride.tolist() == [8.0, 16.0]
    state = tiny_payload["state_dict"]
    assert all(torch.equal(v, state[k]) for k, v in model.state_dict().items())


@pytest.mark.parametrize("where", ["state_dict", "ema"])
def test_nan_weights_are_refused_at_load_naming_the_tensor(tmp_path, tiny_payload, where):
    state = {k: v.clone() for k, v in tiny_payload["state_dict"].items()}
    state["model.2.conv.weight"][0, 0, 0, 0] = float("nan")
    state["model.6.cv1.conv.weight"].fill_(float("inf"))
    payload = {**tiny_payload, where: state}
    if where == "ema":
        payload["state_dict"] = tiny_payload["state_dict"]
    path = _save(tmp_path, payload)
    expected = rf"{re.escape(str(path))}: {where}\['model\.2\.conv\.weight'\] has 1 non-finite"
    with pytest.raises(CheckpointError, match=expected):
        load_checkpoint(path)
    with pytest.raises(CheckpointError, match=rf"{where}\['model\.2\.conv\.weight'\]"):
        model_from_checkpoint(payload)  # an in-memory checkpoint is checked too


def _broken(payload: dict, change: str) -> dict:
    payload = copy.deepcopy(payload)
    if change == "names_count":
        payload["names"] = {0: "apple", 1: "leaf", 2: "pear"}
    elif change == "names_empty":
        payload["names"] = {}
    elif change == "names_ids":
        payload["names"] = {0: "apple", 5: "leaf"}
    elif change == "stride_zero":
        payload["model_yaml"]["backbone"][1] = [-1, 1, "Conv", [16, 3, 0]]
    elif change == "no_state_dict":
        del payload["state_dict"]
    elif change == "empty_state_dict":
        payload["state_dict"] = {}
    elif change == "imgsz_negative":
        payload["imgsz"] = -64
    elif change == "nc_and_weights_disagree":  # names and model_yaml agree, the weights do not
        payload["names"] = {0: "apple", 1: "leaf", 2: "pear"}
        payload["model_yaml"]["nc"] = 3
    elif change == "model_yaml_missing":
        del payload["model_yaml"]
    return payload


BAD_CHECKPOINTS = {
    "names_count": r"'names' has 3 entries but the model was built for nc=2",
    "names_empty": r"'names' is empty",
    "names_ids": r"'names' ids must be 0\.\.1, got \[0, 5\]",
    "stride_zero": r"model_yaml cannot be built: .*layer 1 \(Conv\): stride 0",
    "no_state_dict": r"no 'state_dict' entry",
    "empty_state_dict": r"'state_dict' holds no tensors",
    "imgsz_negative": r"imgsz must be an integer in \[1, 8192\], got -64",
    "nc_and_weights_disagree": r"model\.7\.cv3\.0\.2\.weight has shape \[2, 16, 1, 1\] in the "
    r"weights but \[3, 16, 1, 1\] in the model",
    "model_yaml_missing": r"no 'model_yaml' entry",
}


@pytest.mark.parametrize("change, message", BAD_CHECKPOINTS.items(), ids=BAD_CHECKPOINTS.keys())
def test_inconsistent_checkpoint_is_one_clear_error(tmp_path, tiny_payload, change, message):
    path = _save(tmp_path, _broken(tiny_payload, change))
    with pytest.raises(CheckpointError) as err:
        model_from_checkpoint(load_checkpoint(path))
    text = str(err.value)
    assert text.startswith(f"{path}: "), text
    assert re.search(message, text), text
    assert "\n" not in text


def test_inconsistent_checkpoint_on_the_command_line_is_one_line(tmp_path, tiny_payload, capsys):
    path = _save(tmp_path, _broken(tiny_payload, "names_count"))
    assert main(["val", "--weights", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'names' has 3 entries" in err[0], err


def _torch_error(path: Path) -> str:
    try:
        torch.load(path, weights_only=True)
    except Exception as err:  # noqa: BLE001 (whatever torch says)
        return str(err)
    raise AssertionError(f"{path} loaded")


@pytest.mark.parametrize("kind", ["random", "text", "truncated", "empty", "pickled_module"])
def test_unreadable_file_message_is_whole_sentences(tmp_path, tiny_payload, kind):
    path = tmp_path / f"{kind}.pt"
    if kind == "random":
        path.write_bytes(random.Random(0).randbytes(4096))
    elif kind == "text":
        path.write_text("hello world\n")  # torch raises a bare KeyError on this one
    elif kind == "truncated":
        whole = _save(tmp_path, tiny_payload).read_bytes()
        path.write_bytes(whole[: len(whole) // 2])
    elif kind == "empty":
        path.write_bytes(b"")
    else:
        torch.save(torch.nn.Linear(2, 2), path)
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(path)
    text = str(err.value)
    assert "\n" not in text and "\x1b" not in text, text
    assert text.startswith(f"{path}: not a fruitnet checkpoint ("), text
    assert text.endswith(
        "Ultralytics/YOLOv5 .pt files can be converted with tools/import_weights.py"
    )
    reason = re.search(r"cannot be read safely: (.*)\)\. Ultralytics", text).group(1)
    if kind == "empty":
        assert reason == "the file is empty"
        return
    # The reason is whole sentences of torch's own message: nothing cut in the middle.
    said = " ".join(_torch_error(path).split())
    if kind == "text":  # torch's bare KeyError('101') is named as such
        assert reason == f"not a torch file, KeyError: {said}", reason
    else:
        assert re.search(re.escape(reason) + r"(\.|\s|$)", said), reason
    assert len(reason) >= 10 and "Weights only load failed" not in reason, reason
