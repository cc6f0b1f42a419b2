"""Loader: batch format, deterministic seeding (also with workers), DDP sharding, rect batches."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from fruitnet.data import build_dataloader, build_dataset, load_data_config


def _epoch(yaml_path: Path, workers: int, seed: int, epoch: int = 0) -> list[dict]:
    ds = build_dataset(load_data_config(yaml_path), "train", imgsz=128, training=True)
    ds.set_epoch(epoch, 20)
    return list(build_dataloader(ds, batch_size=4, workers=workers, seed=seed))


def _same(a: list[dict], b: list[dict]) -> bool:
    return len(a) == len(b) and all(
        x["im_files"] == y["im_files"]
        and torch.equal(x["img"], y["img"])
        and torch.equal(x["targets"], y["targets"])
        for x, y in zip(a, b)
    )


def test_same_seed_same_batches_workers_0_and_2(synthetic_yaml: Path) -> None:
    a0, b0 = _epoch(synthetic_yaml, 0, seed=7), _epoch(synthetic_yaml, 0, seed=7)
    assert _same(a0, b0)
    a2, b2 = _epoch(synthetic_yaml, 2, seed=7), _epoch(synthetic_yaml, 2, seed=7)
    assert _same(a2, b2)
    assert _same(a0, a2)  # per-sample seeding: independent of the worker count
    assert not _same(a0, _epoch(synthetic_yaml, 0, seed=8))
    assert not _same(a0, _epoch(synthetic_yaml, 0, seed=7, epoch=1))


def test_batch_format(synthetic_yaml: Path) -> None:
    batch = _epoch(synthetic_yaml, 0, seed=0)[0]
    img, t = batch["img"], batch["targets"]
    assert img.dtype == torch.uint8 and img.shape == (4, 3, 128, 128)
    assert t.dtype == torch.float32 and t.shape[1] == 6 and len(t) > 0
    assert set(t[:, 0].tolist()) <= {0.0, 1.0, 2.0, 3.0} and (t[:, 1] == 0).all()
    assert (t[:, 2:] >= 0).all() and (t[:, 2:] <= 1).all()
    assert len(batch["im_files"]) == len(batch["ori_shapes"]) == len(batch["ratio_pad"]) == 4
    assert batch["masks"] is None


def test_masks_follow_targets(synthetic_yaml: Path) -> None:
    ds = build_dataset(
        load_data_config(synthetic_yaml), "train", imgsz=128, training=True, use_masks=True
    )
    batch = next(iter(build_dataloader(ds, batch_size=4, workers=0, seed=1)))
    m, t = batch["masks"], batch["targets"]
    assert m.shape == (len(t), 32, 32) and m.dtype == torch.uint8
    # each mask lies inside its box (mask_ratio 4)
    for mask, row in zip(m.numpy(), t.numpy()):
        ys, xs = np.nonzero(mask)
        cx, cy, w, h = row[2:] * 32
        assert xs.min() >= cx - w / 2 - 1 and xs.max() <= cx + w / 2 + 1
        assert ys.min() >= cy - h / 2 - 1 and ys.max() <= cy + h / 2 + 1


def test_close_mosaic(synthetic_yaml: Path) -> None:
    ds = build_dataset(load_data_config(synthetic_yaml), "train", imgsz=128)
    ds.set_epoch(9, 20)
    assert ds.mosaic_active
    ds.set_epoch(10, 20)
    assert not ds.mosaic_active
    loader = build_dataloader(ds, batch_size=4, workers=2, seed=0)
    for _ in loader:  # workers see the epoch set in the main process (shared memory)
        break
    ds.set_epoch(3, 20)
    assert ds.mosaic_active and ds.epoch == 3


def test_distributed_shards_are_disjoint(synthetic_yaml: Path) -> None:
    ds = build_dataset(load_data_config(synthetic_yaml), "train", imgsz=64)
    files = []
    for rank in range(2):
        loader = build_dataloader(ds, batch_size=3, workers=0, seed=0, rank=rank, world_size=2)
        files.append([f for b in loader for f in b["im_files"]])
    assert len(files[0]) == len(files[1]) == 8
    assert not set(files[0]) & set(files[1]) and len(set(files[0]) | set(files[1])) == 16
    with pytest.raises(ValueError, match="bad rank"):
        build_dataloader(ds, batch_size=3, rank=2, world_size=2)


def test_rect_validation_batches(tmp_path: Path) -> None:
    from .conftest import write_image, write_yaml

    shapes = [(60, 100), (100, 60), (80, 80), (50, 100), (100, 50), (70, 90)]
    for i, (h, w) in enumerate(shapes):
        write_image(tmp_path / "images" / f"{i}.jpg", h, w, seed=i)
        (tmp_path / "labels").mkdir(exist_ok=True)
        (tmp_path / "labels" / f"{i}.txt").write_text("0 0.5 0.5 0.5 0.5\n")
    cfg = load_data_config(
        write_yaml(
            tmp_path / "d.yaml", {"path": ".", "train": "images", "val": "images", "names": ["a"]}
        )
    )
    ds = build_dataset(cfg, "val", imgsz=128, rect=True)
    batches = list(build_dataloader(ds, batch_size=2, workers=0, shuffle=True))
    ars = []
    for b in batches:
        H, W = b["img"].shape[2:]
        assert H % 32 == 0 and W % 32 == 0 and max(H, W) <= 128 + 32
        for (h0, w0), ((rh, rw), (pw, ph)), row in zip(
            b["ori_shapes"], b["ratio_pad"], b["targets"][:, 2:].split(1)
        ):
            ars.append(h0 / w0)
            cx, cy, w, h = row[0].tolist()
            # back to original pixels: the label was the centred half-size box
            x1 = (cx * W - w * W / 2 - pw) / rw
            y1 = (cy * H - h * H / 2 - ph) / rh
            assert abs(x1 - w0 / 4) <= 1.0 and abs(y1 - h0 / 4) <= 1.0
            assert abs(rw * w0 - round(w0 * 128 / max(h0, w0))) < 1e-6
    assert ars == sorted(ars)  # sorted by aspect ratio, not shuffled
    assert [tuple(b["img"].shape[2:]) for b in batches] == [(96, 160), (160, 160), (160, 96)]


def test_ram_image_cache_gives_identical_samples(synthetic_yaml: Path) -> None:
    cfg = load_data_config(synthetic_yaml)
    plain = build_dataset(cfg, "train", imgsz=128)
    cached = build_dataset(cfg, "train", imgsz=128, cache_images=True)
    assert len(cached._images) == len(cached)
    for i in (0, 5):
        a, b = plain[i], cached[i]
        assert torch.equal(a["img"], b["img"]) and torch.equal(a["bboxes"], b["bboxes"])
