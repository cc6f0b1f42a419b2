"""Torch inference modes side by side: eager, fused, channels-last, bf16, torch.compile, vs ORT.

One yolov8n (random init, or ``--weights``) timed on the same letterboxed frame, batch 1, in
alternating blocks (:func:`fruitnet.benchmark.timing.time_side_by_side`) so load drift hits every
mode alike: the network call only (pre/post-processing are the same code for every mode).

* ``eager``: the model as built (Conv + BN separate); ``fused``: BN folded into the convs (what
  :class:`~fruitnet.inference.predictor.Predictor` runs);
* ``+cl``: channels-last memory format; ``bf16``: bf16 autocast (:mod:`fruitnet.precision`;
  only fast on a CPU with native bf16, which the header reports; without it the bf16 rows are
  timed apart for ``--emulated-runs`` runs: seconds per call would take the run for hours);
* ``compile``: ``torch.compile`` of the fused model (``--compile``; its compile time is printed);
* ``ort fp32``: the same fused model exported to ONNX in ONNX Runtime, the reference row; the
  last column is each mode's median over ORT's.

Usage:
    python benchmarks/torch_speed.py [--sizes 320 640] [--runs 100] [--threads 2] [--compile]
"""

from __future__ import annotations

import argparse
import copy
import functools
import tempfile
import time
from pathlib import Path

import numpy as np
from common import publish


def modes(model, blob, threads: int, compile_: bool, tmp: Path) -> tuple[dict, list[str]]:
    import onnxruntime as ort
    import torch

    from fruitnet.export.onnx_export import export_onnx
    from fruitnet.inference.onnx_runtime import session_options
    from fruitnet.precision import Precision

    x = torch.from_numpy(blob)
    xl = x.contiguous(memory_format=torch.channels_last)
    fused = copy.deepcopy(model).fuse().eval()
    fused_cl = copy.deepcopy(fused).to(memory_format=torch.channels_last)
    bf16, fp32 = Precision("bf16", "cpu"), Precision("fp32", "cpu")

    def run(m, inp, precision=fp32):
        with torch.inference_mode(), precision.autocast():
            return m(inp)

    fns = {
        "torch eager fp32": functools.partial(run, model.eval(), x),
        "torch fused fp32": functools.partial(run, fused, x),
        "torch fused fp32 +cl": functools.partial(run, fused_cl, xl),
    }
    bf16_fns = {
        "torch fused bf16": functools.partial(run, fused, x, bf16),
        "torch fused bf16 +cl": functools.partial(run, fused_cl, xl, bf16),
    }
    notes = []
    if compile_:
        compiled = torch.compile(copy.deepcopy(fused))
        t0 = time.perf_counter()
        run(compiled, x)
        notes.append(f"torch.compile: first call {time.perf_counter() - t0:.1f} s")
        fns["torch fused fp32 compile"] = functools.partial(run, compiled, x)
    path = export_onnx(copy.deepcopy(model), tmp / f"m{blob.shape[-1]}.onnx",
                       imgsz=blob.shape[-1], batch=1)  # fmt: skip
    session = ort.InferenceSession(str(path), sess_options=session_options(threads, False),
                                   providers=["CPUExecutionProvider"])  # fmt: skip
    fns["ort fp32"] = functools.partial(session.run, None, {"images": blob})
    return fns, bf16_fns, notes


def table(samples: dict[str, np.ndarray], size: int) -> str:
    ref = float(np.median(samples["ort fp32"]))
    lines = [f"### {size}², batch 1", "",
             "| mode | median (ms) | p90 (ms) | × ORT fp32 |", "|---|---|---|---|"]  # fmt: skip
    for name, s in samples.items():
        med = float(np.median(s))
        lines.append(f"| {name} | {med:.1f} | {np.percentile(s, 90):.1f} | {med / ref:.2f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default="yolov8n.yaml", help="model YAML (random init)")
    p.add_argument("--weights", help="a fruitnet checkpoint instead of --model")
    p.add_argument("--nc", type=int, default=1)
    p.add_argument("--sizes", type=int, nargs="+", default=[320, 640])
    p.add_argument("--runs", type=int, default=100)
    p.add_argument("--warmup", type=int, default=10)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--compile", action="store_true", help="add a torch.compile row")
    p.add_argument(
        "--emulated-runs",
        type=int,
        default=3,
        help="runs of the bf16 rows where the CPU has no native bf16 (timed apart)",
    )
    p.add_argument("--md", type=Path, help="also write the report here")
    args = p.parse_args(argv)
    import torch

    import fruitnet
    from fruitnet.benchmark.timing import frame_blob, time_side_by_side, timed
    from fruitnet.models.checkpoint import load_model
    from fruitnet.precision import cpu_flags, native_bf16

    torch.set_num_threads(args.threads)
    source = args.weights or args.model
    model = load_model(source, nc=args.nc).model.float().eval()
    flags = sorted(f for f in cpu_flags() if f.startswith(("avx512", "amx")) or f == "avx2")
    out = [f"fruitnet {fruitnet.__version__}, torch {torch.__version__}, {source}, "
           f"{args.threads} threads, {args.runs} runs per mode; native bf16: {native_bf16()} "
           f"(CPU flags: {' '.join(flags) or 'none read'})", ""]  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        for size in args.sizes:
            fns, bf16_fns, notes = modes(model, frame_blob(size), args.threads, args.compile,
                                         Path(tmp))  # fmt: skip
            if native_bf16():
                fns.update(bf16_fns)
            samples = time_side_by_side(fns, args.runs, args.warmup)
            if not native_bf16():  # emulated: seconds per call, a few runs of its own
                for name, fn in bf16_fns.items():
                    samples[f"{name} (emulated, {args.emulated_runs} runs)"] = timed(
                        fn, args.emulated_runs, 1
                    )
            out += [table(samples, size), *notes, ""]
    return publish("\n".join(out), args.md)


if __name__ == "__main__":
    raise SystemExit(main())
