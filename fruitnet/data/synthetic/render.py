"""OpenCV/numpy rasteriser of a :class:`Scene` with a per-pixel depth test.

Every object is rasterised once, in a local window, into (mask, depth, colour); a pixel is written
where the object is nearer than what the z-buffer holds. The same masks give the amodal masks
(the full rasterised shape) and, through the final id map, the visible masks, so the ground truth
is exactly what is drawn. Fruit pixels get the sphere surface depth ``Z - R·sqrt(1 - q²)``
(``q`` = distance to the disc centre / ``r_px``), the same ``q`` that drives the shading normal.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from fruitnet.data.synthetic.camera import sphere_radius_px
from fruitnet.data.synthetic.scene import BACKGROUND_DEPTH_MM, Branch, Fruit, Leaf, Scene

_SHIFT = 4  # fixed-point bits for sub-pixel polygon drawing
CALYX_OUTER, CALYX_INNER = 0.4, 0.16  # calyx star radii / fruit radius


@dataclass
class Layer:
    """One rasterised object: its amodal mask in the window ``(y0, x0)`` and what it is."""

    obj: int
    y0: int
    x0: int
    mask: np.ndarray
    kind: str  # fruit | calyx | leaf | branch
    parent: int = -1


@dataclass
class Frame:
    """Render result: image, depth, id map and the layers (amodal masks) by object id."""

    image: np.ndarray
    depth: np.ndarray
    ids: np.ndarray
    layers: dict[int, Layer] = field(default_factory=dict)


class Canvas:
    """Colour buffer + z-buffer + id map."""

    def __init__(self, h: int, w: int, background: np.ndarray) -> None:
        self.img = background.astype(np.float32)
        self.z = np.full((h, w), BACKGROUND_DEPTH_MM, np.float32)
        self.ids = np.full((h, w), -1, np.int32)
        self.h, self.w = h, w

    def paint(self, y0: int, x0: int, mask: np.ndarray, depth, colour, obj: int) -> None:
        """Depth-tested write of a window; ``depth``/``colour`` are scalars or per-pixel."""
        h, w = mask.shape
        zwin = self.z[y0 : y0 + h, x0 : x0 + w]
        win = mask & (depth < zwin)
        if isinstance(depth, np.ndarray):
            zwin[win] = depth[win]
        else:
            zwin[win] = depth
        cwin = self.img[y0 : y0 + h, x0 : x0 + w]
        cwin[win] = colour[win] if colour.ndim == 3 else colour
        self.ids[y0 : y0 + h, x0 : x0 + w][win] = obj


def _window(lo: np.ndarray, hi: np.ndarray, h: int, w: int) -> tuple[int, int, int, int] | None:
    x0, y0 = max(int(np.floor(lo[0])), 0), max(int(np.floor(lo[1])), 0)
    x1, y1 = min(int(np.ceil(hi[0])) + 1, w), min(int(np.ceil(hi[1])) + 1, h)
    return (y0, x0, y1, x1) if x1 > x0 and y1 > y0 else None


def _poly_mask(points: np.ndarray, win: tuple[int, int, int, int], thickness: int = 0):
    y0, x0, y1, x1 = win
    m = np.zeros((y1 - y0, x1 - x0), np.uint8)
    pts = np.round((points - [x0, y0]) * (1 << _SHIFT)).astype(np.int32)
    if thickness:
        cv2.polylines(m, [pts], False, 1, thickness, cv2.LINE_8, _SHIFT)
    else:
        cv2.fillPoly(m, [pts], 1, cv2.LINE_8, _SHIFT)
    return m.astype(bool)


def background(scene: Scene) -> np.ndarray:
    """Sky/foliage gradient with blurred foliage blobs and trunks (float RGB 0..1).

    Drawn at a quarter of the resolution and blurred there, then upsampled: it is out of focus
    anyway, and this keeps the cost independent of clutter detail.
    """
    cam, rng = scene.camera, np.random.default_rng(scene.background_seed)
    H, W = cam.height, cam.width
    h, w = max(H // 4, 8), max(W // 4, 8)
    horizon = rng.uniform(0.1, 0.5)
    t = np.linspace(0, 1, h, dtype=np.float32)[:, None]
    sky = np.array(rng.uniform([0.55, 0.7, 0.8], [0.8, 0.9, 1.0]), np.float32)
    ground = np.array(rng.uniform([0.2, 0.3, 0.1], [0.35, 0.45, 0.2]), np.float32)
    a = np.clip((t - horizon) / 0.2 + 0.5, 0, 1)[..., None]
    img = np.ascontiguousarray(np.broadcast_to((1 - a) * sky + a * ground, (h, w, 3)))
    for _ in range(int(rng.integers(1, 4))):  # distant trunks
        x = rng.uniform(0, w)
        tw = max(rng.uniform(0.02, 0.06) * w, 1.0)
        cv2.rectangle(
            img,
            (int(x), int(horizon * h)),
            (int(x + tw), h),
            rng.uniform(0.15, 0.3, 3).tolist(),
            -1,
        )
    n = int(rng.integers(40, 90))
    centres = rng.uniform(0, 1, (n, 2)) * [w, h]
    axes = rng.uniform(0.02, 0.09, (n, 2)) * w
    cols = rng.uniform([0.05, 0.2, 0.03], [0.3, 0.55, 0.2], (n, 3))
    for c, ax, col, ang in zip(centres, axes, cols, rng.uniform(0, 180, n)):
        cv2.ellipse(
            img,
            (int(c[0]), int(c[1])),
            (int(ax[0]) + 1, int(ax[1]) + 1),
            float(ang),
            0,
            360,
            col.tolist(),
            -1,
        )
    img = cv2.GaussianBlur(img, (0, 0), sigmaX=max(w / 100, 0.6))
    return cv2.resize(img, (W, H), interpolation=cv2.INTER_LINEAR)


def _fruit(canvas: Canvas, scene: Scene, f: Fruit, obj: int, frame: Frame) -> None:
    cam = scene.camera
    u, v = cam.camera_to_pixel(f.center[None])[0]
    r = sphere_radius_px(cam, f.diameter, f.center[2])
    win = _window(np.array([u - r, v - r]), np.array([u + r, v + r]), canvas.h, canvas.w)
    if win is None:
        return
    y0, x0, y1, x1 = win
    ys, xs = np.mgrid[y0:y1, x0:x1].astype(np.float32)
    qx, qy = (xs - u) / r, (ys - v) / r
    q2 = qx**2 + qy**2
    mask = q2 <= 1.0
    nz = -np.sqrt(np.clip(1 - q2, 0, 1))
    R = f.diameter / 2
    depth = (f.center[2] + R * nz).astype(np.float32)
    normal = np.stack([qx, qy, nz], -1)
    light = scene.light_dir
    lam = np.clip(normal @ light, 0, None)
    refl = 2 * lam[..., None] * normal - light  # mirror of the light about the normal
    spec = np.clip(-refl[..., 2], 0, None) ** scene.shininess * scene.specular
    tex_rng = np.random.default_rng(f.texture_seed)
    tex = cv2.resize(
        tex_rng.uniform(0, 1, (5, 5)).astype(np.float32),
        (x1 - x0, y1 - y0),
        interpolation=cv2.INTER_CUBIC,
    )[..., None]
    albedo = f.albedo * (1 - 0.35 * tex) + f.streak * 0.35 * tex
    colour = albedo * (scene.ambient + scene.diffuse * lam[..., None]) + spec[..., None]
    canvas.paint(y0, x0, mask, depth, colour.astype(np.float32), obj)
    frame.layers[obj] = Layer(obj, y0, x0, mask, "fruit")
    if f.calyx_dir is not None:
        _calyx(canvas, scene, f, obj, (u, v, r), (mask, depth, win), frame)


def calyx_point(f: Fruit) -> np.ndarray:
    """3-D calyx centre on the fruit surface (mm)."""
    return f.center + f.diameter / 2 * f.calyx_dir


def _calyx(canvas: Canvas, scene: Scene, f: Fruit, parent: int, disc, fruit_win, frame) -> None:
    u, v, r = disc
    fruit_mask, fruit_depth, (y0, x0, y1, x1) = fruit_win
    # In the weak-perspective disc model the calyx lies at centre + r·(dx, dy).
    cu, cv_ = u + r * f.calyx_dir[0], v + r * f.calyx_dir[1]
    k = np.arange(10)
    rad = np.where(k % 2 == 0, CALYX_OUTER, CALYX_INNER) * r
    ang = f.calyx_angle + k * np.pi / 5
    star = np.stack([rad * np.cos(ang), rad * np.sin(ang)], 1)
    d = np.hypot(f.calyx_dir[0], f.calyx_dir[1])
    phi = np.arctan2(f.calyx_dir[1], f.calyx_dir[0]) if d > 1e-9 else 0.0
    rot = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
    squash = rot @ np.diag([-f.calyx_dir[2], 1.0]) @ rot.T  # foreshortening by cos(theta)
    star = star @ squash.T + [cu, cv_]
    mask = _poly_mask(star, (y0, x0, y1, x1)) & fruit_mask
    if not mask.any():
        return
    colour = np.array([0.13, 0.36, 0.08], np.float32) * (scene.ambient + scene.diffuse * 0.6)
    obj = parent + 1  # fruit ids are even, their calyx the next odd id
    canvas.paint(y0, x0, mask, fruit_depth - 1.0, colour, obj)
    frame.layers[obj] = Layer(obj, y0, x0, mask, "calyx", parent)


def _leaf(canvas: Canvas, scene: Scene, leaf: Leaf, obj: int) -> None:
    win = _window(leaf.outline.min(0), leaf.outline.max(0), canvas.h, canvas.w)
    if win is None:
        return
    mask = _poly_mask(leaf.outline, win)
    y0, x0, y1, x1 = win
    ys, xs = np.mgrid[y0:y1, x0:x1].astype(np.float32)
    a, b = leaf.midrib
    axis = (b - a) / max(np.linalg.norm(b - a), 1e-6)
    along = ((xs - a[0]) * axis[0] + (ys - a[1]) * axis[1]) / max(np.linalg.norm(b - a), 1e-6)
    shade = (scene.ambient + scene.diffuse * (0.55 + 0.3 * along))[..., None]
    colour = (leaf.colour * shade).astype(np.float32)
    rib = _poly_mask(leaf.midrib, win, thickness=1)
    colour[rib] *= 0.7
    canvas.paint(y0, x0, mask, np.float32(leaf.depth), colour, obj)


def _branch(canvas: Canvas, scene: Scene, br: Branch, obj: int) -> None:
    t = br.thickness
    win = _window(br.points.min(0) - t, br.points.max(0) + t, canvas.h, canvas.w)
    if win is None:
        return
    mask = _poly_mask(br.points, win, thickness=max(int(round(t)), 1))
    colour = (br.colour * (scene.ambient + scene.diffuse * 0.5)).astype(np.float32)
    canvas.paint(win[0], win[1], mask, np.float32(br.depth), colour, obj)


def render(scene: Scene) -> Frame:
    """Rasterise a scene.

    Object ids: fruit i is ``2i`` and its calyx ``2i + 1``; leaves and branches get ids above.

    Returns:
        :class:`Frame` with uint8 RGB image (exposure, tint, blur and noise applied), uint16 depth
        in mm, the id map of the nearest object per pixel and the amodal layers.
    """
    cam = scene.camera
    canvas = Canvas(cam.height, cam.width, background(scene))
    frame = Frame(image=None, depth=None, ids=None)  # type: ignore[arg-type]
    for i, f in enumerate(scene.fruits):
        _fruit(canvas, scene, f, 2 * i, frame)
    base = 2 * len(scene.fruits)
    for j, leaf in enumerate(scene.leaves):
        _leaf(canvas, scene, leaf, base + j)
    base += len(scene.leaves)
    for j, br in enumerate(scene.branches):
        _branch(canvas, scene, br, base + j)
    gain = (scene.exposure * scene.tint * 255.0).astype(np.float32)
    img = canvas.img * gain
    if scene.blur_sigma:
        img = cv2.GaussianBlur(img, (0, 0), scene.blur_sigma)
    if scene.noise_std:
        noise_rng = np.random.default_rng(scene.background_seed + 1)
        img += noise_rng.standard_normal(img.shape, dtype=np.float32) * np.float32(scene.noise_std)
    img += 0.5
    frame.image = np.clip(img, 0, 255, out=img).astype(np.uint8)
    frame.depth = np.clip(np.round(canvas.z), 0, 65535).astype(np.uint16)
    frame.ids = canvas.ids
    return frame
