"""Data-layer speed: synthetic generator, training loader throughput, label-scan cache.

Generator: ``generate_dataset`` into a temporary folder (JPEG, labels, depth, ground truth), wall
clock with ``--workers`` processes, plus single-process CPU ms per image (meaningful on a loaded
machine). Loader: training augmentation with mosaic (defaults), batch 16, ``--workers``
processes, over the images just generated; the first batch (worker start-up) is not timed.
Scan: ``--scan`` images (hard links of one 640 px JPEG), first start vs. cached start.

Example:
    python benchmarks/data_speed.py --sizes 320 640 --workers 2
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from fruitnet.data import build_dataloader, build_dataset, generate_dataset, load_data_config
from fruitnet.data.scan import scan_source
from fruitnet.data.synthetic.writer import _write_one


def bench_generator(out: Path, imgsz: int, n: int, workers: int) -> tuple[float, Path]:
    """Images/s of ``generate_dataset`` (wall clock)."""
    t0 = time.perf_counter()
    yaml_path = generate_dataset(out, train=n, val=1, imgsz=imgsz, seed=0, workers=workers)
    return (n + 1) / (time.perf_counter() - t0), yaml_path


def bench_cpu_ms(imgsz: int, n: int = 10) -> float:
    """Single-process CPU milliseconds per generated and written image."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        for sub in ("images", "labels", "depth", "gt"):
            (out / sub / "train").mkdir(parents=True)
        t0 = time.process_time()
        for i in range(n):
            _write_one((out, "train", i, imgsz, 0, "apple", "jpg"))
        return (time.process_time() - t0) / n * 1000


def bench_loader(
    yaml_path: Path, imgsz: int, batches: int, batch: int, workers: int, ram: bool = False
) -> float:
    """Images/s of the training loader (mosaic on), after the first batch."""
    ds = build_dataset(
        load_data_config(yaml_path), "train", imgsz=imgsz, training=True, cache_images=ram
    )
    loader = build_dataloader(ds, batch_size=batch, workers=workers, seed=0)
    n, t0, it, epoch = 0, None, iter(loader), 0
    while n < batches * batch:
        try:
            b = next(it)
        except StopIteration:
            epoch += 1
            ds.set_epoch(epoch)
            it = iter(loader)
            continue
        if t0 is None:
            t0 = time.perf_counter()
            continue
        n += len(b["img"])
    return n / (time.perf_counter() - t0)


def bench_scan(n: int) -> tuple[float, float]:
    """Seconds for the first (validating) and the second (cached) scan of ``n`` images."""
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        g = generate_dataset(root / "g", train=1, val=1, imgsz=640, workers=0).parent
        src = g / "images/train/000000.jpg"
        label = (g / "labels/train/000000.txt").read_text()
        (root / "images").mkdir()
        (root / "labels").mkdir()
        for i in range(n):
            os.link(src, root / "images" / f"{i:06d}.jpg")
            (root / "labels" / f"{i:06d}.txt").write_text(label)
        t0 = time.perf_counter()
        scan_source(root / "images", nc=1)
        t1 = time.perf_counter()
        _, _, hit = scan_source(root / "images", nc=1)
        t2 = time.perf_counter()
        assert hit, "second scan did not hit the cache"
        return t1 - t0, t2 - t1


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[320, 640])
    p.add_argument("--images", type=int, default=160, help="images generated per size")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--batches", type=int, default=20, help="timed loader batches")
    p.add_argument("--scan", type=int, default=10000, help="images in the scan test (0 = skip)")
    a = p.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for s in a.sizes:
            gen, yaml_path = bench_generator(Path(tmp) / f"s{s}", s, a.images, a.workers)
            load = bench_loader(yaml_path, s, a.batches, a.batch, a.workers)
            ram = bench_loader(yaml_path, s, a.batches, a.batch, a.workers, ram=True)
            rows.append((s, gen, bench_cpu_ms(s), load, ram))
    loader_col = f"loader img/s (mosaic, bs {a.batch})"
    print(
        f"\n{'imgsz':>6} | {'generator img/s':>16} | {'gen CPU ms/img':>14} | {loader_col:>28}"
        f" | {'loader, RAM image cache':>23}"
    )
    print("-" * 102)
    for s, gen, cpu_ms, load, ram in rows:
        print(f"{s:>6} | {gen:>16.1f} | {cpu_ms:>14.1f} | {load:>28.1f} | {ram:>23.1f}")
    print(f"({a.workers} workers; CPU ms/img is one process: 2 free cores give ~2000/ms img/s)")
    if a.scan:
        first, cached = bench_scan(a.scan)
        print(
            f"label scan of {a.scan} images (640 px JPEG): first start {first:.1f} s, "
            f"cached start {cached:.2f} s"
        )


if __name__ == "__main__":
    main()
