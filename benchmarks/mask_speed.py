"""Time per image of mask assembly: :func:`fruitnet.ops.process_masks` against the naive path.

The naive path is the textbook one: ``sigmoid(coeffs @ protos)`` for every instance at proto size,
bilinear upsample of the full stack to the network input, letterbox crop, bilinear resize to the
original, crop to the boxes, threshold 0.5. ``process_masks`` computes the same masks on the box
windows only (per-instance IoU against the naive masks is printed; the tests require >= 0.99).

Inputs: 32 smooth random prototypes at 160 x 160 (640 x 640 network input), ``--instances``
boxes 30-150 px, originals 640 x 640 (no letterbox), 480 x 640 and 1080 x 1920 (letterboxed).
torch and OpenCV use 2 threads. Wall time and process CPU time (all threads) are reported: when
other processes share the cores, wall time includes waiting.

Usage::

    python benchmarks/mask_speed.py [--instances 20] [--repeats 20]
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from fruitnet.ops.masks import _ratio_pad, crop_mask, process_masks


def naive_masks(
    protos: torch.Tensor, coeffs: torch.Tensor, boxes: torch.Tensor, input_hw: tuple[int, int],
    ori_shape: tuple[int, int], ratio_pad: tuple | None = None,
) -> np.ndarray:  # fmt: skip
    """The reference: full-size probability masks, then letterbox undo, crop and threshold."""
    (gain_h, gain_w), (pad_w, pad_h) = _ratio_pad(input_hw, ori_shape, ratio_pad)
    nm, hp, wp = protos.shape
    prob = torch.sigmoid(coeffs @ protos.reshape(nm, -1)).reshape(-1, hp, wp)
    prob = F.interpolate(prob[None], input_hw, mode="bilinear", align_corners=False)[0]
    top, left = round(pad_h - 0.1), round(pad_w - 0.1)
    nh, nw = round(ori_shape[0] * gain_h), round(ori_shape[1] * gain_w)
    prob = prob[:, top : top + nh, left : left + nw]
    prob = F.interpolate(prob[None], tuple(ori_shape), mode="bilinear", align_corners=False)[0]
    b = boxes.to(torch.float64).clone()
    b[:, [0, 2]] = ((b[:, [0, 2]] - pad_w) / gain_w).clamp(0, ori_shape[1])
    b[:, [1, 3]] = ((b[:, [1, 3]] - pad_h) / gain_h).clamp(0, ori_shape[0])
    return (crop_mask(prob, b) > 0.5).numpy()


def synthetic_instances(
    n: int, ori_shape: tuple[int, int], imgsz: int = 640, seed: int = 0
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, tuple[int, int]]:
    """Smooth prototypes, coefficients and network-pixel boxes inside the letterboxed image."""
    g = torch.Generator().manual_seed(seed)
    coarse = torch.randn(1, 32, imgsz // 16, imgsz // 16, generator=g)
    protos = F.interpolate(coarse, (imgsz // 4, imgsz // 4), mode="bilinear")[0] * 2
    coeffs = torch.randn(n, 32, generator=g)
    (gain_h, gain_w), (pad_w, pad_h) = _ratio_pad((imgsz, imgsz), ori_shape, None)
    lo = torch.tensor([pad_w, pad_h])
    span = torch.tensor([ori_shape[1] * gain_w, ori_shape[0] * gain_h])
    wh = 30 + torch.rand(n, 2, generator=g) * 120
    xy = lo + torch.rand(n, 2, generator=g) * (span - wh).clamp(min=1)
    return protos, coeffs, torch.cat([xy, torch.minimum(xy + wh, lo + span)], 1), (imgsz, imgsz)


def _time(fn, repeats: int) -> tuple[float, float]:
    """Best wall and process-CPU milliseconds per call over ``repeats`` calls."""
    fn()
    walls, cpus = [], []
    for _ in range(repeats):
        w, c = time.perf_counter(), time.process_time()
        fn()
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    return 1000 * min(walls), 1000 * min(cpus)


def main(argv: list[str] | None = None) -> None:
    """Print the Markdown table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--instances", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args(argv)
    torch.set_num_threads(2)
    cv2.setNumThreads(2)
    print(f"{args.instances} instances, protos 32x160x160, network input 640x640, 2 threads\n")
    print("| original | naive ms (cpu) | process_masks ms (cpu) | speed-up | min IoU |")
    print("|---|---:|---:|---:|---:|")
    for ori in ((640, 640), (480, 640), (1080, 1920)):
        protos, coeffs, boxes, input_hw = synthetic_instances(args.instances, ori)
        ref = naive_masks(protos, coeffs, boxes, input_hw, ori)
        ours = process_masks(protos, coeffs, boxes, input_hw, ori)
        inter, union = (ref & ours).sum((1, 2)), (ref | ours).sum((1, 2))
        iou = np.where(union > 0, inter / np.maximum(union, 1), 1.0).min()
        call = (protos, coeffs, boxes, input_hw, ori)
        t_ref = _time(lambda a=call: naive_masks(*a), args.repeats)
        t_ours = _time(lambda a=call: process_masks(*a), args.repeats)
        print(
            f"| {ori[0]}x{ori[1]} | {t_ref[0]:.2f} ({t_ref[1]:.2f}) | {t_ours[0]:.2f} "
            f"({t_ours[1]:.2f}) | {t_ref[0] / t_ours[0]:.1f}x | {iou:.4f} |"
        )


if __name__ == "__main__":
    main()
