"""Planted bad images and labels: exact counts and messages, and a loader that skips them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fruitnet.data import build_dataloader, build_dataset, load_data_config

from .conftest import write_image, write_yaml

GOOD_ROWS = [
    "0 0.5 0.5 0.2 0.2",  # 1 ok
    "0 0.5 0.5 0.2",  # 2 wrong column count
    "0 0.5 abc 0.2 0.2",  # 3 non-numeric
    "0 1.5 0.5 0.2 0.2",  # 4 out of [0, 1]
    "3 0.5 0.5 0.2 0.2",  # 5 class id >= nc
    "-1 0.5 0.5 0.2 0.2",  # 6 negative class
    "1 0.3 0.3 0.0 0.1",  # 7 zero area
    "0 0.5 0.5 0.2 0.2",  # 8 duplicate of line 1
    "1 0.2 0.25 0.1 0.1",  # 9 ok
    "1 0.1 0.1 0.3 0.1 0.3 0.3 0.1 0.3",  # 10 ok polygon
    "0 0.1 0.1 0.3 0.1 0.3",  # 11 polygon with an odd number of coordinates (6 columns)
]


@pytest.fixture()
def bad_dataset(tmp_path: Path) -> Path:
    img_dir, lab_dir = tmp_path / "images" / "train", tmp_path / "labels" / "train"
    lab_dir.mkdir(parents=True)
    good = write_image(img_dir / "good.jpg", 64, 80)
    (lab_dir / "good.txt").write_text("\n".join(GOOD_ROWS) + "\n")
    write_image(img_dir / "background.png", 50, 60, seed=1)
    (lab_dir / "background.txt").write_text("")  # empty label file = background, valid
    write_image(img_dir / "nolabel.jpg", 40, 40, seed=2)  # no label file = background
    (img_dir / "truncated.jpg").write_bytes(good[: len(good) // 2])
    broken = bytearray(good)
    broken[20:60] = bytes(np.random.default_rng(1).integers(0, 256, 40, dtype=np.uint8))
    (img_dir / "corrupt.jpg").write_bytes(bytes(broken))
    (img_dir / "empty.jpg").write_bytes(b"")
    (img_dir / "notimage.jpg").write_text("this is not an image\n")
    for stem in ("truncated", "corrupt", "empty", "notimage"):
        (lab_dir / f"{stem}.txt").write_text("0 0.5 0.5 0.1 0.1\n")
    return write_yaml(
        tmp_path / "data.yaml",
        {"path": ".", "train": "images/train", "val": "images/train", "names": ["a", "b"]},
    )


def test_report_counts_and_messages(bad_dataset: Path) -> None:
    ds = build_dataset(load_data_config(bad_dataset), "train", imgsz=64, training=False)
    rep = ds.report
    assert dict(rep.counts) == {
        "image_truncated": 1,
        "image_corrupt": 1,
        "image_empty": 1,
        "image_unreadable": 1,
        "label_columns": 1,
        "label_polygon_odd": 1,
        "label_mixed_rows": 1,
        "label_non_numeric": 1,
        "label_out_of_range": 1,
        "label_class_range": 1,
        "label_negative_class": 1,
        "label_zero_area": 1,
        "label_duplicate": 1,
        "label_empty": 1,
        "label_missing": 1,
    }
    assert (rep.n_images, rep.n_images_ok, rep.n_instances) == (7, 3, 3)
    lab = str(bad_dataset.parent / "labels" / "train" / "good.txt")
    img = bad_dataset.parent / "images" / "train"
    expected = [
        f"{lab}:2: 4 columns (expected 5 for a box or 1+2k, k>=3, for a polygon); row dropped",
        f"{lab}:3: non-numeric value 'abc'; row dropped",
        f"{lab}:4: coordinate 1.5 outside [0, 1]; row dropped",
        f"{lab}:5: class id 3 >= nc=2; row dropped",
        f"{lab}:6: negative class id -1; row dropped",
        f"{lab}:7: zero-area box; row dropped",
        f"{lab}:8: duplicate row; row dropped",
        f"{lab}:11: 6 columns: a polygon needs an even number of coordinates, got 5; row dropped",
        f"{lab}: 2 box rows among 1 polygon rows; rows kept, box rows get box masks",
        f"{img / 'truncated.jpg'}: truncated JPEG; image skipped",
        f"{img / 'empty.jpg'}: zero-byte image file; image skipped",
        f"{img / 'notimage.jpg'}: not an image file; image skipped",
    ]
    for line in expected:
        assert line in rep.messages, line
    assert any(m.startswith(f"{img / 'corrupt.jpg'}: corrupt image") for m in rep.messages)
    assert rep.problems["label_columns"] == 1 and "label_empty" not in rep.problems
    good = next(r for r in ds.labels if r.im_file.endswith("good.jpg"))
    np.testing.assert_array_equal(good.cls, [0, 1, 1])
    np.testing.assert_allclose(good.bboxes[2], [0.2, 0.2, 0.2, 0.2], atol=1e-6)  # polygon box
    assert [len(s) for s in good.segments] == [0, 0, 1]  # mixed file: polygons kept per row
    assert "label_columns: 1" in rep.summary()


@pytest.mark.parametrize("training", [False, True])
def test_loader_yields_only_good_samples(bad_dataset: Path, training: bool) -> None:
    ds = build_dataset(
        load_data_config(bad_dataset),
        "train",
        imgsz=64,
        training=training,
        augment={"mosaic": 0.0, "scale": 0.0, "translate": 0.0, "fliplr": 0.0},
    )
    files, n_targets = [], 0
    for batch in build_dataloader(ds, batch_size=2, workers=0, shuffle=False):
        files += [Path(f).name for f in batch["im_files"]]
        n_targets += len(batch["targets"])
        assert batch["targets"][:, 1].max() <= 1 if len(batch["targets"]) else True
    assert sorted(files) == ["background.png", "good.jpg", "nolabel.jpg"]
    assert n_targets == 3


def _run_check(tool, capsys, *args: str) -> tuple[int, str, str]:
    """Run tools/check_dataset.py's main() in-process."""
    rc = tool.main(list(args))
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_check_dataset_cli(bad_dataset: Path, tmp_path: Path, capsys, load_tool) -> None:
    tool = load_tool("check_dataset")
    rc, out, err = _run_check(tool, capsys, str(bad_dataset), "--splits", "train")
    assert rc == 0, err
    assert "7 images, 3 usable, 4 skipped, 3 instances" in out
    assert "label_duplicate: 1" in out and "class counts" in out
    # nothing usable: only broken images
    only_bad = tmp_path / "bad"
    (only_bad / "images").mkdir(parents=True)
    (only_bad / "images" / "x.jpg").write_bytes(b"")
    cfg = write_yaml(
        only_bad / "d.yaml", {"path": ".", "train": "images", "val": "images", "names": ["a"]}
    )
    rc, out, err = _run_check(tool, capsys, str(cfg))
    assert rc == 1 and "nothing usable" in err
    # missing folder and bad YAML: one line, no traceback
    cfg = write_yaml(
        tmp_path / "m.yaml", {"path": ".", "train": "nope", "val": "nope", "names": ["a"]}
    )
    rc, out, err = _run_check(tool, capsys, str(cfg))
    assert rc == 2 and "Traceback" not in err
    assert err.strip().count("\n") == 0 and "'train' path not found" in err
    (tmp_path / "bad.yaml").write_text("train: [unclosed\n")
    rc, out, err = _run_check(tool, capsys, str(tmp_path / "bad.yaml"))
    assert rc == 2 and "invalid YAML" in err and "Traceback" not in err


def test_exif_rotation_gives_displayed_shape(tmp_path: Path) -> None:
    from PIL import Image

    from fruitnet.data.validate import check_image

    im = Image.fromarray(np.zeros((40, 80, 3), np.uint8))
    exif = im.getexif()
    exif[0x0112] = 6  # rotate 90°: OpenCV loads it as 80 x 40
    im.save(tmp_path / "rot.jpg", exif=exif)
    assert check_image(tmp_path / "rot.jpg") == ((80, 40), None, None)
