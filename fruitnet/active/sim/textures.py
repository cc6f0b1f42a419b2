"""Procedural textures of the orchard scenes (pure numpy + OpenCV, reproducible from a seed).

- a leaf atlas: a grid of leaf blades (colour, lighter midrib and veins, a tip-to-base gradient)
  and one bark cell, indexed by UV, so one mesh body draws leaves of many colours and branches;
- fruit skins: lenticel speckle and faint streaks, tinted by each fruit's rgba, and a partially
  ripe skin with a streaky blush;
- a backdrop panorama: out-of-focus far foliage with sky gaps, looked up per ray direction for
  the pixels where the renderer hit nothing (the background is at infinity: depth 0).
"""

from __future__ import annotations

import cv2
import numpy as np

from fruitnet.active.sim.camera import CameraPose
from fruitnet.structures.camera import Intrinsics

__all__ = ["BACKDROP_FIELD_DEG", "fruit_skin", "leaf_atlas", "make_backdrop", "render_backdrop"]

# azimuth (around world z, 0 = +y) and elevation spanned by the backdrop panorama, degrees
BACKDROP_FIELD_DEG = (200.0, 140.0)


def leaf_atlas(
    rng: np.random.Generator, greens: np.ndarray, cells: int = 8, px: int = 64
) -> np.ndarray:
    """``(cells·px, cells·px, 3)`` uint8 RGB atlas of ``cells² − 1`` leaf blades and bark.

    Cell ``(i, j)`` spans UV ``[j/cells, (j+1)/cells] × [i/cells, (i+1)/cells]``; within a leaf
    cell the leaf's length runs along ``u`` and its width along ``v``. The last cell is bark:
    brown with streaks along ``u`` (a branch's axis).
    """
    u = (np.arange(px) + 0.5) / px - 0.5
    along, across = np.meshgrid(u, u)  # along = u (columns), across = v (rows)
    atlas = np.zeros((cells * px, cells * px, 3), np.float64)
    midrib = np.exp(-((across / 0.02) ** 2)) * 0.25
    veins = 0.08 * np.exp(-(((np.abs(across) * 2.2 - (along + 0.5) % 0.14) / 0.02) ** 2))
    rib = (midrib + veins)[..., None] * np.array([0.35, 0.4, 0.2])
    for i in range(cells):
        for j in range(cells):
            base = greens[rng.integers(len(greens))] * rng.uniform(0.75, 1.25)
            base = base + rng.normal(0, 0.03, 3) * [1.0, 0.6, 0.6]
            if rng.random() < 0.12:  # an old yellowing leaf now and then
                base = base * [1.7, 1.15, 0.6]
            shade = 1.0 + 0.18 * along + rng.normal(0, 0.025, (px, px))
            atlas[i * px : (i + 1) * px, j * px : (j + 1) * px] = base * shade[..., None] + rib
    bark = np.array([0.33, 0.24, 0.15]) * rng.uniform(0.75, 1.2)
    streaks = cv2.GaussianBlur(rng.normal(0, 0.12, (px, 1)), (0, 0), 1.0)  # constant along u
    grain = 1.0 + streaks + cv2.GaussianBlur(rng.normal(0, 0.05, (px, px)), (0, 0), 1.0)
    atlas[-px:, -px:] = bark * grain[..., None]
    return np.clip(atlas * 255.0, 0, 255).astype(np.uint8)


def fruit_skin(
    rng: np.random.Generator,
    size: int = 128,
    base_rgb: np.ndarray | None = None,
    blush_rgb: np.ndarray | None = None,
) -> np.ndarray:
    """``(size, 2·size, 3)`` uint8 fruit skin in the UV-sphere layout (rows: pole to pole).

    Lenticel speckle and faint streaks on near-white, to be tinted by each fruit's rgba; with
    ``base_rgb`` and ``blush_rgb`` a partially ripe skin instead: a streaky blush over the
    northern cap (its edge wanders with longitude) fading into the ground colour.
    """
    h, w = size, 2 * size
    skin = np.full((h, w), 0.93)
    skin += cv2.GaussianBlur(rng.normal(0, 0.06, (h, w)), (0, 0), 1.5)
    streaks = cv2.GaussianBlur(rng.normal(0, 0.25, (1, w)), (0, 0), 2.0)
    skin += 0.08 * np.repeat(streaks, h, axis=0) * np.sin(np.linspace(0, np.pi, h))[:, None]
    skin[rng.random((h, w)) < 0.006] += 0.12  # lenticels
    rgb = np.repeat(np.clip(skin, 0, 1)[..., None], 3, axis=2) * [1.0, 1.0, 0.96]
    if base_rgb is not None and blush_rgb is not None:
        # 0 at the blush pole (+z of the sphere: TinyRenderer reads texture rows bottom-up)
        theta = np.linspace(1.0, 0.0, h)[:, None]
        edge = 0.45 + 0.12 * np.sin(np.linspace(0, 2 * np.pi, w) * 3 + rng.uniform(0, 6.3))
        edge = edge + cv2.GaussianBlur(rng.normal(0, 0.12, (1, w)), (0, 0), 3.0)
        stripes = 0.5 + 0.5 * np.repeat(streaks, h, axis=0) * 3.0
        blush = np.clip((edge.reshape(1, w) - theta) / 0.12 + stripes - 0.5, 0, 1)[..., None]
        rgb = rgb * (np.asarray(base_rgb) * (1 - blush) + np.asarray(blush_rgb) * blush)
    return np.clip(rgb * 255.0, 0, 255).astype(np.uint8)


def make_backdrop(rng: np.random.Generator, sky_rgb: np.ndarray, greens: np.ndarray) -> np.ndarray:
    """``(280, 400, 3)`` uint8 panorama (rows: elevation top→bottom, columns: azimuth)."""
    h, w = 280, 400
    elevation = np.linspace(1.0, -1.0, h)[:, None]
    img = np.empty((h, w, 3))
    img[:] = np.asarray(greens[2]) * 0.6
    # sky shows through the top of the canopy; the far foliage is a blur of leaf clusters
    sky = np.clip((elevation - 0.15 + 0.25 * rng.random((1, w))) * 2.0, 0, 1)
    img = img * (1 - sky[..., None]) + np.asarray(sky_rgb) * sky[..., None]
    for _ in range(900):
        c = (int(rng.integers(w)), int(rng.integers(h)))
        axes = (int(rng.integers(3, 14)), int(rng.integers(2, 8)))
        colour = greens[rng.integers(len(greens))] * rng.uniform(0.4, 1.1)
        cv2.ellipse(img, c, axes, float(rng.uniform(0, 180)), 0, 360, colour.tolist(), -1)
    img = cv2.GaussianBlur(img, (0, 0), 2.0)
    return np.clip(img * 255.0, 0, 255).astype(np.uint8)


def render_backdrop(
    panorama: np.ndarray, pose: CameraPose, intr: Intrinsics, step: int = 4
) -> np.ndarray:
    """The backdrop as the camera sees it: ``(H, W, 3)`` uint8.

    The panorama is at infinity and blurred, so it is looked up on a grid of every ``step``-th
    pixel and upsampled bilinearly (the per-frame cost stays well below a millisecond).
    """
    w, h = intr.width, intr.height
    gw, gh = -(-w // step) + 1, -(-h // step) + 1
    cols = np.arange(gw, dtype=np.float64) * step
    rows = np.arange(gh, dtype=np.float64) * step
    x = ((cols - intr.cx) / intr.fx)[None, :].repeat(gh, 0)
    y = ((rows - intr.cy) / intr.fy)[:, None].repeat(gw, 1)
    rays = np.stack([x, y, np.ones_like(x)], axis=-1) @ pose.rotation  # camera → world directions
    az = np.degrees(np.arctan2(rays[..., 0], rays[..., 1]))
    el = np.degrees(np.arctan2(rays[..., 2], np.hypot(rays[..., 0], rays[..., 1])))
    ph, pw = panorama.shape[:2]
    map_x = (((az / BACKDROP_FIELD_DEG[0]) + 0.5) * pw).astype(np.float32)
    map_y = ((0.5 - el / BACKDROP_FIELD_DEG[1]) * ph).astype(np.float32)
    coarse = cv2.remap(panorama, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    big = cv2.resize(
        coarse, ((gw - 1) * step + 1, (gh - 1) * step + 1), interpolation=cv2.INTER_LINEAR
    )
    return big[:h, :w]
