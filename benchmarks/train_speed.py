"""Training wall time: fruitnet fp32 / bf16 / its defaults against Ultralytics 8.4.190, one run.

Each variant trains yolov8n from scratch on the embedded synthetic set (``orchard-apple-v1``,
400 train / 100 val at 320²) for ``--epochs`` epochs (train + validation every epoch), batch
16, seed 0, each in a fresh Python process started one after the other by this script, so
imports, thread pools and caches never leak between them. The time is the whole process (what a
user waits for); fruitnet's training images/s (training passes alone) come from the run itself.
fruitnet runs as its command does (``fruitnet.configure_cpu()`` before torch loads):

* ``fruitnet fp32``: ``train.amp=false`` and the memory format ``train.channels_last`` resolves
  to (``auto``: probed once per machine and model, ``fruitnet.engine.memory_format``);
* ``fruitnet bf16``: ``train.amp=bf16`` — measured only where the CPU has native bf16
  (AVX512-BF16/AMX) unless ``--force-bf16`` (emulated bf16 is many times slower: numerics only);
* ``fruitnet defaults``: ``train.amp=true`` (bf16 where native, else fp32) — the main job;
* ``Ultralytics``: ``YOLO("yolov8n.yaml").train(...)`` with its own defaults beside the same
  epochs, size, batch, seed and ``close_mosaic``; ``--ul-workers`` sets its loader workers.

The last column is each wall time over Ultralytics'.

Usage:
    python benchmarks/train_speed.py [--epochs 2] [--variants fp32,bf16,defaults,ultralytics]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common import publish

FRUITNET = """
import json, sys
from fruitnet.device import configure_cpu
configure_cpu()  # as the fruitnet command: OMP_WAIT_POLICY=PASSIVE before torch loads
import fruitnet
overrides = json.loads(sys.argv[1])
result = fruitnet.train("default.yaml", [tuple(o) for o in overrides])
out = {k: result.metrics.get(k) for k in ("map50", "map50_95")}
print("RESULT " + json.dumps({**out, "images_per_second": result.images_per_second}))
"""

ULTRALYTICS = """
import json, sys
from ultralytics import YOLO
kw = json.loads(sys.argv[1])
model = YOLO("yolov8n.yaml")
model.train(**kw)
m = model.trainer.metrics
print("RESULT " + json.dumps({"map50": float(m["metrics/mAP50(B)"]),
                              "map50_95": float(m["metrics/mAP50-95(B)"])}))
"""


def run(code: str, arg: dict | list) -> tuple[float, dict, str]:
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", code, json.dumps(arg)], capture_output=True,
                          text=True)  # fmt: skip
    seconds = time.perf_counter() - t0
    if proc.returncode:
        raise RuntimeError(f"training failed:\n{proc.stderr[-3000:]}")
    line = next(x for x in proc.stdout.splitlines()[::-1] if x.startswith("RESULT "))
    return seconds, json.loads(line[7:]), proc.stdout + proc.stderr


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--epochs", type=int, default=2)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--imgsz", type=int, default=320)
    p.add_argument("--close-mosaic", type=int, default=5, help="as configs/experiments/default")
    p.add_argument("--variants", default="fp32,bf16,defaults,ultralytics")
    p.add_argument("--force-bf16", action="store_true", help="run bf16 without native bf16")
    p.add_argument("--ul-workers", type=int, help="Ultralytics loader workers (its default)")
    p.add_argument("--md", type=Path)
    args = p.parse_args(argv)
    import torch

    import fruitnet
    from fruitnet.data.synthetic import ensure_default_dataset
    from fruitnet.precision import native_bf16

    data = ensure_default_dataset()
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    native = native_bf16()
    rows, notes = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for variant in variants:
            if variant == "ultralytics":
                kw = dict(data=str(data), epochs=args.epochs, imgsz=args.imgsz, batch=args.batch,
                          device="cpu", seed=0, close_mosaic=args.close_mosaic, plots=False,
                          project=str(Path(tmp) / "ul"), name="ul", exist_ok=True)  # fmt: skip
                if args.ul_workers is not None:
                    kw["workers"] = args.ul_workers
                seconds, metrics, _ = run(ULTRALYTICS, kw)
                rows.append(("Ultralytics 8.4.190 (its defaults)", seconds, metrics, None))
                continue
            amp = {"fp32": False, "bf16": "bf16", "defaults": True}.get(variant)
            if amp is None:
                raise SystemExit(f"unknown variant {variant!r}")
            if variant == "bf16" and not native and not args.force_bf16:
                notes.append("fruitnet bf16: skipped, this CPU has no native bf16 "
                             "(--force-bf16 runs the emulated path)")  # fmt: skip
                continue
            overrides = [("train.epochs", args.epochs), ("train.batch", args.batch),
                         ("train.imgsz", args.imgsz), ("train.amp", amp),
                         ("train.project", str(Path(tmp) / "fn")), ("train.name", variant),
                         ("train.plots", False),
                         ("augment.close_mosaic", args.close_mosaic)]  # fmt: skip
            seconds, metrics, log = run(FRUITNET, overrides)
            header = next((x for x in log.splitlines() if x.startswith("train: ")), "")
            notes.append(f"fruitnet {variant}: {header.split(' -> ')[0]}")
            rows.append((f"fruitnet {variant}", seconds, metrics, metrics["images_per_second"]))
    ref = next((s for name, s, _, _ in rows if name.startswith("Ultralytics")), None)
    out = [f"fruitnet {fruitnet.__version__}, torch {torch.__version__}, native bf16: {native}; "
           f"yolov8n, {args.epochs} epochs (train + val) at {args.imgsz}², batch {args.batch}, "
           "embedded synthetic set (400 / 100)", "",
           "| run | wall time (s) | train img/s | mAP50 | mAP50-95 | × Ultralytics |",
           "|---|---|---|---|---|---|"]  # fmt: skip
    for name, seconds, metrics, ips in rows:
        ratio = f"{seconds / ref:.2f}" if ref else "–"
        speed = f"{ips:.1f}" if ips else "–"
        out.append(f"| {name} | {seconds:.0f} | {speed} | {metrics['map50']:.3f} | "
                   f"{metrics['map50_95']:.3f} | {ratio} |")  # fmt: skip
    out += ["", *notes]
    return publish("\n".join(out), args.md)


if __name__ == "__main__":
    raise SystemExit(main())
