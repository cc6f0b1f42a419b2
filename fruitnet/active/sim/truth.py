"""Per-fruit ground truth of a render: exact projections, visible / amodal masks, the frame.

A fruit's amodal mask is the exact perspective projection of its sphere
(:func:`fruitnet.active.sim.camera.sphere_mask`); its visible mask is where the segmentation
buffer names it, intersected with the amodal mask (so visible ⊆ amodal by construction).
"""

from __future__ import annotations

import numpy as np

from fruitnet.active.sim.camera import sphere_mask
from fruitnet.active.sim.frame import SimFrame
from fruitnet.structures.camera import Intrinsics

__all__ = ["assemble_frame", "project_fruit"]


def _tight_box(mask: np.ndarray, u0: int, v0: int) -> np.ndarray:
    """xyxy (exclusive ends) of a local mask with top-left pixel ``(u0, v0)``; NaN when empty."""
    ys, xs = np.nonzero(mask.any(axis=1))[0], np.nonzero(mask.any(axis=0))[0]
    if not len(xs):
        return np.full(4, np.nan)
    return np.array([u0 + xs[0], v0 + ys[0], u0 + xs[-1] + 1, v0 + ys[-1] + 1], np.float64)


def project_fruit(
    center_mm: np.ndarray, radius_mm: float, box: np.ndarray, area: float, intr: Intrinsics
) -> tuple[tuple[int, int, int, int] | None, np.ndarray | None, int, float]:
    """Exact projection of one fruit: (evaluated box, its mask, in-image pixels, full pixels).

    The mask is evaluated on the full projection's box clipped to the image grown by one image
    size each side; the full-projection size is the pixel count there, or the analytic ellipse
    area when the projection reaches beyond it (a fruit almost touching the lens).
    """
    w, h = intr.width, intr.height
    u0, v0, u1, v1 = (int(v) for v in box)
    if not np.isfinite(area) or u1 <= 0 or v1 <= 0 or u0 >= w or v0 >= h:
        return None, None, 0, area
    clipped = (max(u0, -w), max(v0, -h), min(u1, 2 * w), min(v1, 2 * h))
    mask = sphere_mask(center_mm, radius_mm, intr, clipped)
    cu0, cv0 = max(u0, 0) - clipped[0], max(v0, 0) - clipped[1]
    cu1, cv1 = min(u1, w) - clipped[0], min(v1, h) - clipped[1]
    in_image = int(mask[cv0:cv1, cu0:cu1].sum())
    full = float(mask.sum()) if clipped == (u0, v0, u1, v1) else area
    return clipped, mask, in_image, full


def assemble_frame(rgb, depth, fruit_map, rows, centers, radii, intr, pose, amodal) -> SimFrame:
    """The :class:`SimFrame` of one render.

    Args:
        rgb: ``(H, W, 3)`` image; depth: ``(H, W)`` mm.
        fruit_map: ``(H, W)`` fruit index of the nearest surface (−1: none).
        rows: Per reported fruit ``(index, evaluated box, its exact mask, full pixels)`` from
            :func:`project_fruit`.
        centers: ``(N, 3)`` camera-frame centres (mm) of all fruits; radii ``(N,)`` mm.
        intr: Intrinsics of the render; pose its camera pose.
        amodal: Whether to return full-image amodal masks.
    """
    h, w = depth.shape
    n = len(rows)
    visible = np.zeros((n, h, w), bool)
    amodal_masks = np.zeros((n, h, w), bool) if amodal else None
    boxes, amodal_boxes = np.full((n, 4), np.nan), np.full((n, 4), np.nan)
    counts = np.zeros((n, 3), np.float64)  # visible, amodal in image, full projection
    for row, (k, box, mask, full) in enumerate(rows):
        counts[row, 2] = full
        if box is None:
            continue
        u0, v0, u1, v1 = box
        cu0, cv0, cu1, cv1 = max(u0, 0), max(v0, 0), min(u1, w), min(v1, h)
        if cu0 >= cu1 or cv0 >= cv1:
            continue
        clip = mask[cv0 - v0 : cv1 - v0, cu0 - u0 : cu1 - u0]
        vis = (fruit_map[cv0:cv1, cu0:cu1] == k) & clip
        visible[row, cv0:cv1, cu0:cu1] = vis
        if amodal_masks is not None:
            amodal_masks[row, cv0:cv1, cu0:cu1] = clip
        counts[row, 0], counts[row, 1] = vis.sum(), clip.sum()
        boxes[row] = _tight_box(vis, cu0, cv0)
        amodal_boxes[row] = _tight_box(clip, cu0, cv0)
    vis_n, amo_n, full_n = counts.T
    with np.errstate(divide="ignore", invalid="ignore"):
        occlusion = np.where(amo_n > 0, 1.0 - vis_n / amo_n, 1.0)
        truncation = np.clip(np.where(full_n > 0, 1.0 - amo_n / full_n, 1.0), 0.0, 1.0)
        visible_fraction = np.where(full_n > 0, vis_n / full_n, 0.0)
    ids = np.array([r[0] for r in rows], np.int64)
    return SimFrame(
        rgb=rgb,
        depth=depth,
        fruit_ids=ids,
        visible_masks=visible,
        amodal_masks=amodal_masks,
        occlusion=occlusion,
        truncation=truncation,
        visible_fraction=visible_fraction,
        boxes=boxes,
        amodal_boxes=amodal_boxes,
        centers_camera_mm=centers[ids].reshape(n, 3),
        diameters_mm=radii[ids] * 2.0,
        visible_pixels=counts[:, 0].astype(np.int64),
        amodal_pixels=counts[:, 1].astype(np.int64),
        full_pixels=counts[:, 2],
        pose=pose,
        intrinsics=intr,
    )
