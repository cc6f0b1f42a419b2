"""Procedural fruit-tree scenes as pure numpy descriptions, reproducible from a seed.

The world is a fruiting wall, the planar canopy of a modern orchard row: the row runs along world
``x``, the canopy is centred on ``y = 0`` and the robot works from the ``y < 0`` side, looking
``+y``; ``z`` is up (metres). A scene holds

- fruits: spheres 55–90 mm across, red / yellow / green / partially ripe (a streaky red blush
  on a yellow-green fruit), each with its own colour jitter and skin orientation, many in
  clusters of 2–4 touching fruits (fruit-on-fruit occlusion);
- leaves: flat pointed ellipses of random orientation through the canopy, plus leaves hanging
  1–8 cm in front of some fruits, whose parallax against the fruit changes the visible fraction a
  lot for a camera move of a few centimetres (what makes a next-best view worth finding);
- branches (a trunk and limbs, cylinders), some crossing in front of fruits;
- background foliage: a far leaf layer and, behind it, a panorama of blurred foliage and sky;
- light: direction, colour and the ambient / diffuse / specular coefficients of the renderer.

Nothing here touches pybullet; :mod:`fruitnet.active.sim.build` turns a description into bodies.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from fruitnet.active.sim.config import FRUIT_COLOURS, SceneConfig
from fruitnet.active.sim.textures import fruit_skin, leaf_atlas, make_backdrop

__all__ = ["FRUIT_COLOURS", "SceneConfig", "SceneDescription", "make_scene", "warm_textures"]

_LEAF_GREENS = np.array(
    [
        (0.13, 0.42, 0.10),
        (0.20, 0.50, 0.12),
        (0.10, 0.32, 0.08),
        (0.28, 0.55, 0.16),
        (0.17, 0.38, 0.14),
    ]
)
_ATLAS_CELLS = 8
TEXTURE_VARIANTS = 8


@dataclass
class SceneDescription:
    """Everything a scene holds, in world metres (see the module docstring for the layout).

    Attributes:
        fruit_centers: ``(N, 3)`` fruit centres.
        fruit_radii: ``(N,)`` radii.
        fruit_rgba: ``(N, 4)`` body colour of each fruit.
        fruit_skin_index: ``(N,)`` skin of each fruit in ``fruit_skins`` (0 plain, 1 blushed).
        fruit_colours: Ripeness class of each fruit.
        fruit_clusters: ``(N,)`` cluster index of each fruit.
        leaf_centers: ``(L, 3)`` leaf centres (canopy, front and background leaves together).
        leaf_axes: ``(L, 2, 3)`` unit length and width directions of each leaf.
        leaf_sizes: ``(L, 2)`` length and width.
        leaf_cell: ``(L,)`` cell of ``leaf_atlas`` each leaf shows.
        leaf_atlas: ``(A, A, 3)`` uint8 leaf and bark atlas (:func:`textures.leaf_atlas`).
        atlas_cells: Cells per side of the atlas.
        branch_from: ``(B, 3)`` and branch_to ``(B, 3)``: cylinder ends; branch_radius ``(B,)``.
        fruit_skins: ``(2, S, 2S, 3)`` uint8 skin textures (UV sphere layout) tinted by rgba:
            a plain one and a partially ripe one whose blush is centred on the texture's pole.
        fruit_spin: ``(N, 4)`` quaternion turning each fruit's skin: the blush pole towards the
            sun side, a random twist about it (so no two fruits look alike).
        backdrop: ``(h, w, 3)`` uint8 far-foliage / sky panorama for rays that hit nothing.
        light: Keyword arguments for ``getCameraImage`` (direction, colour, coefficients).
    """

    fruit_centers: np.ndarray
    fruit_radii: np.ndarray
    fruit_rgba: np.ndarray
    fruit_skin_index: np.ndarray
    fruit_colours: list[str]
    fruit_clusters: np.ndarray
    leaf_centers: np.ndarray
    leaf_axes: np.ndarray
    leaf_sizes: np.ndarray
    leaf_cell: np.ndarray
    leaf_atlas: np.ndarray
    atlas_cells: int
    branch_from: np.ndarray
    branch_to: np.ndarray
    branch_radius: np.ndarray
    fruit_skins: np.ndarray
    fruit_spin: np.ndarray
    backdrop: np.ndarray
    light: dict


@functools.cache
def _textures(kind: str, variant: int) -> np.ndarray:
    """Texture ``variant`` of ``kind`` (read-only): generated once per process, because making
    them costs more than building the rest of a scene. A scene picks one of ``TEXTURE_VARIANTS``
    of each kind; per-leaf cells, per-fruit tints and the light vary on top of that."""
    rng = np.random.default_rng([0xF7, ("leaves", "skins", "backdrop").index(kind), variant])
    if kind == "leaves":
        out = leaf_atlas(rng, _LEAF_GREENS, cells=_ATLAS_CELLS)
    elif kind == "skins":
        ground = np.array(FRUIT_COLOURS["mixed"]) * rng.uniform(0.9, 1.1, 3)
        blush = np.array(FRUIT_COLOURS["red"]) * rng.uniform(0.85, 1.2)
        out = np.stack([fruit_skin(rng), fruit_skin(rng, base_rgb=ground, blush_rgb=blush)])
    else:
        sky = np.clip(np.array([0.62, 0.75, 0.92]) * rng.uniform(0.85, 1.1), 0, 1)
        out = make_backdrop(rng, sky, _LEAF_GREENS)
    out.setflags(write=False)
    return out


def warm_textures() -> None:
    """Generate every texture variant now (else each is made the first time a scene uses it)."""
    for kind in ("leaves", "skins", "backdrop"):
        for variant in range(TEXTURE_VARIANTS):
            _textures(kind, variant)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _place_fruits(cfg: SceneConfig, rng: np.random.Generator, centre: np.ndarray):
    """Clusters of touching spheres; fruits of different clusters never overlap."""
    centers, radii, clusters = [], [], []
    n_clusters = int(rng.integers(cfg.n_clusters[0], cfg.n_clusters[1] + 1))
    sizes = np.asarray(cfg.cluster_sizes) / sum(cfg.cluster_sizes)
    half = np.array([cfg.canopy_mm[0], 60.0, cfg.canopy_mm[1]]) / 1000.0
    for cluster in range(n_clusters):
        count = int(rng.choice(4, p=sizes)) + 1
        members: list[int] = []
        for _ in range(40):  # a seed position free of other clusters
            seed = centre + rng.uniform(-half, half) + np.array([0.0, -0.04, 0.0])
            r = rng.uniform(*cfg.diameter_mm) / 2000.0
            if all(np.linalg.norm(seed - c) > r + q + 0.02 for c, q in zip(centers, radii)):
                centers.append(seed), radii.append(r), clusters.append(cluster)
                members.append(len(centers) - 1)
                break
        while members and len(members) < count:
            placed = False
            for _ in range(30):  # tangent to a cluster member, hanging sideways or down
                anchor = members[int(rng.integers(len(members)))]
                r = rng.uniform(*cfg.diameter_mm) / 2000.0
                d = _unit(rng.normal(size=3) * [1.0, 0.6, 0.7] + [0.0, 0.0, -0.5])
                c = centers[anchor] + d * (radii[anchor] + r + 0.0005)
                if all(np.linalg.norm(c - o) > r + q for o, q in zip(centers, radii)):
                    centers.append(c), radii.append(r), clusters.append(cluster)
                    members.append(len(centers) - 1)
                    placed = True
                    break
            if not placed:
                break
    return np.array(centers), np.array(radii), np.array(clusters, np.int64)


def _fruit_colours(cfg: SceneConfig, rng: np.random.Generator, n: int):
    """Ripeness class, rgba tint, skin and skin orientation of ``n`` fruits, and the two skins."""
    names = list(cfg.colour_weights)
    probs = np.array([cfg.colour_weights[k] for k in names], np.float64)
    picked = [names[i] for i in rng.choice(len(names), size=n, p=probs / probs.sum())]
    mixed = np.array([name == "mixed" for name in picked], bool)
    # a partially ripe fruit carries its colours in its skin; its tint only varies the brightness
    base = np.array([(1.0, 1.0, 1.0) if m else FRUIT_COLOURS[k] for k, m in zip(picked, mixed)])
    base = base.reshape(n, 3)
    jitter = np.where(mixed[:, None], 0.01, 0.035)
    rgb = np.clip(base * rng.uniform(0.8, 1.15, (n, 1)) + rng.normal(0, 1, (n, 3)) * jitter, 0, 1)
    rgba = np.concatenate([rgb, np.ones((n, 1))], axis=1)
    skins = _textures("skins", int(rng.integers(TEXTURE_VARIANTS)))
    pole = _unit(rng.normal(size=(n, 3)) + [0.0, -0.8, 0.5])  # blush mostly on the sun side
    spin = np.array([_pole_quaternion(d, rng.uniform(0, 2 * np.pi)) for d in pole]).reshape(n, 4)
    return rgba, mixed.astype(np.int64), skins, spin, picked


def _pole_quaternion(direction: np.ndarray, twist: float) -> np.ndarray:
    """Quaternion ``(x, y, z, w)``: a twist about ``+z``, then ``+z`` turned onto ``direction``."""
    twist_q = np.array([0.0, 0.0, np.sin(twist / 2), np.cos(twist / 2)])
    axis = np.cross([0.0, 0.0, 1.0], direction)
    w = 1.0 + direction[2]
    turn = _unit(np.array([*axis, w])) if w > 1e-9 else np.array([1.0, 0.0, 0.0, 0.0])
    x1, y1, z1, w1 = turn
    x2, y2, z2, w2 = twist_q
    return np.array([
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
    ])  # fmt: skip


def _leaf_frames(rng: np.random.Generator, n: int, normal_bias: np.ndarray, spread: float):
    """Length / width axes of ``n`` leaves whose normals scatter around ``normal_bias``."""
    normal = _unit(normal_bias + rng.normal(0, spread, (n, 3)))
    ref = _unit(rng.normal(size=(n, 3)) + [0.0, 0.0, -1.5])  # leaves tend to hang
    length = _unit(ref - (ref * normal).sum(1, keepdims=True) * normal)
    width = np.cross(normal, length)
    return np.stack([length, width], axis=1)


def _leaf_sizes(cfg: SceneConfig, rng: np.random.Generator, n: int, scale: float = 1.0):
    length = rng.uniform(*cfg.leaf_length_mm, n) / 1000.0 * scale
    return np.stack([length, length * rng.uniform(0.45, 0.6, n)], axis=1)


def make_scene(cfg: SceneConfig, seed: int) -> SceneDescription:
    """The scene of ``seed``: same ``(cfg, seed)`` → identical arrays."""
    rng = np.random.default_rng(seed)
    centre = np.array([0.0, 0.0, cfg.canopy_height_mm / 1000.0])
    centers, radii, clusters = _place_fruits(cfg, rng, centre)
    rgba, skin_index, skins, spin, names = _fruit_colours(cfg, rng, len(centers))

    # canopy leaves, kept out of the fruits
    n_leaves = int(rng.integers(cfg.n_leaves[0], cfg.n_leaves[1] + 1))
    half = np.array([cfg.canopy_mm[0] + 150.0, 150.0, cfg.canopy_mm[1] + 150.0]) / 1000.0
    leaf_c = centre + rng.uniform(-half, half, (n_leaves, 3))
    gap = np.linalg.norm(leaf_c[:, None] - centers[None], axis=2) - radii[None] - 0.03
    leaf_c = leaf_c[(gap > 0).all(axis=1)]
    leaf_ax = _leaf_frames(rng, len(leaf_c), np.array([0.0, -0.6, 0.3]), 0.9)
    leaf_sz = _leaf_sizes(cfg, rng, len(leaf_c))

    # leaves hanging in front of fruits: mostly facing the camera, partly across the fruit
    front = np.nonzero(rng.random(len(centers)) < cfg.front_leaf_prob)[0]
    front = np.repeat(front, rng.integers(1, 3, len(front)))
    lateral = rng.normal(0, 0.55, (len(front), 2)) * radii[front, None]
    gaps = rng.uniform(*cfg.front_leaf_gap_mm, len(front)) / 1000.0
    front_c = centers[front] + np.stack([lateral[:, 0], -(radii[front] + gaps), lateral[:, 1]], 1)
    front_ax = _leaf_frames(rng, len(front), np.array([0.0, -1.0, 0.0]), 0.35)
    front_sz = _leaf_sizes(cfg, rng, len(front), scale=1.1)

    # background foliage: a dense far layer, larger leaves
    nb = cfg.n_background_leaves
    back_half = np.array([cfg.canopy_mm[0] + 700.0, 0.0, cfg.canopy_mm[1] + 500.0]) / 1000.0
    back_c = centre + rng.uniform(-back_half, back_half, (nb, 3))
    back_c[:, 1] = rng.uniform(*cfg.background_mm, nb) / 1000.0
    back_ax = _leaf_frames(rng, nb, np.array([0.0, -1.0, 0.0]), 0.6)
    back_sz = _leaf_sizes(cfg, rng, nb, scale=1.5)

    leaf_centers = np.concatenate([leaf_c, front_c, back_c])

    # trunk and limbs; some thin shoots across the front of clusters
    trunk_x = rng.uniform(-0.15, 0.15)
    n_b = int(rng.integers(cfg.n_branches[0], cfg.n_branches[1] + 1))
    starts = np.stack(
        [np.full(n_b, trunk_x), np.full(n_b, 0.06), centre[2] + rng.uniform(-0.45, 0.45, n_b)], 1
    )
    ends = starts + np.stack(
        [rng.choice([-1, 1], n_b) * rng.uniform(0.4, 0.8, n_b), rng.uniform(-0.12, 0.02, n_b),
         rng.uniform(-0.1, 0.25, n_b)], 1)  # fmt: skip
    b_from = [np.array([trunk_x, 0.06, 0.0]), *starts]
    b_to = [np.array([trunk_x, 0.06, centre[2] + 0.6]), *ends]
    b_rad = [rng.uniform(0.04, 0.06), *rng.uniform(0.008, 0.02, n_b)]
    for cluster in np.unique(clusters):
        if rng.random() < cfg.front_branch_prob:
            c = centers[clusters == cluster].mean(0)
            d = _unit(rng.normal(size=3) * [1.0, 0.0, 1.0] + [1e-6, 0.0, 0.0])
            mid = c + [rng.normal(0, 0.02), -rng.uniform(0.06, 0.11), rng.normal(0, 0.02)]
            half_len = rng.uniform(0.08, 0.16)
            b_from.append(mid - d * half_len), b_to.append(mid + d * half_len)
            b_rad.append(rng.uniform(0.004, 0.009))

    light_dir = _unit(
        np.array([rng.uniform(-1, 1), rng.uniform(-1.2, -0.2), rng.uniform(0.3, 1.2)])
    )
    light = {
        "lightDirection": light_dir.tolist(),
        "lightColor": np.clip(1.0 - rng.uniform(0, 0.25, 3) * [0.2, 0.5, 1.0], 0, 1).tolist(),
        "lightDistance": 3.0,
        "lightAmbientCoeff": float(rng.uniform(0.35, 0.7)),
        "lightDiffuseCoeff": float(rng.uniform(0.35, 0.75)),
        "lightSpecularCoeff": float(rng.uniform(0.0, 0.25)),
    }
    return SceneDescription(
        fruit_centers=centers,
        fruit_radii=radii,
        fruit_rgba=rgba,
        fruit_skin_index=skin_index,
        fruit_colours=names,
        fruit_clusters=clusters,
        leaf_centers=leaf_centers,
        leaf_axes=np.concatenate([leaf_ax, front_ax, back_ax]),
        leaf_sizes=np.concatenate([leaf_sz, front_sz, back_sz]),
        leaf_cell=rng.integers(0, _ATLAS_CELLS**2 - 1, len(leaf_centers)),  # last cell: bark
        leaf_atlas=_textures("leaves", int(rng.integers(TEXTURE_VARIANTS))),
        atlas_cells=_ATLAS_CELLS,
        branch_from=np.array(b_from),
        branch_to=np.array(b_to),
        branch_radius=np.array(b_rad),
        fruit_skins=skins,
        fruit_spin=spin,
        backdrop=_textures("backdrop", int(rng.integers(TEXTURE_VARIANTS))),
        light=light,
    )
