"""ONNX export parity: every model config, and in-graph NMS against the torch predictor.

1. Every ``configs/models/*.yaml`` at scale n (random init, nc=3) exported with ``--dynamic``:
   max |onnxruntime − torch (fused)| of the decoded output at 640² and at a second size
   (batch 2, 384×512).
2. A trained checkpoint exported with ``--nms``: on every validation image, the detections of
   :class:`fruitnet.inference.OnnxDetector` against ``fruitnet.load(weights).predict`` (count,
   classes, max box and score differences).

Usage:
    python benchmarks/export_parity.py --weights runs/train/exp/weights/best.pt \
        --images DATA/images/val [--md docs/export_parity.md]
"""

from __future__ import annotations

import argparse
import copy
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch
from common import publish

ROOT = Path(__file__).resolve().parents[1]


def config_parity(tmp: Path) -> list[str]:
    import onnxruntime as ort

    import fruitnet
    from fruitnet.export.onnx_export import export_onnx

    lines = ["| config (scale n) | head output | max abs diff 1×640×640 | max abs diff 2×384×512 |",
             "|---|---|---|---|"]  # fmt: skip
    for cfg in sorted((ROOT / "configs" / "models").glob("*.yaml")):
        torch.manual_seed(0)
        model = fruitnet.build_model(cfg, scale="n", nc=3).eval()
        reference = copy.deepcopy(model).fuse()
        path = export_onnx(model, tmp / f"{cfg.stem}.onnx", imgsz=640, dynamic=True)
        session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        diffs = []
        for shape in ((1, 3, 640, 640), (2, 3, 384, 512)):
            x = torch.rand(*shape, generator=torch.Generator().manual_seed(1))
            with torch.no_grad():
                want = reference(x).numpy()
            got = session.run(None, {"images": x.numpy()})[0]
            diffs.append(float(np.abs(got - want).max()))
        shape = list(want.shape)
        lines.append(f"| {cfg.name} | {shape} | {diffs[0]:.2e} | {diffs[1]:.2e} |")
        print(lines[-1], flush=True)
    return lines


def nms_parity(weights: Path, images: Path, tmp: Path) -> list[str]:
    import fruitnet
    from fruitnet.export.onnx_export import export
    from fruitnet.inference import OnnxDetector

    predictor = fruitnet.load(weights)
    path = export(weights, out=tmp / "nms.onnx", nms=True)
    detector = OnnxDetector(path)
    files = sorted(p for p in images.iterdir() if p.suffix.lower() in (".jpg", ".png"))
    n_dets, box, score, class_mismatch, count_mismatch = 0, 0.0, 0.0, 0, 0
    for f in files:
        a, b = predictor.predict(f), detector.predict(f)
        if len(a) != len(b):
            count_mismatch += 1
            continue
        n_dets += len(a)
        class_mismatch += int((a.classes != b.classes).sum())
        if len(a):
            box = max(box, float(np.abs(a.boxes - b.boxes).max()))
            score = max(score, float(np.abs(a.scores - b.scores).max()))
    return [
        f"In-graph NMS ({weights}, imgsz {predictor.imgsz}, conf 0.25, IoU 0.7) vs the torch "
        f"predictor on {len(files)} images: {n_dets} detections, images with a different count "
        f"{count_mismatch}, class mismatches {class_mismatch}, max box diff {box:.2e} px, max "
        f"score diff {score:.2e}."
    ]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--weights", type=Path, help="trained fruitnet checkpoint (NMS parity)")
    p.add_argument("--images", type=Path, help="folder of images for the NMS parity")
    p.add_argument("--md", type=Path, help="also write the report here")
    p.add_argument("--skip-configs", action="store_true")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        lines = [] if args.skip_configs else config_parity(Path(tmp))
        if args.weights and args.images:
            lines += ["", *nms_parity(args.weights, args.images, Path(tmp))]
    return publish("\n".join(lines), args.md)


if __name__ == "__main__":
    sys.exit(main())
