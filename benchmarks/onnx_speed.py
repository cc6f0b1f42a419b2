"""fruitnet vs Ultralytics: the same YOLOv8n exported to ONNX, timed in ONNX Runtime side by side.

Ultralytics' own exporter writes its yolov8n (random init, ``YOLO("yolov8n.yaml")``, no
download) in a subprocess (``format="onnx"``, opset 17, static 1×3×S×S, ``simplify=False``:
onnxslim is not installed and would need the network), so that importing ultralytics
(which sets ``OMP_NUM_THREADS=1``) does not touch this process. fruitnet's yolov8n is exported
with :func:`fruitnet.export.onnx_export.export_onnx`. Both sessions use the same options
(:func:`fruitnet.inference.onnx_runtime.session_options`: ORT_ENABLE_ALL, ``--threads`` intra-op
threads) and the same letterboxed frame; the two models take turns in blocks of 10 runs
(:func:`fruitnet.benchmark.timing.time_onnx_side_by_side`), so load drift hits both equally.

Usage:
    python benchmarks/onnx_speed.py [--nc 1] [--imgsz 640] [--runs 200] [--threads 2]
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from common import publish

ULTRALYTICS_EXPORT = """
import sys, shutil, pathlib, yaml
import ultralytics
from ultralytics import YOLO
nc, imgsz, out, tmp = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3], pathlib.Path(sys.argv[4])
cfg = pathlib.Path(ultralytics.__file__).parent / "cfg/models/v8/yolov8.yaml"
data = yaml.safe_load(cfg.read_text())
data["nc"] = nc
(tmp / "yolov8n.yaml").write_text(yaml.safe_dump(data))  # the name selects scale n
model = YOLO(str(tmp / "yolov8n.yaml"))
path = model.export(format="onnx", imgsz=imgsz, opset=17, simplify=False, dynamic=False)
shutil.move(path, out)
print(sum(p.numel() for p in model.model.parameters()))
"""


def export_both(nc: int, imgsz: int, tmp: Path) -> tuple[Path, Path, int]:
    import fruitnet
    from fruitnet.export.onnx_export import export_onnx

    ul = tmp / "ultralytics_yolov8n.onnx"
    work = tmp / "ul"
    work.mkdir()
    proc = subprocess.run(
        [sys.executable, "-c", ULTRALYTICS_EXPORT, str(nc), str(imgsz), str(ul), str(work)],
        capture_output=True, text=True, cwd=work, timeout=900,
    )  # fmt: skip
    if proc.returncode != 0:
        raise RuntimeError(f"Ultralytics export failed:\n{proc.stderr[-2000:]}")
    fn = export_onnx(fruitnet.build_model("yolov8n.yaml", nc=nc), tmp / "fruitnet_yolov8n.onnx",
                     imgsz=imgsz)  # fmt: skip
    shutil.rmtree(work, ignore_errors=True)
    return fn, ul, int(proc.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--nc", type=int, default=1)
    p.add_argument("--imgsz", type=int, default=640)
    p.add_argument("--runs", type=int, default=200)
    p.add_argument("--warmup", type=int, default=20)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--md", type=Path, help="also write the table here")
    args = p.parse_args(argv)
    import onnxruntime as ort

    from fruitnet.benchmark.report import latency_table
    from fruitnet.benchmark.timing import frame_blob, time_onnx_side_by_side

    with tempfile.TemporaryDirectory() as tmp:
        fn, ul, ul_params = export_both(args.nc, args.imgsz, Path(tmp))
        samples = time_onnx_side_by_side(
            {"fruitnet yolov8n": fn, "Ultralytics yolov8n": ul}, frame_blob(args.imgsz),
            args.runs, args.warmup, args.threads,
        )  # fmt: skip
    ratio = np.median(samples["fruitnet yolov8n"]) / np.median(samples["Ultralytics yolov8n"])
    text = latency_table(samples, (
        f"YOLOv8n nc={args.nc}, 1×3×{args.imgsz}×{args.imgsz} float32, onnxruntime "
        f"{ort.__version__} CPU, {args.threads} intra-op threads, ORT_ENABLE_ALL, {args.runs} "
        f"runs each in alternating blocks of 10 after {args.warmup} warm-up (Ultralytics "
        f"model: {ul_params:,} params)"
    )) + f"\nfruitnet / Ultralytics median latency: {ratio:.3f}\n"  # fmt: skip
    return publish(text, args.md)


if __name__ == "__main__":
    sys.exit(main())
