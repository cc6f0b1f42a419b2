"""Deployment speed: fruitnet's torch, ONNX Runtime and OpenVINO runtimes and Ultralytics' exports.

At each ``--imgsz`` (default 320 and 640), batch 1, ``--threads`` (default 2), one side-by-side
run times the network call of:

* fruitnet's yolov8n (random init with ``--nc``, or ``--weights best.pt``) in every runtime of
  :data:`fruitnet.benchmark.speed.RUNTIME_BUILDERS` (the runners ``fruitnet benchmark`` builds):
  torch fp32 (fused, eval, ``no_grad``), ONNX Runtime fp32 and INT8 (QDQ), OpenVINO f32, bf16 (an
  inference-precision hint; f32 where the CPU has no native bf16, as the table says) and INT8
  (NNCF). The INT8 graphs calibrate on ``--calib`` (default: the data's train images, else a
  synthetic orchard set made here).
* Ultralytics 8.4.190's own exports of a yolov8n of the same architecture (random init,
  ``YOLO("yolov8n.yaml")``, no download), made in a subprocess so that importing ultralytics
  (which sets ``OMP_NUM_THREADS=1``) does not touch this process: ``format="onnx"`` (opset 17,
  ``simplify=False``) run in ONNX Runtime, ``format="openvino"`` and ``format="openvino",
  int8=True`` (NNCF, calibrated on the ``data=`` val split: Ultralytics' convention). An export
  that fails is skipped with a note.

Every row runs on the same letterboxed 1280×720 frame, with the same session options (ONNX
Runtime ``ORT_ENABLE_ALL``; OpenVINO ``PERFORMANCE_HINT: LATENCY``; torch as the ``fruitnet``
command runs it, ``OMP_WAIT_POLICY=PASSIVE``), and all rows take turns in
blocks of 10 runs (:func:`fruitnet.benchmark.timing.time_side_by_side`), so load drift hits them
alike. With ``--weights`` and ``--data`` each fruitnet row also gets its mAP50-95 / mAP50 on the
data's val split, from the project's validator running that very runner (the torch model, the
ONNX Runtime session or the compiled OpenVINO model), at each size.

Usage:
    python benchmarks/deploy_speed.py [--imgsz 320 640] [--runs 200] [--threads 2] [--nc 1]
        [--weights best.pt --data data.yaml] [--calib DIR] [--calib-images 32] [--md F]
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from common import publish

from fruitnet.device import configure_cpu

configure_cpu()  # as the fruitnet command: OMP_WAIT_POLICY=PASSIVE before torch loads

ULTRALYTICS_EXPORT = """
import json, pathlib, sys, yaml
import ultralytics
from ultralytics import YOLO
nc, imgsz, data, work = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3], pathlib.Path(sys.argv[4])
cfg = pathlib.Path(ultralytics.__file__).parent / "cfg/models/v8/yolov8.yaml"
spec = yaml.safe_load(cfg.read_text())
spec["nc"] = nc
(work / "yolov8n.yaml").write_text(yaml.safe_dump(spec))  # the name selects scale n
model = YOLO(str(work / "yolov8n.yaml"))
params = sum(p.numel() for p in model.model.parameters())
out = {"version": ultralytics.__version__, "params": params}
jobs = {"onnx": dict(format="onnx", opset=17, simplify=False),
        "openvino": dict(format="openvino", half=False),
        "openvino-int8": dict(format="openvino", int8=True, data=data)}
for name, kwargs in jobs.items():
    try:
        out[name] = str(pathlib.Path(model.export(imgsz=imgsz, dynamic=False, batch=1,
                                                  **kwargs)).resolve())
    except Exception as err:  # reported as a note, the other rows still run
        out[name + ":error"] = f"{type(err).__name__}: {err}"
print("RESULT " + json.dumps(out))
"""

#: fruitnet runtime (``fruitnet benchmark --runtime``) → row label, in table order.
FRUITNET_ROWS = {
    "torch": "fruitnet torch fp32",
    "onnx": "fruitnet ORT fp32",
    "onnx-int8": "fruitnet ORT INT8",
    "openvino": "fruitnet OpenVINO f32",
    "openvino-bf16": "fruitnet OpenVINO bf16",
    "openvino-int8": "fruitnet OpenVINO INT8",
}
ULTRALYTICS_ROWS = {
    "onnx": "Ultralytics ORT fp32",
    "openvino": "Ultralytics OpenVINO f32",
    "openvino-int8": "Ultralytics OpenVINO INT8",
}


def ultralytics_exports(nc: int, imgsz: int, data: Path, work: Path) -> tuple[dict, list[str]]:
    """Ultralytics' exports at ``imgsz`` (name → path), plus notes for those that failed."""
    work.mkdir(parents=True)
    env = {**os.environ, "YOLO_OFFLINE": "1", "YOLO_AUTOINSTALL": "False"}
    proc = subprocess.run(
        [sys.executable, "-c", ULTRALYTICS_EXPORT, str(nc), str(imgsz), str(data), str(work)],
        capture_output=True, text=True, cwd=work, timeout=1800, env=env,
    )  # fmt: skip
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    if proc.returncode != 0 or not lines:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["no output"]
        return {}, [f"Ultralytics exports at {imgsz}² failed ({tail[0]}); its rows are skipped."]
    result = json.loads(lines[-1][len("RESULT ") :])
    notes = [f"Ultralytics {key.split(':')[0]} at {imgsz}² skipped: {value}"
             for key, value in result.items() if key.endswith(":error")]  # fmt: skip
    return result, notes


def ultralytics_runner(kind: str, path: str, threads: int, blob: np.ndarray):
    """The timed call of an Ultralytics export: the same session options as fruitnet's."""
    if kind == "onnx":
        from fruitnet.inference.onnx_runtime import ort_session

        session = ort_session(path, threads)
        return functools.partial(session.run, None, {session.get_inputs()[0].name: blob})
    from fruitnet.inference.openvino_runtime import compile_options, ov_core, resolve_ir

    xml = str(resolve_ir(path))
    compiled = ov_core().compile_model(xml, "CPU", compile_options(threads, "f32"))
    request = compiled.create_infer_request()
    return functools.partial(request.infer, {0: blob}, share_inputs=True)


def fruitnet_runners(model, imgsz: int, threads: int, calib: Path, calib_images: int, tmp: Path):
    """Row label → the runner :data:`RUNTIME_BUILDERS` makes (one ONNX export shared)."""
    from fruitnet.benchmark.speed import RUNTIME_BUILDERS, BuildContext

    ctx = BuildContext(imgsz, 1, threads, None, None, tmp, calib, calib_images)
    runners = {}
    for runtime, label in FRUITNET_ROWS.items():
        runner = RUNTIME_BUILDERS[runtime]("fruitnet", model, ctx)
        if getattr(runner, "inference_precision", None) not in (None, "bf16") and "bf16" in label:
            label += f" (runs {runner.inference_precision}: no native bf16)"
        runners[label] = runner
    return runners


def accuracy(runner, data: str, imgsz: int) -> dict[str, float]:
    """mAP50-95 / mAP50 of one runner's network on ``data``'s val split (the validator)."""
    from fruitnet.evaluation.validator import validate

    m = validate(runner.model, data=data, imgsz=imgsz)
    return {"map50_95": float(m["map50_95"]), "map50": float(m["map50"])}


def machine() -> str:
    """CPU model, OpenVINO's CPU capabilities and the runtime versions."""
    import onnxruntime as ort
    import openvino as ov
    import torch

    from fruitnet.export.openvino_export import cpu_capabilities

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (f"{cpu}, {os.cpu_count()} logical cores; OpenVINO CPU capabilities: "
            f"{', '.join(cpu_capabilities())}; torch {torch.__version__}, onnxruntime "
            f"{ort.__version__}, openvino {ov.__version__.split('-')[0]}")  # fmt: skip


def size_table(samples: dict, maps: dict, reference: str) -> list[str]:
    lines = ["| runtime | median (ms) | p90 (ms) | FPS (median) | speed vs fruitnet ORT fp32 | "
             "mAP50-95 | mAP50 |", "|---|---|---|---|---|---|---|"]  # fmt: skip
    ref = float(np.median(samples[reference]))
    for name, s in samples.items():
        med = float(np.median(s))
        m = maps.get(name)
        cells = [f"{m['map50_95']:.4f}", f"{m['map50']:.4f}"] if m else ["–", "–"]
        lines.append(f"| {name} | {med:.2f} | {np.percentile(s, 90):.2f} | {1000 / med:.1f} | "
                     f"{ref / med:.2f}× | {' | '.join(cells)} |")  # fmt: skip
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--imgsz", type=int, nargs="+", default=[320, 640])
    p.add_argument("--runs", type=int, default=200)
    p.add_argument("--warmup", type=int, default=20)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--nc", type=int, default=1, help="classes of the random-init models")
    p.add_argument("--weights", type=Path, help="fruitnet checkpoint (default: random init)")
    p.add_argument("--data", help="data YAML: val split for mAP (with --weights), calibration")
    p.add_argument("--calib", type=Path, help="INT8 calibration images (default: see above)")
    p.add_argument("--calib-images", type=int, default=32)
    p.add_argument("--no-ultralytics", action="store_true", help="only fruitnet's rows")
    p.add_argument("--md", type=Path, help="also write the report here")
    args = p.parse_args(argv)
    import torch

    import fruitnet
    from fruitnet.benchmark.timing import frame_blob, time_side_by_side
    from fruitnet.data import generate_dataset, load_data_config
    from fruitnet.device import torch_threads
    from fruitnet.inference.runtime_base import RuntimeModule
    from fruitnet.models.checkpoint import load_model

    source = args.weights or "yolov8n.yaml"
    model = load_model(source, nc=args.nc).model
    nc = len(model.names)
    lines, notes = [], []
    with tempfile.TemporaryDirectory(prefix="deploy-speed-") as tmp_name:
        tmp = Path(tmp_name)
        data = args.data
        if data is None:  # calibration (and Ultralytics' int8 data=) from a synthetic set
            n = args.calib_images
            data = str(generate_dataset(tmp / "synthetic", train=n, val=n, imgsz=max(args.imgsz)))
        calib = args.calib or Path(load_data_config(data).train[0])
        score = args.weights is not None and args.data is not None
        for size in args.imgsz:
            work = tmp / str(size)
            runners = fruitnet_runners(model, size, args.threads, calib, args.calib_images,
                                       work / "fruitnet")  # fmt: skip
            blob = frame_blob(size)
            x = torch.from_numpy(blob)
            fns = {}
            for label, runner in runners.items():  # exported: the runtime's own numpy call
                exported = isinstance(runner.model, RuntimeModule)
                fns[label] = functools.partial(runner.model.run, blob) if exported else \
                    functools.partial(runner.model, x)  # fmt: skip
            ul_params = None
            if not args.no_ultralytics:
                exports, ul_notes = ultralytics_exports(nc, size, Path(data).resolve(), work / "ul")
                notes += ul_notes
                ul_params = exports.get("params")
                for kind, label in ULTRALYTICS_ROWS.items():
                    if kind in exports:
                        fns[label] = ultralytics_runner(kind, exports[kind], args.threads, blob)
            with torch_threads(args.threads), torch.no_grad():
                samples = time_side_by_side(fns, args.runs, args.warmup)
                maps = {k: accuracy(r, data, size) for k, r in runners.items()} if score else {}
            ul = f"; Ultralytics yolov8n {ul_params:,} params" if ul_params else ""
            lines += [f"### 1×3×{size}×{size}", "",
                      f"fruitnet {fruitnet.profile(model, size)['params']:,} params{ul}.", "",
                      *size_table(samples, maps, FRUITNET_ROWS["onnx"]), ""]  # fmt: skip
    what = f"{args.weights}" if args.weights else f"yolov8n random init (nc={args.nc})"
    header = [
        f"Deployment latency of {what}: batch 1, {args.threads} threads, network call only on "
        f"a letterboxed 1280×720 frame, {args.runs} runs per row in alternating blocks of 10 after "
        f"{args.warmup} warm-up; INT8 calibrated on {args.calib_images} images of {calib}.",
        f"Machine: {machine()}.",
        "",
    ]
    if score:
        header.insert(1, f"mAP: the validator on the val split of {args.data}, each runner at "
                         "the table's size (conf 0.001, IoU 0.7).")  # fmt: skip
    footer = [f"Note: {n}" for n in notes]
    return publish("\n".join(header + lines + footer), args.md)


if __name__ == "__main__":
    sys.exit(main())
