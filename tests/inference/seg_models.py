"""A small yolov8n-seg (visible or amodal) fitted for a few steps to one synthetic image, so that
inference tests see confident detections with non-trivial masks (not random weights)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch

import fruitnet

ROOT = Path(__file__).resolve().parents[2]
IMGSZ = 96
#: (cx, cy, rx, ry) of the ellipses in the training image, in pixels; the last one is cut by
#: an occluding bar, which is what the amodal mask recovers.
SHAPES = ((28, 30, 16, 12), (66, 60, 18, 22))


def scene(h: int = IMGSZ, w: int = IMGSZ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """BGR image of two red ellipses (one crossed by a green bar) on grey noise, with visible and
    amodal bool masks ``[2, h, w]``, both at ``h x w`` (the shapes scale with the image)."""
    rng = np.random.default_rng(0)
    img = cv2.resize(rng.integers(90, 140, (h // 8, w // 8, 3), dtype=np.uint8), (w, h))
    amodal = np.zeros((len(SHAPES), h, w), np.uint8)
    sy, sx = h / IMGSZ, w / IMGSZ
    for i, (cx, cy, rx, ry) in enumerate(SHAPES):
        cv2.ellipse(amodal[i], (round(cx * sx), round(cy * sy)), (round(rx * sx), round(ry * sy)),
                    0, 0, 360, 1, -1)  # fmt: skip
    amodal = amodal.astype(bool)
    bar = np.zeros((h, w), bool)
    bar[round(52 * sy) : round(62 * sy), :] = True
    visible = amodal.copy()
    visible[1] &= ~bar
    img[amodal.any(0)] = (40, 40, 210)
    img[bar] = (40, 170, 40)
    return img, visible, amodal


def _targets(visible: np.ndarray, amodal: np.ndarray) -> torch.Tensor:
    rows = []
    for i, mask in enumerate(amodal):
        ys, xs = np.nonzero(mask)
        x1, y1, x2, y2 = xs.min(), ys.min(), xs.max() + 1, ys.max() + 1
        h, w = mask.shape
        rows.append([0, i % 2, (x1 + x2) / 2 / w, (y1 + y2) / 2 / h, (x2 - x1) / w, (y2 - y1) / h])
    return torch.tensor(rows, dtype=torch.float32)


def fitted_seg_model(amodal: bool = False, steps: int = 12, tmp_dir: Path | None = None):
    """yolov8n-seg (nc 2; ``amodal``: the Segment head's amodal branch) after ``steps`` Adam
    steps on :func:`scene`, in eval mode. Targets boxes are the amodal extents."""
    torch.manual_seed(0)
    config: str | Path = "yolov8n-seg.yaml"
    if amodal:
        text = (ROOT / "configs/models/yolov8-seg.yaml").read_text()
        text = text.replace("Segment, [nc, 32, 256]", "Segment, [nc, 32, 256, True]")
        assert "256, True]" in text
        config = Path(tmp_dir) / "yolov8-amodal-seg.yaml"
        config.write_text(text)
    model = fruitnet.build_model(config, scale="n", nc=2, names=["apple", "leaf"])
    with torch.no_grad():  # start from a higher class prior: confident boxes in a few steps
        for branch in model.head.cv3:
            branch[-1].bias.fill_(-3.0)
    img, visible, full = scene()
    x = torch.from_numpy(np.ascontiguousarray(img[:, :, ::-1].transpose(2, 0, 1))).float() / 255
    x = x[None].repeat(2, 1, 1, 1)
    targets = _targets(visible, full)
    targets = torch.cat([targets, targets.clone().index_fill_(1, torch.tensor([0]), 1.0)])

    def quarter(m: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(m[:, 2::4, 2::4]).astype(np.uint8))

    masks, amodal_masks = quarter(visible).repeat(2, 1, 1), quarter(full).repeat(2, 1, 1)
    criterion = model.head.build_loss({"overlap_mask": False})
    optimiser = torch.optim.Adam(model.parameters(), lr=1e-2)
    model.train()
    for _ in range(steps):
        loss, _ = criterion(model(x), targets, masks=masks,
                            amodal_masks=amodal_masks if amodal else None)  # fmt: skip
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    return model.eval()


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of two bool masks (1.0 when both are empty)."""
    union = np.logical_or(a, b).sum()
    return 1.0 if union == 0 else float(np.logical_and(a, b).sum() / union)
