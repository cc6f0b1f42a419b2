"""Hand-drawn scenes for the harvest tests: shaded fruit discs on leaves, with sphere depth."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from fruitnet.harvest.camera import Intrinsics

H, W = 240, 320
FOCAL = 400.0


@dataclass
class Scene:
    image: np.ndarray
    depth: np.ndarray
    camera: Intrinsics
    center: tuple[float, float]
    radius: float
    diameter_mm: float
    depth_center_mm: float
    visible: np.ndarray  # bool mask of visible fruit pixels
    amodal: np.ndarray  # bool mask of the whole disc

    @property
    def box(self) -> list[float]:
        """Amodal box in pixel-edge coordinates (pixel ``i`` spans ``[i, i + 1)``)."""
        (cx, cy), r = self.center, self.radius
        return [cx - r + 0.5, cy - r + 0.5, cx + r + 0.5, cy + r + 0.5]

    @property
    def occlusion(self) -> float:
        return 1.0 - self.visible.sum() / self.amodal.sum()


def antialiased_disc(cx: float, cy: float, r: float, shape=(H, W), ss: int = 8) -> np.ndarray:
    """Coverage in [0, 1] of a disc (pixel centres at integer coordinates)."""
    h, w = shape
    ys = (np.arange(h * ss) + 0.5) / ss - 0.5
    xs = (np.arange(w * ss) + 0.5) / ss - 0.5
    inside = (xs[None, :] - cx) ** 2 + (ys[:, None] - cy) ** 2 <= r * r
    return inside.reshape(h, ss, w, ss).mean(axis=(1, 3))


def make_scene(
    radius: float = 50.0,
    center: tuple[float, float] = (160.3, 120.6),
    colour=(200, 35, 30),
    occluder_frac: float = 0.0,
    seed: int = 0,
    noise: float = 6.0,
) -> Scene:
    """A shaded sphere, optionally covered from the right by a leaf-green rectangle.

    ``occluder_frac`` is the fraction of the diameter covered (measured from the right edge).
    """
    rng = np.random.default_rng(seed)
    cam = camera()
    cx, cy = center
    img = np.empty((H, W, 3), np.float64)
    img[:] = (45, 110, 40)
    img += rng.normal(0, noise, img.shape)
    cover = antialiased_disc(cx, cy, radius)
    yy, xx = np.mgrid[:H, :W]
    rho2 = ((xx - cx) ** 2 + (yy - cy) ** 2) / radius**2
    light = np.clip(
        0.55
        + 0.45
        * (1 - ((xx - cx + 0.4 * radius) ** 2 + (yy - cy + 0.4 * radius) ** 2) / (2.2 * radius**2)),
        0.45,
        1.0,
    )
    fruit = np.asarray(colour, np.float64)[None, None] * light[..., None]
    img = img * (1 - cover[..., None]) + fruit * cover[..., None]
    diameter_mm = 80.0
    z_center = FOCAL * (diameter_mm / 2) / radius
    r_mm = diameter_mm / 2
    depth = np.full((H, W), 1500.0)
    on = rho2 < 1
    depth[on] = z_center - r_mm * np.sqrt(1 - rho2[on])
    amodal = rho2 <= 1
    visible = amodal.copy()
    if occluder_frac > 0:
        x0 = cx + radius - 2 * radius * occluder_frac
        leaf = xx >= x0
        img[leaf] = (30, 125, 50)
        img[leaf] += rng.normal(0, noise, (leaf.sum(), 3))
        depth[leaf] = z_center - 2 * r_mm
        visible &= ~leaf
    img = np.clip(img, 0, 255).astype(np.uint8)
    return Scene(
        img,
        np.round(depth).astype(np.uint16),
        cam,
        (cx, cy),
        radius,
        diameter_mm,
        z_center,
        visible,
        amodal,
    )


def coarse_mask(visible: np.ndarray, shift: int = 1) -> np.ndarray:
    """What a prototype mask head draws: the mask at a quarter of the resolution, upsampled
    bilinearly, thresholded and a pixel off."""
    v = visible.astype(np.float32)
    small = cv2.resize(v, (v.shape[1] // 4, v.shape[0] // 4), interpolation=cv2.INTER_AREA)
    up = cv2.resize(small, (v.shape[1], v.shape[0]), interpolation=cv2.INTER_LINEAR) > 0.5
    return np.roll(up, (shift, shift), (0, 1))


def camera() -> Intrinsics:
    """The fixtures' camera: f = 400 px, principal point at the image centre, no distortion."""
    return Intrinsics(FOCAL, FOCAL, (W - 1) / 2, (H - 1) / 2, W, H)
