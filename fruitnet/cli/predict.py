"""Detect objects in an image, a folder of images or a video with a trained checkpoint.

Writes annotated images (or an annotated .mp4 for a video) and predictions.json to --out. For a
segmentation checkpoint (a Segment head) the images show each instance's mask (filled, class
colour; an amodal head's whole-object outline dashed) and each record in predictions.json carries
"mask" (and "amodal_mask") as COCO RLE {"size": [h, w], "counts": str} at the image's size.
An unreadable image in a folder is skipped (a warning line names it; predictions.json lists it
under "skipped"). Exits 2 with a one-line error for a bad checkpoint or threshold, a missing
source, or when no image of the source can be read.

Examples:
    fruitnet predict --weights runs/train/exp/weights/best.pt --source orchard.jpg
    fruitnet predict --weights best.pt --source images/ --conf 0.4 --out runs/predict
    fruitnet predict --weights best.pt --source row3.mp4
"""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--weights", required=True,
                   help="checkpoint (.pt), .onnx, or OpenVINO .xml / *_openvino_model")  # fmt: skip
    p.add_argument("--source", required=True, help="image file, folder of images, or video")
    p.add_argument("--conf", type=float, help="minimum score (default: predict.conf)")
    p.add_argument("--iou", type=float, help="NMS IoU threshold (default: predict.iou)")
    p.add_argument("--imgsz", type=int, help="input size (default: the training size)")
    p.add_argument("--device", default="cpu")
    p.add_argument(
        "--half",
        action="store_true",
        help="reduced precision: bf16 on a CPU (fast with native bf16), fp16 on CUDA",
    )
    p.add_argument("--channels-last", action="store_true", help="channels-last memory format")
    p.add_argument("--compile", action="store_true", help="torch.compile the network")
    p.add_argument("--out", default="runs/predict", help="output folder")
    p.add_argument("--no-save", action="store_true", help="write only predictions.json")


def run(args: argparse.Namespace) -> int:
    from fruitnet.inference import exported_format, load_exported
    from fruitnet.inference.predictor import load
    from fruitnet.inference.sources import predict_source

    if exported_format(args.weights):  # .onnx / OpenVINO IR: run in its runtime (CPU)
        predictor = load_exported(args.weights, args.conf, args.iou, imgsz=args.imgsz)
    else:
        predictor = load(args.weights, args.device, args.conf, args.iou, args.imgsz,
                         half=args.half, channels_last=args.channels_last,
                         compile=args.compile)  # fmt: skip
    result = predict_source(predictor, args.source, args.out, save_images=not args.no_save)
    if "frames" in result:
        n = sum(len(f["detections"]) for f in result["frames"])
        print(f"{len(result['frames'])} frames, {n} detections -> {args.out}/{result['output']}")
    else:
        n = sum(len(r["detections"]) for r in result["images"])
        skipped = f", {len(result['skipped'])} skipped" if result["skipped"] else ""
        print(f"{len(result['images'])} images, {n} detections{skipped} -> "
              f"{args.out}/predictions.json")  # fmt: skip
    return 0
