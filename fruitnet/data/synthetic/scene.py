"""Random orchard scene descriptions: fruits (3-D spheres), leaves, branches, light, background.

Nothing here draws; :mod:`render` turns a :class:`Scene` into pixels. Sizes are real ones: apples
60–90 mm, tomatoes 40–80 mm, leaves 50–110 mm long, at 400–1400 mm from the camera, so that with
the default 50° field of view fruits are mostly 15–80 px across at 320 px.

Apple colour varies as in a mixed orchard: each apple's cultivar is drawn red / green / yellow with
probabilities 0.55 / 0.25 / 0.20, then a ripeness uniform in that cultivar's range (red 0.6–1.0,
green 0.05–0.4, yellow 0.4–0.8). A red apple's albedo is its red blended with the green of an
unripe apple, 50 % red at ripeness 0.6 up to fully red at 1.0 (so half-ripe reds are orange-brown);
green and yellow apples keep their own colour. Every fruit's albedo is then scaled by a brightness
factor uniform in 0.85–1.1 and mixed with a streak colour (up to 35 %) by its texture; scene light,
exposure and tint act on top. In the rendered images (30 frames, seed 0) a red-hue rule wide enough
for 80 % of red-apple pixels (OpenCV hue within 17 of 0) covers under 1 % of green and yellow
ones, so colour cannot stand in for a fruit mask. Tomatoes are ripe (red, 55 %) or unripe (green),
which their class names already say; their ``cultivar`` is ``None``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fruitnet.data.synthetic.camera import sphere_radius_px
from fruitnet.structures.camera import Intrinsics

CLASSES = {
    "apple": ["apple"],
    "tomato": ["tomato_ripe", "tomato_unripe", "calyx"],
}
BACKGROUND_DEPTH_MM = 4000.0

_APPLE_COLOURS = {  # albedo (RGB 0..1) of the ripe colour, secondary streak colour, ripeness range
    "red": ((0.72, 0.07, 0.06), (0.85, 0.55, 0.15), (0.6, 1.0)),
    "green": ((0.50, 0.78, 0.22), (0.75, 0.80, 0.30), (0.05, 0.4)),
    "yellow": ((0.92, 0.80, 0.25), (0.80, 0.55, 0.15), (0.4, 0.8)),
}


@dataclass
class Fruit:
    """A spherical fruit.

    Attributes:
        center: ``(X, Y, Z)`` in camera mm.
        diameter: True diameter in mm.
        albedo: Base RGB (0..1); ``streak``: the secondary colour mixed in by a texture.
        class_name: Class label.
        ripeness: 0 (unripe) … 1 (ripe).
        calyx_dir: Unit vector from the centre to the calyx (tomatoes), facing the camera.
        calyx_angle: In-plane rotation of the calyx star (radians).
        texture_seed: Seed of the fruit's colour texture.
        cultivar: Apple colour variety, ``red``, ``green`` or ``yellow`` (``None`` for tomatoes).
    """

    center: np.ndarray
    diameter: float
    albedo: np.ndarray
    streak: np.ndarray
    class_name: str
    ripeness: float
    calyx_dir: np.ndarray | None = None
    calyx_angle: float = 0.0
    texture_seed: int = 0
    cultivar: str | None = None


@dataclass
class Leaf:
    """A planar leaf facing the camera: outline in pixels at constant depth (mm)."""

    outline: np.ndarray
    depth: float
    colour: np.ndarray
    midrib: np.ndarray


@dataclass
class Branch:
    """A branch: a thick polyline in pixels at constant depth (mm)."""

    points: np.ndarray
    thickness: float
    depth: float
    colour: np.ndarray


@dataclass
class Scene:
    """Everything a frame contains."""

    camera: Intrinsics
    kind: str
    fruits: list[Fruit] = field(default_factory=list)
    leaves: list[Leaf] = field(default_factory=list)
    branches: list[Branch] = field(default_factory=list)
    light_dir: np.ndarray = field(default_factory=lambda: np.array([0.0, -0.5, -1.0]))
    ambient: float = 0.45
    diffuse: float = 0.6
    specular: float = 0.4
    shininess: float = 20.0
    exposure: float = 1.0
    tint: np.ndarray = field(default_factory=lambda: np.ones(3))
    background_seed: int = 0
    blur_sigma: float = 0.0
    noise_std: float = 0.0


#: Probabilities of the apple cultivars, in the order of :data:`APPLE_CULTIVARS`.
APPLE_CULTIVARS = ("red", "green", "yellow")
APPLE_CULTIVAR_P = (0.55, 0.25, 0.2)

_Draw = tuple[np.ndarray, np.ndarray, str, float, float, str | None]


def _apple(rng: np.random.Generator) -> _Draw:
    name = APPLE_CULTIVARS[rng.choice(3, p=list(APPLE_CULTIVAR_P))]
    ripe, streak, (lo, hi) = _APPLE_COLOURS[name]
    ripeness = float(rng.uniform(lo, hi))
    unripe = np.array(_APPLE_COLOURS["green"][0])
    mix = np.clip((ripeness - lo) / (hi - lo) * 0.5 + 0.5, 0, 1) if name == "red" else 1.0
    albedo = mix * np.array(ripe) + (1 - mix) * unripe
    return albedo, np.array(streak), "apple", ripeness, float(rng.uniform(60, 90)), name


def _tomato(rng: np.random.Generator) -> _Draw:
    if rng.random() < 0.55:
        ripeness = float(rng.uniform(0.7, 1.0))
        albedo = np.array([0.86, 0.10 + 0.25 * (1 - ripeness), 0.05])
        name, streak = "tomato_ripe", np.array([0.95, 0.35, 0.1])
    else:
        ripeness = float(rng.uniform(0.0, 0.35))
        albedo = np.array([0.42 + 0.4 * ripeness, 0.68, 0.22])
        name, streak = "tomato_unripe", np.array([0.62, 0.80, 0.35])
    return albedo, streak, name, ripeness, float(rng.uniform(40, 80)), None


def _fruits(rng: np.random.Generator, cam: Intrinsics, kind: str) -> list[Fruit]:
    n = int(rng.integers(3, 13))
    n_clusters = int(rng.integers(1, 4))
    centres = rng.uniform([0.15, 0.15], [0.85, 0.85], (n_clusters, 2)) * [cam.width, cam.height]
    cluster_z = rng.uniform(420, 1150, n_clusters)
    draw = _apple if kind == "apple" else _tomato
    fruits = []
    for _ in range(n):
        k = int(rng.integers(n_clusters))
        albedo, streak, name, ripeness, diam, cultivar = draw(rng)
        z = float(np.clip(cluster_z[k] + rng.normal(0, 120), 400, 1400))
        spread = 0.18 * cam.width
        u, v = np.clip(centres[k] + rng.normal(0, spread, 2), 0, [cam.width - 1, cam.height - 1])
        center = cam.pixel_to_camera([[u, v]], [z])[0]
        calyx_dir, calyx_angle = None, 0.0
        if kind == "tomato":
            # Off-centre on the visible hemisphere: 15–50° away from the line of sight.
            theta, phi = np.radians(rng.uniform(15, 50)), rng.uniform(0, 2 * np.pi)
            calyx_dir = np.array(
                [np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), -np.cos(theta)]
            )
            calyx_angle = float(rng.uniform(0, 2 * np.pi))
        fruits.append(
            Fruit(
                center,
                diam,
                albedo * rng.uniform(0.85, 1.1),
                streak,
                name,
                ripeness,
                calyx_dir,
                calyx_angle,
                int(rng.integers(2**31)),
                cultivar,
            )
        )
    return fruits


def _leaf(rng: np.random.Generator, cam: Intrinsics, uv: np.ndarray, depth: float) -> Leaf:
    length = cam.fx * rng.uniform(50, 110) / depth
    width = length * rng.uniform(0.35, 0.55) * rng.uniform(0.6, 1.0)  # tilt foreshortens width
    t = np.linspace(0, 1, 12)
    half = width / 2 * np.sin(np.pi * t) ** 0.8
    xs = np.concatenate([t, t[::-1]]) * length
    ys = np.concatenate([half, -half[::-1]])
    ang = rng.uniform(0, 2 * np.pi)
    rot = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    outline = np.stack([xs, ys], 1) @ rot.T + uv
    midrib = np.array([[0, 0], [length, 0]]) @ rot.T + uv
    rgb = np.array([rng.uniform(0.12, 0.35), rng.uniform(0.35, 0.65), rng.uniform(0.08, 0.25)])
    return Leaf(outline, depth, rgb * rng.uniform(0.7, 1.3), midrib)


def _branch(rng: np.random.Generator, cam: Intrinsics, depth: float) -> Branch:
    n = int(rng.integers(3, 6))
    start = rng.uniform(0, 1, 2) * [cam.width, cam.height]
    heading = rng.uniform(0, 2 * np.pi)
    pts = [start]
    for _ in range(n - 1):
        heading += rng.normal(0, 0.35)
        step = rng.uniform(0.1, 0.3) * cam.width
        pts.append(pts[-1] + step * np.array([np.cos(heading), np.sin(heading)]))
    thickness = max(cam.fx * rng.uniform(10, 28) / depth, 2.0)
    grey = rng.uniform(0.18, 0.35)
    colour = np.array([grey * 1.25, grey, grey * 0.75])
    return Branch(np.array(pts), thickness, depth, colour)


def sample_scene(rng: np.random.Generator, camera: Intrinsics, kind: str = "apple") -> Scene:
    """Draw a random scene.

    Args:
        rng: Source of all randomness of the frame.
        camera: Intrinsics.
        kind: ``apple`` or ``tomato``.

    Returns:
        The scene: 3–12 fruits in 1–3 clusters, leaves in front of and behind them (some hugging
        fruits to occlude them partly), 1–4 branches, random light, exposure and camera noise.
    """
    if kind not in CLASSES:
        raise ValueError(f"unknown kind {kind!r}; expected one of {sorted(CLASSES)}")
    fruits = _fruits(rng, camera, kind)
    leaves = []
    for _ in range(int(rng.integers(15, 35))):  # free leaves at any depth
        uv = rng.uniform(-0.05, 1.05, 2) * [camera.width, camera.height]
        leaves.append(_leaf(rng, camera, uv, float(rng.uniform(350, 1700))))
    for f in fruits:  # leaves hugging fruits: just in front of or behind them
        for _ in range(int(rng.poisson(0.9))):
            uv = camera.camera_to_pixel(f.center[None])[0]
            r = sphere_radius_px(camera, f.diameter, f.center[2])
            offset = rng.normal(0, 1.1 * r, 2)
            gap = rng.uniform(10, 80) * (1 if rng.random() < 0.4 else -1)
            depth = f.center[2] + (f.diameter / 2 + gap if gap > 0 else -f.diameter / 2 + gap)
            leaves.append(_leaf(rng, camera, uv + offset, float(max(depth, 250.0))))
    branches = [
        _branch(rng, camera, float(rng.uniform(500, 1800))) for _ in range(int(rng.integers(1, 5)))
    ]
    light = np.array([rng.uniform(-0.7, 0.7), rng.uniform(-0.9, 0.2), -1.0])
    return Scene(
        camera=camera,
        kind=kind,
        fruits=fruits,
        leaves=leaves,
        branches=branches,
        light_dir=light / np.linalg.norm(light),
        ambient=float(rng.uniform(0.3, 0.55)),
        diffuse=float(rng.uniform(0.5, 0.8)),
        specular=float(rng.uniform(0.15, 0.6)),
        shininess=float(rng.uniform(8, 40)),
        exposure=float(rng.uniform(0.75, 1.25)),
        tint=rng.uniform(0.9, 1.1, 3),
        background_seed=int(rng.integers(2**31)),
        blur_sigma=float(rng.uniform(0.4, 1.2)) if rng.random() < 0.3 else 0.0,
        noise_std=float(rng.uniform(2, 6)) if rng.random() < 0.3 else 0.0,
    )
