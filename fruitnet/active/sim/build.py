"""pybullet bodies from a :class:`~fruitnet.active.sim.scene.SceneDescription`.

Every body is a static visual-only multibody (no collision shapes, no dynamics). Fruits are
textured UV spheres whose facets straddle the true sphere, so the rendered silhouette matches the
exact projection used for the amodal masks to a small fraction of a pixel; a partially ripe
fruit's blush is in its skin texture, so every fruit is one body with one segmentation id.
Leaves (double-sided: TinyRenderer culls back faces) and branch pieces are merged per square
tile of the canopy into one mesh body textured by a leaf-and-bark atlas, which keeps a scene of
several hundred leaves of many colours cheap to build, and to render after culling.
"""

from __future__ import annotations

import atexit
import hashlib
import importlib
import os
import shutil
import tempfile
from dataclasses import dataclass, field

import cv2
import numpy as np

from fruitnet.active.sim.meshes import SPHERE, SPHERE_SCALE, branch_mesh, leaf_mesh, quat_matrix
from fruitnet.active.sim.scene import SceneDescription

__all__ = ["SceneBodies", "build_scene", "require_pybullet"]


def require_pybullet():
    """The ``pybullet`` module, or an ``ImportError`` saying how to install it."""
    try:
        return importlib.import_module("pybullet")
    except ImportError as err:
        raise ImportError(
            'fruitnet.active.sim needs pybullet: pip install "fruitnet[sim]"'
        ) from err


@dataclass
class SceneBodies:
    """Body ids of a built scene in one pybullet client.

    Attributes:
        fruit_bodies: ``(N,)`` body unique id of each fruit, in fruit order.
        other_bodies: Every other body (leaf tiles, branch pieces).
        parts: One ``(body, link, rgba)`` per visual part, for showing / hiding it.
        part_spheres: ``(P, 4)`` world bounding sphere (centre, radius) of each part's body.
    """

    fruit_bodies: np.ndarray
    other_bodies: list[int]
    parts: list[tuple[int, int, list[float]]] = field(default_factory=list)
    part_spheres: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))

    def fruit_lookup(self) -> np.ndarray:
        """``lut`` with ``lut[seg + 1]`` = fruit index of a segmentation value (−1: not a fruit)."""
        size = int(max([*self.fruit_bodies.tolist(), *self.other_bodies, 0])) + 2
        lut = np.full(size, -1, np.int32)
        lut[self.fruit_bodies + 1] = np.arange(len(self.fruit_bodies), dtype=np.int32)
        return lut


class _Parts:
    """Collects bodies with their bounding spheres and visual parts while a scene is built."""

    def __init__(self) -> None:
        self.parts: list[tuple[int, int, list[float]]] = []
        self.spheres: list[tuple[float, float, float, float]] = []

    def add(self, body: int, verts: np.ndarray, links: list[tuple[int, list[float]]]) -> int:
        centre = (verts.min(axis=0) + verts.max(axis=0)) / 2.0
        radius = float(np.linalg.norm(verts - centre, axis=1).max())
        for link, rgba in links:
            self.parts.append((body, link, [float(v) for v in rgba]))
            self.spheres.append((*centre, radius))
        return body


def _mesh_shape(p, client: int, verts, tris, normals, uvs, rgba) -> int:
    return p.createVisualShape(
        p.GEOM_MESH,
        vertices=np.asarray(verts, np.float64).tolist(),
        indices=np.asarray(tris).reshape(-1).astype(int).tolist(),
        normals=np.asarray(normals, np.float64).tolist(),
        uvs=np.asarray(uvs, np.float64).tolist(),
        rgbaColor=[float(v) for v in rgba],
        specularColor=[0.4, 0.4, 0.4],
        physicsClientId=client,
    )


def _fruit(p, client: int, scene: SceneDescription, k: int, skins: list[int], parts: _Parts) -> int:
    unit, uvs, tris = SPHERE
    # turn the skin (the texture's pole onto the blush direction): the sphere stays exact
    unit = unit @ quat_matrix(scene.fruit_spin[k]).T
    r, centre = float(scene.fruit_radii[k]) * SPHERE_SCALE, scene.fruit_centers[k].tolist()
    shape = _mesh_shape(p, client, unit * r, tris, unit, uvs, scene.fruit_rgba[k])
    body = p.createMultiBody(0, -1, shape, centre, physicsClientId=client)
    texture = skins[int(scene.fruit_skin_index[k])]
    p.changeVisualShape(body, -1, textureUniqueId=texture, physicsClientId=client)
    return parts.add(body, unit * r + centre, [(-1, scene.fruit_rgba[k])])


_TEXTURE_DIR: list[str] = []


def _texture(p, client: int, rgb: np.ndarray) -> int:
    """Load an RGB array as a texture; the PNG is written once per process and content."""
    if not _TEXTURE_DIR:
        _TEXTURE_DIR.append(tempfile.mkdtemp(prefix="fruitnet_sim_"))
        atexit.register(shutil.rmtree, _TEXTURE_DIR[0], True)
    rgb = np.ascontiguousarray(rgb, np.uint8)
    digest = hashlib.sha1(rgb.tobytes() + str(rgb.shape).encode()).hexdigest()[:20]
    path = os.path.join(_TEXTURE_DIR[0], digest + ".png")
    if not os.path.exists(path):
        tmp = f"{path}.{os.getpid()}.png"
        cv2.imwrite(tmp, rgb[..., ::-1])
        os.replace(tmp, path)  # atomic: parallel simulators may write the same texture
    return p.loadTexture(path, physicsClientId=client)


def _tiles(centers: np.ndarray, tile_m: float) -> list[np.ndarray]:
    """Indices of ``centers`` grouped by ``tile_m`` squares of the canopy plane (x, z), each
    group front to back, the groups in front-to-back order of their mean depth."""
    if not len(centers):
        return []
    far = centers[:, 1:2] > 0.25  # far foliage: fewer, larger tiles
    keys = np.floor(centers[:, [0, 2]] / np.where(far, 3.0 * tile_m, tile_m)).astype(np.int64)
    keys = np.concatenate([keys, far.astype(np.int64)], axis=1)
    _, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    groups = [np.nonzero(inverse == g)[0] for g in range(inverse.max() + 1)]
    groups = [g[np.argsort(centers[g, 1], kind="stable")] for g in groups]
    return sorted(groups, key=lambda g: float(centers[g, 1].mean()))


def _tile_bodies(p, client: int, blocks, centers, tile_m: float, texture: int, parts: _Parts):
    """One textured mesh body per tile of items (leaves, branch pieces).

    Args:
        blocks: Per-item ``(verts, normals, uvs, tris)`` arrays, items of one kind sharing a
            vertex count (a list of such tuples, one per kind).
        centers: Per kind, the items' centres (tile assignment).
    """
    owner = np.concatenate([np.full(len(c), k) for k, c in enumerate(centers)])
    index = np.concatenate([np.arange(len(c)) for c in centers])
    bodies = []
    white = (1.0, 1.0, 1.0, 1.0)
    for tile in _tiles(np.concatenate(centers), tile_m):
        verts, normals, uvs, tris, offset = [], [], [], [], 0
        for k, (bv, bn, bu, bt) in enumerate(blocks):
            sel = index[tile[owner[tile] == k]]
            if not len(sel):
                continue
            per = bv.shape[1]
            verts.append(bv[sel].reshape(-1, 3))
            normals.append(bn[sel].reshape(-1, 3))
            uvs.append(bu[sel].reshape(-1, 2))
            tris.append(
                (bt[sel] + offset + (np.arange(len(sel)) * per)[:, None, None]).reshape(-1, 3)
            )
            offset += len(sel) * per
        v = np.concatenate(verts)
        shape = _mesh_shape(
            p, client, v, np.concatenate(tris), np.concatenate(normals), np.concatenate(uvs), white
        )
        body = p.createMultiBody(0, -1, shape, [0, 0, 0], physicsClientId=client)
        p.changeVisualShape(body, -1, textureUniqueId=texture, physicsClientId=client)
        bodies.append(parts.add(body, v, [(-1, white)]))
    return bodies


def build_scene(
    client: int, scene: SceneDescription, *, occluders: bool = True, tile_m: float = 0.18
) -> SceneBodies:
    """Create the bodies of ``scene`` in pybullet client ``client`` (after ``resetSimulation``).

    Bodies are created roughly front to back as the camera sees the canopy (leaves in front of
    the fruits, the fruits, branches, the leaves behind), because TinyRenderer draws them in
    creation order and a depth-rejected fragment costs about half a shaded one. Leaves are
    grouped in tiles and branches cut in pieces, each with a bounding sphere, so that a render
    can skip the bodies outside its view (TinyRenderer transforms every triangle it is given).

    Args:
        client: pybullet physics client id.
        scene: The description to build.
        occluders: When False only the fruits are built (an amodal reference scene).
        tile_m: Side of the canopy squares whose leaves and branch pieces share one body (the
            culling unit).
    """
    p = require_pybullet()
    skins = [_texture(p, client, skin) for skin in scene.fruit_skins]
    atlas = _texture(p, client, scene.leaf_atlas)
    parts = _Parts()
    others: list[int] = []
    sc = scene
    leaf_y = sc.leaf_centers[:, 1]
    split = float(sc.fruit_centers[:, 1].min()) - 0.01 if len(sc.fruit_centers) else 0.0
    front, back = np.nonzero(leaf_y < split)[0], np.nonzero(leaf_y >= split)[0]
    leaves = leaf_mesh(sc.leaf_centers, sc.leaf_axes, sc.leaf_sizes, sc.leaf_cell, sc.atlas_cells)

    def subset(block, sel):
        return tuple(x[sel] for x in block)

    if occluders and len(front):
        front_blocks = [subset(leaves, front)]
        others += _tile_bodies(
            p, client, front_blocks, [sc.leaf_centers[front]], tile_m, atlas, parts
        )
    fruits = np.zeros(len(sc.fruit_radii), np.int64)
    for k in np.argsort(sc.fruit_centers[:, 1], kind="stable"):
        fruits[k] = _fruit(p, client, sc, int(k), skins, parts)
    if occluders:
        blocks, centers = [subset(leaves, back)], [sc.leaf_centers[back]]
        if len(sc.branch_radius):
            *branch, branch_centers = branch_mesh(sc)
            blocks.append(tuple(branch))
            centers.append(branch_centers)
        others += _tile_bodies(p, client, blocks, centers, tile_m, atlas, parts)
    return SceneBodies(fruits, others, parts.parts, np.array(parts.spheres).reshape(-1, 4))
