"""Detect objects in an image, a folder of images or a video with a trained checkpoint.

Writes annotated images (or an annotated .mp4 for a video) and predictions.json to --out.
Exits 2 with a one-line error for a bad checkpoint, a missing source or an undecodable image.

Examples:
    python tools/predict.py --weights runs/train/exp/weights/best.pt --source orchard.jpg
    python tools/predict.py --weights best.pt --source images/ --conf 0.4 --out runs/predict
    python tools/predict.py --weights best.pt --source row3.mp4
"""

from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch loads (see tools/train.py)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--weights", required=True, help="fruitnet checkpoint (.pt)")
    p.add_argument("--source", required=True, help="image file, folder of images, or video")
    p.add_argument("--conf", type=float, default=0.25, help="minimum score")
    p.add_argument("--iou", type=float, default=0.7, help="NMS IoU threshold")
    p.add_argument("--imgsz", type=int, help="input size (default: the training size)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", default="runs/predict", help="output folder")
    p.add_argument("--no-save", action="store_true", help="write only predictions.json")
    args = p.parse_args(argv)

    from fruitnet.engine.checkpoint import CheckpointError
    from fruitnet.engine.predict_sources import predict_source
    from fruitnet.engine.predictor import PredictError, load

    try:
        predictor = load(args.weights, args.device, args.conf, args.iou, args.imgsz)
        result = predict_source(predictor, args.source, args.out, save_images=not args.no_save)
    except (CheckpointError, PredictError, OSError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if "frames" in result:
        n = sum(len(f["detections"]) for f in result["frames"])
        print(f"{len(result['frames'])} frames, {n} detections -> {args.out}/{result['output']}")
    else:
        n = sum(len(r["detections"]) for r in result["images"])
        print(f"{len(result['images'])} images, {n} detections -> {args.out}/predictions.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
