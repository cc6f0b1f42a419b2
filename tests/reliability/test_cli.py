"""The ``fruitnet`` command under bad input and faults: exit 2 with one ``error:`` line, never a
traceback, never a silent wrong answer.

Covers the predict / export / benchmark thresholds and sizes, export faults (opset, batch, output
path, a corrupt calibration image, what a failed INT8 export leaves behind), a prediction folder
holding an unreadable image, ablation names that would write outside the output folder, and a
fuzz of every mode with bad arguments (in-process through :func:`fruitnet.cli.main`, and a few in
a subprocess to show that no traceback reaches the terminal).
"""

from __future__ import annotations

import json
import math
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import onnx
import pytest
import yaml

import fruitnet
import fruitnet.engine.trainer
from fruitnet.ablation.spec import Variant, expand, load_ablation
from fruitnet.cli import COMMANDS, main
from fruitnet.errors import AblationError, ConfigError
from fruitnet.export.metadata import read_metadata
from fruitnet.export.onnx_export import MAX_OPSET, MIN_INT8_OPSET, MIN_OPSET, export, export_onnx
from fruitnet.inference.onnx_runtime import OnnxDetector
from fruitnet.inference.predictor import Predictor, load
from fruitnet.inference.sources import predict_source
from fruitnet.models.checkpoint import save_checkpoint

pytestmark = pytest.mark.usefixtures("one_torch_thread")

#: Strides 8 and 16, with an Upsample and a Concat (what low opsets cannot export): builds and
#: exports in well under a second.
TINY = {
    "nc": 1,
    "backbone": [
        [-1, 1, "Conv", [8, 3, 2]],  # 0 /2
        [-1, 1, "Conv", [8, 3, 2]],  # 1 /4
        [-1, 1, "Conv", [8, 3, 2]],  # 2 /8
        [-1, 1, "Conv", [16, 3, 2]],  # 3 /16
    ],
    "head": [
        [-1, 1, "nn.Upsample", [None, 2, "nearest"]],  # 4
        [[-1, 2], 1, "Concat", [1]],  # 5
        [[5, 3], 1, "Detect", ["nc"]],  # 6
    ],
}
IMGSZ = 64


def _tiny_model():
    return fruitnet.build_model(TINY, names=["apple"])


def _noise(seed: int, h: int = 48, w: int = 64) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 255, (h, w, 3), dtype=np.uint8)


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> SimpleNamespace:
    """The inputs of every test: good ones and broken ones, made once."""
    root = tmp_path_factory.mktemp("cli")
    model = _tiny_model()
    weights = root / "w.pt"
    save_checkpoint(weights, {"model_yaml": model.config(), "state_dict": model.state_dict(),
                              "names": model.names, "imgsz": IMGSZ})  # fmt: skip
    tiny_yaml = root / "tiny.yaml"
    tiny_yaml.write_text(yaml.safe_dump(TINY))
    junk = root / "junk.pt"
    junk.write_bytes(np.random.default_rng(0).bytes(4096))  # random bytes named .pt
    corrupt = root / "corrupt.yaml"
    corrupt.write_text("name: [1, 2\nmodel: {\n")
    adir, empty = root / "adir", root / "empty"
    adir.mkdir()
    empty.mkdir()
    blocker = root / "blocker"  # a regular file: nothing can be created under it
    blocker.write_text("not a folder\n")
    images = root / "images"  # three good images and a corrupt one
    images.mkdir()
    for i in range(3):
        cv2.imwrite(str(images / f"good{i}.jpg"), _noise(i))
    (images / "bad.jpg").write_bytes(b"\xff\xd8\xff this is not a jpeg")
    only_bad = root / "only_bad"
    only_bad.mkdir()
    for name in ("a.jpg", "b.png"):
        (only_bad / name).write_bytes(b"\x89PNG truncated")
    bad_jpg = only_bad / "a.jpg"
    data = fruitnet.data.generate_dataset(root / "data", train=2, val=2, imgsz=IMGSZ, workers=0)
    onnx_path = export_onnx(_tiny_model(), root / "tiny.onnx", imgsz=IMGSZ)
    return SimpleNamespace(root=root, weights=weights, tiny_yaml=tiny_yaml, junk=junk,
                           corrupt=corrupt, adir=adir, empty=empty, blocker=blocker,
                           images=images, only_bad=only_bad, bad_jpg=bad_jpg, data=data,
                           onnx=onnx_path, missing=root / "missing")  # fmt: skip


def _run(argv: list[str], capsys) -> tuple[int, list[str], str]:
    """``fruitnet ARGV`` in-process: (exit status, stderr lines, stdout); argparse's exit too."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exit_:
        code = exit_.code
    captured = capsys.readouterr()
    return code, captured.err.strip().splitlines(), captured.out


def _assert_error(argv: list[str], capsys, *words: str) -> str:
    code, err, _ = _run(argv, capsys)
    assert code == 2, (argv, err)
    assert len(err) == 1 and err[0].startswith("error: "), (argv, err)
    for word in words:
        assert word in err[0], (word, err[0])
    return err[0]


def _tree(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


# --- 11. thresholds and sizes: predict, export, benchmark ------------------------------------

BAD_THRESHOLDS = [({"conf": 2.0}, "conf"), ({"conf": math.nan}, "conf"), ({"iou": -1.0}, "iou"),
                  ({"max_det": 0}, "max_det"), ({"iou": math.inf}, "iou")]  # fmt: skip


@pytest.mark.parametrize("kwargs,key", BAD_THRESHOLDS)
def test_predictor_and_onnx_detector_refuse_bad_thresholds(kwargs, key, files):
    with pytest.raises(ConfigError, match=rf"predict: {key} must be"):
        Predictor(_tiny_model(), IMGSZ, **kwargs)
    with pytest.raises(ConfigError, match=rf"predict: {key} must be"):
        OnnxDetector(files.onnx, **kwargs)


@pytest.mark.parametrize("imgsz", [0, -64, 100_000, 64.5])
def test_predictor_refuses_bad_sizes(imgsz, files):
    with pytest.raises(ConfigError, match=r"imgsz must be an integer in \[1, 8192\]"):
        Predictor(_tiny_model(), imgsz)
    with pytest.raises(ConfigError, match=r"imgsz must be an integer"):
        load(files.weights, imgsz=imgsz)  # 0 used to mean "the training size", silently


def test_predictor_rounds_a_size_up_to_the_stride_with_a_notice(files, capsys):
    assert Predictor(_tiny_model(), 70).imgsz == 80  # stride 16
    assert "imgsz 70 is not a multiple of the model stride 16; using 80" in capsys.readouterr().err
    assert load(files.weights).imgsz == IMGSZ and not capsys.readouterr().err  # the training size


@pytest.mark.parametrize("kwargs,key", BAD_THRESHOLDS)
def test_export_refuses_bad_thresholds_and_writes_nothing(kwargs, key, tmp_path):
    with pytest.raises(ConfigError, match=rf"export: {key} must be"):
        export_onnx(_tiny_model(), tmp_path / "m.onnx", imgsz=IMGSZ, nms=True, **kwargs)
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("imgsz", [0, -64, 100_000, (64, 0), (64, 99_999)])
def test_export_refuses_bad_sizes(imgsz, tmp_path):
    with pytest.raises(ConfigError, match=r"imgsz must be an integer in \[1, 8192\]"):
        export_onnx(_tiny_model(), tmp_path / "m.onnx", imgsz=imgsz)
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("imgsz", [0, -64, 100_000])
def test_export_of_weights_refuses_bad_sizes(imgsz, files, tmp_path):
    with pytest.raises(ConfigError, match=r"imgsz must be an integer in \[1, 8192\]"):
        export(files.weights, out=tmp_path / "m.onnx", imgsz=imgsz)  # 0 meant the training size
    assert not list(tmp_path.iterdir())


def test_benchmark_refuses_bad_sizes_and_thresholds_before_any_work(files):
    from fruitnet.benchmark.speed import benchmark_models

    cases = [({"imgsz": 0}, r"imgsz must be an integer in \[1, 8192\], got 0"),
             ({"imgsz": 100_000}, r"imgsz must be an integer in \[1, 8192\], got 100000"),
             ({"conf": 2.0}, r"benchmark: conf must be a number in \[0, 1\], got 2.0"),
             ({"iou": math.nan}, r"benchmark: iou must be a number in \[0, 1\], got nan"),
             ({"threads": -2}, r"threads must be a positive integer, got -2"),
             ({"runs": 0}, r"runs must be a positive integer, got 0"),
             ({"batch": 0}, r"batch must be a positive integer, got 0"),
             ({"warmup": -1}, r"warmup must be an integer >= 0, got -1")]  # fmt: skip
    for kwargs, match in cases:
        with pytest.raises(ConfigError, match=match):
            benchmark_models([files.missing], nc=1, **kwargs)  # refused before the file is read


def test_benchmark_rounds_the_size_once_for_both_runtimes(files, capsys):
    from fruitnet.benchmark.speed import benchmark_models

    rows = benchmark_models([files.tiny_yaml], imgsz=70, nc=1, runs=2, warmup=0, threads=1)
    assert [(r.runtime, r.imgsz) for r in rows] == [("torch", 80), ("onnx", 80)]
    assert capsys.readouterr().err.count("using 80") == 1


# --- 12. export faults: opset, batch, output path, calibration images ------------------------


def _opset(path: Path) -> int:
    return next(o.version for o in onnx.load(str(path)).opset_import if o.domain in ("", "ai.onnx"))


@pytest.mark.parametrize("opset,nms", [(MIN_OPSET, True), (MAX_OPSET, False)])
def test_export_works_at_both_ends_of_the_supported_opsets(opset, nms, files, tmp_path, capsys):
    out = tmp_path / "m.onnx"
    argv = ["export", "--weights", files.weights, "--opset", opset, "--out", out]
    code, err, stdout = _run([*argv, *(["--nms", "--conf", "0"] if nms else [])], capsys)
    assert code == 0 and not err and stdout.strip() == str(out)
    assert _opset(out) == opset and read_metadata(out)["nms"] is nms
    det = OnnxDetector(out, conf=0.0).predict(_noise(0))
    assert det.boxes.shape[1] == 4 and len(det) > 0  # conf 0: an untrained model still boxes


def test_export_help_states_the_supported_opsets(capsys):
    with pytest.raises(SystemExit):
        main(["export", "--help"])
    assert f"ONNX opset, {MIN_OPSET} to {MAX_OPSET}" in " ".join(capsys.readouterr().out.split())


@pytest.mark.parametrize("opset", [5, MIN_OPSET - 1, MAX_OPSET + 1, 99])
def test_export_refuses_unsupported_opsets(opset, files, tmp_path, capsys):
    argv = ["export", "--weights", files.weights, "--opset", opset, "--out", tmp_path / "m.onnx"]
    _assert_error(argv, capsys, f"opset {opset} is not supported", f"{MIN_OPSET} to {MAX_OPSET}")
    assert not list(tmp_path.iterdir())


def test_int8_export_needs_an_opset_with_per_channel_quantisation(files, tmp_path, capsys):
    argv = ["export", "--weights", files.weights, "--int8", "--calib", files.images, "--opset",
            MIN_INT8_OPSET - 1, "--out", tmp_path / "q.onnx"]  # fmt: skip
    _assert_error(argv, capsys, f"--int8 needs opset {MIN_INT8_OPSET} or later")
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("flag,value,words", [
    ("--batch", 0, "batch must be a positive integer, got 0"),
    ("--batch", -1, "batch must be a positive integer, got -1"),
    ("--calib-images", 0, "calib_images must be a positive integer, got 0"),
    ("--calib-images", -1, "calib_images must be a positive integer, got -1"),
])  # fmt: skip
def test_export_refuses_bad_counts(flag, value, words, files, tmp_path, capsys):
    argv = ["export", "--weights", files.weights, "--int8", "--calib", files.images, flag, value,
            "--out", tmp_path / "q.onnx"]  # fmt: skip
    _assert_error(argv, capsys, words)
    assert not list(tmp_path.iterdir())


def test_export_refuses_an_output_it_cannot_write(files, tmp_path, capsys):
    under_file = files.blocker / "m.onnx"
    _assert_error(["export", "--weights", files.weights, "--out", under_file], capsys,
                  f"{under_file}: cannot write the exported model")  # fmt: skip
    _assert_error(["export", "--weights", files.weights, "--out", files.adir], capsys,
                  f"{files.adir}: is a folder; give the .onnx file to write")  # fmt: skip
    assert not list(files.adir.iterdir()) and files.blocker.read_text() == "not a folder\n"


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root ignores permissions")
def test_export_refuses_a_read_only_folder(files, tmp_path, capsys):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o500)
    try:
        _assert_error(["export", "--weights", files.weights, "--out", folder / "m.onnx"], capsys,
                      "cannot write the exported model")  # fmt: skip
    finally:
        folder.chmod(0o700)


def test_int8_skips_a_corrupt_calibration_image_with_a_notice(files, tmp_path, capsys):
    out = tmp_path / "q.onnx"
    argv = ["export", "--weights", files.weights, "--int8", "--calib", files.images, "--out", out]
    code, err, stdout = _run(argv, capsys)
    assert code == 0, err
    notices = [line for line in err if not line.startswith("INT8 speed-up")]
    reason = "cannot decode image (not an image file or corrupt)"
    assert notices == [f"warning: skipped calibration image {files.images / 'bad.jpg'}: {reason}"]
    assert read_metadata(out)["calib_images"] == 3 and stdout.strip() == str(out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["q.fp32.onnx", "q.onnx"]


def test_int8_calibration_counts_only_readable_images(files, tmp_path, capsys):
    path = export(files.weights, out=tmp_path / "q.onnx", int8=True, calib=files.images,
                  calib_images=3)  # fmt: skip
    assert read_metadata(path)["calib_images"] == 3  # bad.jpg sorts first: three good ones used
    assert capsys.readouterr().err.count("warning: skipped calibration image") == 1


# --- 14. a failed INT8 / FP16 export leaves nothing of its own behind ------------------------


def test_int8_refuses_a_folder_of_unreadable_images_and_leaves_nothing(files, tmp_path, capsys):
    argv = ["export", "--weights", files.weights, "--int8", "--calib", files.only_bad, "--out",
            tmp_path / "new" / "folder" / "q.onnx"]  # fmt: skip
    _assert_error(argv, capsys, f"{files.only_bad}: no readable calibration image",
                  f"{files.bad_jpg}: cannot decode")  # fmt: skip
    assert not list(tmp_path.iterdir())  # no q.fp32.onnx, partial q.onnx, temporary file or folder


@pytest.mark.parametrize("kind", ["int8", "half"])
def test_failed_quantisation_keeps_the_previous_good_files(kind, files, tmp_path, monkeypatch):
    import onnxruntime.quantization
    import onnxruntime.transformers.float16

    out = tmp_path / "q.onnx"
    options = {"int8": True, "calib": files.images} if kind == "int8" else {"half": True}
    export(files.weights, out=out, **options)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    assert sorted(before) == ["q.fp32.onnx", "q.onnx"]

    def broken(model, output=None, *args, **kwargs):
        if output is not None:
            Path(output).write_bytes(b"half-written")  # as a crash mid-write would leave it
        raise RuntimeError("quantisation failed")

    if kind == "int8":
        monkeypatch.setattr(onnxruntime.quantization, "quantize_static", broken)
    else:
        monkeypatch.setattr(onnxruntime.transformers.float16, "convert_float_to_float16", broken)
    with pytest.raises(RuntimeError, match="quantisation failed"):
        export(files.weights, out=out, imgsz=32, **options)  # another size: other bytes
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


# --- 15. predict on a folder with an unreadable image ----------------------------------------


def test_predict_skips_an_unreadable_image_and_reports_it(files, tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["predict", "--weights", files.weights, "--source", files.images, "--out", out]
    code, err, stdout = _run(argv, capsys)
    assert code == 0, err
    reason = "cannot decode image (not an image file or corrupt)"
    assert err == [f"warning: skipped {files.images / 'bad.jpg'}: {reason}"]
    saved = json.loads((out / "predictions.json").read_text())
    assert [r["image"] for r in saved["images"]] == ["good0.jpg", "good1.jpg", "good2.jpg"]
    assert saved["skipped"] == [{"image": "bad.jpg", "error": f"{files.images / 'bad.jpg'}: "
                                 f"{reason}"}]  # fmt: skip
    assert sorted(p.name for p in out.glob("*.jpg")) == ["good0.jpg", "good1.jpg", "good2.jpg"]
    assert stdout.startswith("3 images, ") and "1 skipped" in stdout


def test_predict_fails_only_when_no_image_is_readable(files, tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["predict", "--weights", files.weights, "--source", files.only_bad, "--out", out]
    _assert_error(argv, capsys, f"{files.only_bad}: none of the 2 images could be read",
                  f"{files.bad_jpg}: cannot decode")  # fmt: skip
    assert not (out / "predictions.json").exists()
    predictor = load(files.weights)
    result = predict_source(predictor, files.images, tmp_path / "api", save_images=False)
    assert len(result["images"]) == 3 and [s["image"] for s in result["skipped"]] == ["bad.jpg"]
    clean = predict_source(predictor, files.images / "good0.jpg", tmp_path / "one")
    assert clean["skipped"] == [] and len(clean["images"]) == 1


# --- 16. ablation names stay inside the output folder ----------------------------------------


def _ablation(files, folder: Path, **changes) -> Path:
    spec = {"name": "tiny", "model": {"cfg": str(files.tiny_yaml)},
            "data": {"synthetic": {"kind": "apple", "train": 2, "val": 1, "imgsz": IMGSZ}},
            "benchmark": {"imgsz": IMGSZ, "runtime": "torch", "runs": 1, "warmup": 0},
            "groups": [{"name": "baseline", "patches": []}], **changes}  # fmt: skip
    path = folder / "ablation.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


@pytest.mark.parametrize("changes,key,value", [
    ({"name": "../../../escape"}, "name", "../../../escape"),
    ({"name": "/tmp/abs"}, "name", "/tmp/abs"),
    ({"name": ".."}, "name", ".."),
    ({"name": ""}, "name", ""),
    ({"name": ["a"]}, "name", ["a"]),
    ({"groups": [{"name": "..", "patches": []}]}, "groups[0].name", ".."),
    ({"groups": [{"name": "ok"}, {"name": ".", "patches": []}]}, "groups[1].name", "."),
    ({"groups": [{"name": "/", "patches": []}]}, "groups[0].name", "/"),
])  # fmt: skip
def test_ablation_names_that_are_not_one_folder_are_refused(changes, key, value, files, tmp_path,
                                                            capsys, monkeypatch):  # fmt: skip
    work = tmp_path / "a" / "b" / "c"  # runs/ablations/../../../escape would be tmp_path/a/escape
    work.mkdir(parents=True)
    path = _ablation(files, work, **changes)
    monkeypatch.chdir(work)
    before = _tree(tmp_path)
    with pytest.raises(AblationError, match=rf"{key} {value!r}".replace("[", r"\[")):
        load_ablation(path)
    _assert_error(["ablate", path, "--no-train"], capsys, f"{key} {value!r}")
    assert _tree(tmp_path) == before  # nothing written anywhere


def test_ablation_group_names_become_one_folder_inside_out(files, tmp_path, capsys):
    groups = [{"name": "a/../../b", "patches": []}, {"name": "+x..", "patches": []}]
    path = _ablation(files, tmp_path, groups=groups)
    out = tmp_path / "runs" / "out"
    code, err, _ = _run(["ablate", path, "--no-train", "--out", out], capsys)
    assert code == 0, err
    outside = _tree(tmp_path) - {"ablation.yaml", "runs"}
    assert all(p == "runs/out" or p.startswith("runs/out/") for p in outside), sorted(outside)
    assert sorted(p.name for p in (out / "trials").iterdir()) == ["+x..", "a_.._.._b"]
    assert [v.slug for v in expand(load_ablation(path))] == ["a_.._.._b", "+x.."]
    assert Variant("..", {}).slug not in (".", "..") and Variant(".", {}).slug not in (".", "..")


# --- fuzz: every mode with bad arguments ------------------------------------------------------

#: argparse's own usage error (a usage line and ``fruitnet MODE: error: ...``), not run().
USAGE = "usage"
#: Per mode: (arguments as a shell would split them, words the one ``error:`` line must hold, or
#: USAGE). Placeholders name the
#: ``files`` fixture: {w} a good checkpoint, {junk} random bytes named .pt, {yaml} a corrupt YAML,
#: {dir} an empty folder, {blk} a regular file (nothing can be created under it), {imgs} three
#: good images and a corrupt one, {bad} a corrupt image, {data} a small dataset, {tiny} a model
#: YAML, {miss} a path that does not exist.
FUZZ = {
    "train": [
        ("{miss}.yaml", ["missing.yaml"]),
        ("{yaml}", ["corrupt.yaml", "invalid YAML"]),
        ("{dir}", ["adir"]),
        ("--data {miss}.yaml", ["missing.yaml"]),
        ("--data {yaml}", ["corrupt.yaml"]),
        ("--data {junk}", ["junk.pt"]),
        ("epochz=3 --data {data}", ["epochz"]),
        ("--epochs x", USAGE),
        ("--epochs -1 --data {data}", ["epochs"]),
        ("--imgsz 0 --data {data}", ["imgsz"]),
        ("--batch 0 --data {data}", ["batch"]),
        ("--resume {junk}", ["junk.pt"]),
        ("--resume {miss}.pt", ["missing.pt"]),
        ("--data {data} --device bogus", ["bogus"]),
        ("'' --data {data}", []),
    ],
    "val": [
        ("--weights {miss}.pt", ["missing.pt"]),
        ("--weights {junk}", ["junk.pt"]),
        ("--weights {dir}", ["adir"]),
        ("--weights {yaml}", ["corrupt.yaml"]),
        ("--weights {w} --data {data} --conf nan", ["conf", "nan"]),
        ("--weights {w} --data {data} --conf 2", ["conf", "2"]),
        ("--weights {w} --data {data} --iou -1", ["iou", "-1"]),
        ("--weights {w} --data {data} --imgsz 0", ["imgsz", "0"]),
        ("--weights {w} --data {data} --batch 0", ["batch"]),
        ("--weights {w} --data {yaml}", ["corrupt.yaml"]),
        ("--coco-gt {miss}.json --coco-dt {miss}.json", ["missing.json"]),
        ("--coco-gt {yaml} --coco-dt {yaml}", ["corrupt.yaml"]),
        ("--split bogus", USAGE),
        ("--batch x", USAGE),
    ],
    "predict": [
        ("--weights {miss}.pt --source {imgs}", ["missing.pt"]),
        ("--weights {junk} --source {imgs}", ["junk.pt"]),
        ("--weights {dir} --source {imgs}", ["adir"]),
        ("--weights {yaml} --source {imgs}", ["corrupt.yaml"]),
        ("--weights '' --source {imgs}", []),
        ("--weights {w} --source {miss}.jpg", ["missing.jpg", "not found"]),
        ("--weights {w} --source ''", []),
        ("--weights {w} --source {dir}", ["adir", "no images"]),
        ("--weights {w} --source {bad}", ["a.jpg", "cannot decode"]),
        ("--weights {w} --source {imgs} --conf 2", ["conf", "2.0"]),
        ("--weights {w} --source {imgs} --conf nan", ["conf", "nan"]),
        ("--weights {w} --source {imgs} --iou -1", ["iou", "-1.0"]),
        ("--weights {w} --source {imgs} --imgsz 0", ["imgsz", "got 0"]),
        ("--weights {w} --source {imgs} --imgsz -64", ["imgsz", "got -64"]),
        ("--weights {w} --source {imgs} --imgsz 100000", ["imgsz", "100000"]),
        ("--weights {w} --source {imgs} --conf abc", USAGE),
        ("--weights {w} --source {imgs} --device bogus", ["bogus"]),
        ("--weights {w} --source {imgs} --out {blk}/out", ["blocker"]),
        ("--source {imgs}", USAGE),
    ],
    "export": [
        ("--weights {miss}.pt", ["missing.pt"]),
        ("--weights {junk}", ["junk.pt"]),
        ("--weights {yaml}", ["corrupt.yaml"]),
        ("--weights {dir}", ["adir"]),
        ("--weights ''", []),
        ("--weights {w} --opset 5", ["opset 5"]),
        ("--weights {w} --opset 99", ["opset 99"]),
        ("--weights {w} --opset x", USAGE),
        ("--weights {w} --batch 0", ["batch", "0"]),
        ("--weights {w} --batch -1", ["batch", "-1"]),
        ("--weights {w} --imgsz 0", ["imgsz", "got 0"]),
        ("--weights {w} --imgsz 100000", ["imgsz", "100000"]),
        ("--weights {w} --imgsz 64 -64", ["imgsz", "-64"]),
        ("--weights {w} --imgsz 64 64 64", ["--imgsz"]),
        ("--weights {w} --imgsz 100", ["100", "stride"]),
        ("--weights {w} --nms --conf nan", ["conf", "nan"]),
        ("--weights {w} --nms --conf 2", ["conf", "2.0"]),
        ("--weights {w} --nms --iou -1", ["iou", "-1.0"]),
        ("--weights {w} --nms --max-det 0", ["max_det", "0"]),
        ("--weights {w} --int8", ["--calib"]),
        ("--weights {w} --int8 --calib {miss}", ["missing"]),
        ("--weights {w} --int8 --calib {dir}", ["adir", "no images"]),
        ("--weights {w} --int8 --calib {only_bad}", ["no readable calibration"]),
        ("--weights {w} --int8 --half --calib {imgs}", ["--half", "--int8"]),
        ("--weights {w} --out {blk}/m.onnx", ["blocker", "cannot write"]),
        ("--weights {w} --out {dir}", ["adir", "is a folder"]),
        ("--weights {tiny} --nc 0", ["nc"]),
        ("--weights {tiny} --nc -1", ["nc"]),
    ],
    "benchmark": [
        ("{miss}.yaml", ["missing.yaml"]),
        ("{junk}", ["junk.pt"]),
        ("{yaml}", ["corrupt.yaml"]),
        ("{dir}", ["adir"]),
        ("''", []),
        ("{tiny} --nc 1 --imgsz 0", ["imgsz", "got 0"]),
        ("{tiny} --nc 1 --imgsz 100000", ["imgsz", "100000"]),
        ("{tiny} --nc 1 --runs 0", ["runs", "0"]),
        ("{tiny} --nc 1 --runs nan", USAGE),
        ("{tiny} --nc 1 --batch 0", ["batch", "0"]),
        ("{tiny} --nc 1 --warmup -1", ["warmup", "-1"]),
        ("{tiny} --nc 1 --runtime bogus", ["bogus"]),
        ("{tiny} --nc 1 --runtime ''", ["--runtime"]),
        ("{tiny} --nc 1 --runtime ,", ["--runtime"]),
        ("{tiny} --nc 1 --conf 2", ["conf", "2.0"]),
        ("{tiny} --nc 1 --conf nan", ["conf", "nan"]),
        ("{tiny} --nc 1 --threads 0", ["threads", "0"]),
        ("{tiny} --nc 1 --threads -2", ["threads", "-2"]),
        ("{tiny} --nc 0", ["nc"]),
        ("{tiny} --nc 1 --runtime torch --imgsz 64 --runs 1 --csv {blk}/b.csv", ["blocker"]),
    ],
    "ablate": [
        ("{miss}.yaml", ["missing.yaml"]),
        ("{yaml}", ["corrupt.yaml", "invalid YAML"]),
        ("{junk}", ["junk.pt"]),
        ("{dir}", ["adir"]),
        ("''", []),
        ("faster_se.yaml --jobs 0", ["--jobs"]),
        ("faster_se.yaml --jobs x", USAGE),
        ("faster_se.yaml --seeds a,b", ["--seeds"]),
        ("faster_se.yaml --set bad", ["bad", "key=value"]),
        ("faster_se.yaml --set =3", ["empty key"]),
        ("faster_se.yaml --set name=../../../escape --no-train", ["name"]),
        ("faster_se.yaml --set name= --no-train", ["name"]),
        ("faster_se.yaml --trial nope --no-train", ["nope"]),
        ("faster_se.yaml --no-train --out {blk}/abl", ["blocker"]),
    ],
    "import": [
        ("{miss}.pt --config {tiny} --out o.pt", ["missing.pt"]),
        ("{junk} --config {tiny} --out o.pt", ["junk.pt"]),
        ("{dir} --config {tiny} --out o.pt", ["adir"]),
        ("'' --config {tiny} --out o.pt", []),
        ("{w} --config {miss}.yaml --out o.pt", ["missing.yaml"]),
        ("{w} --config {yaml} --out o.pt", ["corrupt.yaml"]),
        ("{w} --config {tiny} --out {blk}/o.pt", ["blocker"]),
        ("{w} --config {tiny} --out o.pt --min-match nan", ["--min-match"]),
        ("{w} --config {tiny} --out o.pt --min-match -0.5", ["--min-match"]),
        ("{w} --config {tiny} --out o.pt --min-match 2", ["--min-match"]),
        ("{w} --config {tiny} --out o.pt --nc -1", ["nc"]),
        ("{w} --config {tiny}", USAGE),
    ],
    "check": [
        ("{miss}.yaml", ["missing.yaml"]),
        ("{yaml}", ["corrupt.yaml"]),
        ("{dir}", ["adir"]),
        ("{junk}", ["junk.pt"]),
        ("''", []),
        ("{data} --splits bogus", ["bogus"]),
        ("{data} --max-messages -1", ["--max-messages", "-1"]),
        ("{data} --max-messages x", USAGE),
    ],
    "synth": [
        ("--out {blk}/ds --train 1 --val 0 --imgsz 64 --workers 0", ["blocker"]),
        ("--out {blk} --train 1 --val 0 --imgsz 64 --workers 0", ["blocker"]),
        ("--out '' --train 1 --val 0 --imgsz 64 --workers 0", ["--out"]),
        ("--out ds --train -1 --val 1 --workers 0", ["--train", "-1"]),
        ("--out ds --val -3 --train 1 --workers 0", ["--val", "-3"]),
        ("--out ds --train 0 --val 0 --workers 0", ["no images"]),
        ("--out ds --imgsz 0 --train 1 --val 0 --workers 0", ["--imgsz", "0"]),
        ("--out ds --imgsz 100000 --train 1 --val 0 --workers 0", ["--imgsz", "100000"]),
        ("--out ds --workers -1 --train 1 --val 0 --imgsz 64", ["--workers", "-1"]),
        ("--out ds --kind pear", USAGE),
        ("--out ds --train nan", USAGE),
        ("--train 1", USAGE),
    ],
    "analyze": [
        ("--weights {miss}.pt --source {imgs}", ["missing.pt"]),
        ("--weights {junk} --source {imgs}", ["junk.pt"]),
        ("--weights {dir} --source {imgs}", ["adir"]),
        ("--weights '' --source {imgs}", []),
        ("--weights {w} --source {miss}.jpg", ["missing.jpg"]),
        ("--weights {w} --source {dir}", ["adir"]),
        ("--weights {w} --source {bad}", ["a.jpg"]),
        ("--weights {w} --source {imgs} --camera {yaml}", ["corrupt.yaml"]),
        ("--weights {w} --source {imgs} --camera {dir}", ["adir"]),
        ("--weights {w} --source {imgs} --depth {miss}", ["missing"]),
        ("--weights {w} --source {imgs} --out {blk}/an", ["blocker"]),
        ("--source {imgs}", USAGE),
    ],
    "info": [
        ("{miss}.yaml", ["missing.yaml"]),
        ("{yaml}", ["corrupt.yaml"]),
        ("{dir}", ["adir"]),
        ("{junk}", ["junk.pt"]),
        ("''", []),
        ("{tiny} --imgsz 0", ["imgsz", "0"]),
        ("{tiny} --imgsz -64", ["imgsz", "-64"]),
        ("{tiny} --imgsz x", USAGE),
        ("{tiny} --nc -1", ["nc"]),
        ("{tiny} --nc 0", ["nc"]),
        ("yolov8n.yaml --scale z", ["'z'"]),
    ],
    "active": [
        ("", USAGE),
        ("bogus", USAGE),
        ("collect --out {blk}/x --n 2 --seed 0", ["blocker", "Not a directory"]),
        ("collect --out {dir}/o --n 0 --seed 0", ["--n", "0"]),
        ("collect --out {dir}/o --n x", USAGE),
        ("train --data {miss} --project {dir} --name a", ["missing", "dataset.json"]),
        ("train --data {dir} --project {dir} --name a", ["adir", "dataset.json"]),
        ("eval --weights {junk} --episodes 1 --seed 0", ["junk.pt"]),
        ("eval --episodes 0 --seed 0", ["--episodes", "0"]),
        ("eval --weights {miss}.pt --episodes 1", ["missing.pt", "not found"]),
        ("eval --episodes 1 --policies lerned", ["lerned"]),
        ("frames --out {blk}/x --n 1 --seed 0", ["blocker"]),
    ],
}
#: Cases that still fail in code other engineers own: (mode, index) → the area and the symptom.
KNOWN: dict[tuple[str, int], str] = {}  # fuzz cases known to fail (xfail, strict)


def _fuzz_cases():
    for mode, cases in FUZZ.items():
        for i, (argv, words) in enumerate(cases):
            marks = []
            if (mode, i) in KNOWN:
                marks = [pytest.mark.xfail(strict=True, reason=KNOWN[mode, i])]
            yield pytest.param(mode, argv, words, id=f"{mode}-{i}", marks=marks)


def _fill(argv: str, files: SimpleNamespace) -> list[str]:
    names = {"w": files.weights, "junk": files.junk, "yaml": files.corrupt, "dir": files.adir,
             "blk": files.blocker, "imgs": files.images, "bad": files.bad_jpg,
             "only_bad": files.only_bad, "data": files.data, "tiny": files.tiny_yaml,
             "miss": files.missing}  # fmt: skip
    return [a.format(**names) for a in shlex.split(argv)]


def test_the_fuzz_covers_every_mode():
    assert set(FUZZ) == set(COMMANDS)
    assert all(len(cases) >= 8 for cases in FUZZ.values())
    assert all(any(w is USAGE for _, w in cases) for cases in FUZZ.values())


@pytest.mark.parametrize("mode,argv,words", list(_fuzz_cases()))
def test_fuzz_every_mode_exits_2_with_one_error_line(mode, argv, words, files, tmp_path, capsys,
                                                     monkeypatch):  # fmt: skip
    monkeypatch.delenv("FRUITNET_DEBUG", raising=False)
    monkeypatch.chdir(tmp_path)  # relative outputs (runs/, o.pt, ds) land here

    def no_training(self, *args, **kwargs):
        raise AssertionError("bad input reached training instead of being refused")

    monkeypatch.setattr(fruitnet.engine.trainer.Trainer, "fit", no_training)
    code, err, _ = _run([mode, *_fill(argv, files)], capsys)
    assert code == 2, err
    if words is USAGE:  # argparse: a usage line, then 'fruitnet MODE: error: ...'
        assert err[0].startswith(f"usage: fruitnet {mode}"), err
        # a mode with actions (fruitnet active collect ...) reports from the action's parser
        assert re.match(rf"fruitnet {mode}( \w+)?: error: ", err[-1]), err
        return
    assert len(err) == 1 and err[0].startswith("error: "), err
    for word in words:
        assert word in err[0], (word, err[0])


#: Through ``python -m fruitnet``: what reaches the terminal (each process imports torch, so a
#: few: the inference, export and ablation paths).
SUBPROCESS = [
    ("predict", "--weights {w} --source {imgs} --conf nan", "conf"),
    ("export", "--weights {w} --opset 99 --out m.onnx", "opset 99"),
    ("ablate", "faster_se.yaml --no-train --set name=../../../escape", "name"),
]


def test_no_traceback_reaches_the_terminal(files, tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "FRUITNET_DEBUG"}
    procs = {
        mode: subprocess.Popen(
            [sys.executable, "-m", "fruitnet", mode, *_fill(argv, files)],
            cwd=tmp_path,
            env=env,
            text=True,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )  # fmt: skip
        for mode, argv, _ in SUBPROCESS
    }
    for mode, _, word in SUBPROCESS:
        _, stderr = procs[mode].communicate(timeout=300)
        lines = stderr.strip().splitlines()
        assert procs[mode].returncode == 2 and "Traceback" not in stderr, (mode, stderr)
        assert len(lines) == 1 and lines[0].startswith("error: "), (mode, stderr)
        assert word in lines[0], (mode, lines[0])
    assert not list(tmp_path.iterdir())  # nothing written by a refused command
