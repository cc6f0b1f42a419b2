"""Direction model speed per frame: torch and ONNX Runtime for each config in configs/active/.

Each model (random init: speed does not depend on the weights; the detector backbone is a
yolov8n's architecture unless ``--detector`` gives a checkpoint) runs on one target crop (batch 1,
the config's input size): torch in eval mode under ``torch.inference_mode`` as
:class:`~fruitnet.active.direction.DirectionPredictor` runs it, and its ONNX export
(:func:`~fruitnet.active.direction_export.export_direction`) in ONNX Runtime (ORT_ENABLE_ALL,
no spinning, the same thread count). The two take turns in blocks of 10 runs after a warm-up
(:func:`fruitnet.benchmark.timing.time_side_by_side`), so load drift hits both alike; the table
gives medians in ms per frame and the process CPU time per frame (all threads; hardly changed by
other processes, unlike wall time on a shared machine). ``crop`` is
:func:`~fruitnet.active.crop.target_crop` of a fruit in a 320² frame (the same for every model
at one size). The issue's target: ≤ 20 ms per frame. ``--tta`` times what
``DirectionPredictor(tta=True)`` runs per fruit: the crop and its mirror image as one batch of 2.

Usage:
    python benchmarks/direction_speed.py [--configs direction-resnet18.yaml ...] [--runs 50]
        [--threads N (default: this machine's cores)] [--detector best.pt] [--tta] [--md out.md]
"""

from __future__ import annotations

import argparse
import functools
import os
import platform
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
from common import publish

CONFIGS = ("direction-resnet18.yaml", "direction-mobilenet.yaml", "direction-resnet50.yaml",
           "direction-detector.yaml")  # fmt: skip
TARGET_MS = 20.0


def build(name: str, detector: str | None):
    """The config's model; a detector backbone without ``--detector`` gets yolov8n's layers."""
    from fruitnet.active.direction import build_direction_model, load_direction_config

    cfg, _ = load_direction_config(name)
    if detector is None:
        for row in cfg.get("backbone") or []:
            if row[2] == "DetectorBackbone":
                row[3] = {**row[3], "model_yaml": "yolov8n.yaml"}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # frozen random features: fine for timing
        uses_detector = any(row[2] == "DetectorBackbone" for row in cfg.get("backbone") or [])
        return build_direction_model(cfg, pretrained=detector if uses_detector else None)


def time_one(name: str, args, tmp: Path) -> dict:
    import onnxruntime as ort
    import torch

    from fruitnet.active.crop import target_crop, to_tensor
    from fruitnet.active.direction_export import export_direction
    from fruitnet.benchmark.timing import time_side_by_side, timed
    from fruitnet.inference.onnx_runtime import session_options

    model = build(name, args.detector).eval()
    size = model.imgsz
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 255, (320, 320, 3), dtype=np.uint8)
    box = [130.0, 120.0, 190.0, 185.0]
    x = to_tensor(target_crop(frame, box, model.crop_scale, size))
    if args.tta:  # the crop and its mirror image, as DirectionPredictor(tta=True) runs them
        x = torch.cat([x, x.flip(-1)])
    path = export_direction(model, tmp / f"{Path(name).stem}.onnx")
    session = ort.InferenceSession(str(path), sess_options=session_options(args.threads, False),
                                   providers=["CPUExecutionProvider"])  # fmt: skip
    blob = x.numpy()

    def run_torch():
        with torch.inference_mode():
            return model(x)

    fns = {"torch": run_torch, "ort": functools.partial(session.run, None, {"images": blob})}
    times = time_side_by_side(fns, args.runs, args.warmup)
    cpu = {name: cpu_ms(fn, args.runs) for name, fn in fns.items()}
    crop = timed(lambda: target_crop(frame, box, model.crop_scale, size), args.runs, 5)
    with torch.inference_mode():
        diff = float(np.abs(session.run(None, {"images": blob})[0]
                            - model(x).numpy() * model.label_scale_mm).max())  # fmt: skip
    return {
        "config": name, "arch": _arch(model), "imgsz": size,
        "params": sum(p.numel() for p in model.parameters()),
        "trainable": sum(p.numel() for p in model.parameters() if p.requires_grad),
        "torch": float(np.median(times["torch"])), "ort": float(np.median(times["ort"])),
        "torch_cpu": cpu["torch"], "ort_cpu": cpu["ort"],
        "crop": float(np.median(crop)), "diff": diff,
    }  # fmt: skip


def cpu_ms(fn, runs: int) -> float:
    """Mean process CPU time per call (all threads), ms: what the call costs the machine,
    which other processes' load hardly changes (wall time on a busy machine does)."""
    t0 = time.process_time()
    for _ in range(runs):
        fn()
    return (time.process_time() - t0) / runs * 1000


def _arch(model) -> str:
    first = model.model[0]
    return getattr(first, "arch", None) or type(first).__name__


def table(rows: list[dict], threads: int, runs: int, tta: bool = False) -> str:
    from fruitnet.device import available_cores

    lines = [
        f"Direction model per frame ({'batch 2: crop + mirror (--tta)' if tta else 'batch 1'}, "
        f"median of {runs}, {threads} threads, "
        f"{platform.processor() or platform.machine()}, load average {os.getloadavg()[0]:.1f} "
        f"on {available_cores()} cores); target <= {TARGET_MS:g} ms",
        "",
        "| config | backbone | input | params | trained | torch ms | ORT ms | torch CPU ms | "
        "ORT CPU ms | crop ms | ORT <= 20 ms | ORT-torch max diff (mm) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ok = "yes" if r["ort"] <= TARGET_MS else "no"
        lines.append(
            f"| {r['config']} | {r['arch']} | {r['imgsz']} | {r['params'] / 1e6:.2f} M | "
            f"{r['trainable'] / 1e6:.2f} M | {r['torch']:.1f} | {r['ort']:.1f} | "
            f"{r['torch_cpu']:.1f} | {r['ort_cpu']:.1f} | {r['crop']:.2f} | {ok} | "
            f"{r['diff']:.1e} |"
        )
    lines += ["", "ms: wall-clock medians (what a caller waits, inflated when the machine is "
              "busy); CPU ms: process CPU time per frame over all threads (load-independent; "
              "on an idle machine the wall time lies between CPU/threads and CPU)."]  # fmt: skip
    return "\n".join(lines)


def main() -> int:
    from fruitnet.device import available_cores

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--configs", nargs="+", default=list(CONFIGS))
    p.add_argument("--runs", type=int, default=50)
    p.add_argument("--warmup", type=int, default=10)
    p.add_argument("--threads", type=int, default=available_cores())
    p.add_argument("--detector", help="detector checkpoint for direction-detector.yaml")
    p.add_argument("--tta", action="store_true", help="time the crop and its mirror (batch 2)")
    p.add_argument("--md", type=Path, help="also write the table to this file")
    args = p.parse_args()
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch: as the fruitnet command
    import torch

    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory(prefix="direction-speed-") as tmp:
        rows = []
        for name in args.configs:
            rows.append(time_one(name, args, Path(tmp)))
            print(f"{name}: torch {rows[-1]['torch']:.1f} ms, ORT {rows[-1]['ort']:.1f} ms",
                  flush=True)  # fmt: skip
    return publish(table(rows, args.threads, args.runs, args.tta), args.md)


if __name__ == "__main__":
    raise SystemExit(main())
