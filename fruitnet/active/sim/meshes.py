"""Triangle meshes of the scene's bodies as numpy arrays (world or unit frame, no pybullet).

Fruits are UV spheres, leaves pointed ellipses with a midrib fold, branches capped tubes; all
carry normals and UVs (leaves and bark index cells of one texture atlas). Triangles wind
counter-clockwise seen from the side a face shows (TinyRenderer culls back faces), so leaves
carry both faces.
"""

from __future__ import annotations

import numpy as np

from fruitnet.active.sim.scene import SceneDescription

__all__ = [
    "SPHERE",
    "SPHERE_SCALE",
    "branch_mesh",
    "cell_origin",
    "leaf_mesh",
    "quat_matrix",
    "uv_sphere",
]


def uv_sphere(n_lon: int = 24, n_lat: int = 12) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit UV sphere: vertices ``(V, 3)`` (also the normals), UVs ``(V, 2)``, triangles ``(T, 3)``.

    Triangles wind counter-clockwise seen from outside (TinyRenderer culls back faces).
    """
    theta = np.linspace(0.0, np.pi, n_lat + 1)
    phi = np.linspace(0.0, 2.0 * np.pi, n_lon + 1)
    t, f = np.meshgrid(theta, phi, indexing="ij")
    verts = np.stack([np.sin(t) * np.cos(f), np.sin(t) * np.sin(f), np.cos(t)], -1).reshape(-1, 3)
    uvs = np.stack([f / (2.0 * np.pi), t / np.pi], -1).reshape(-1, 2)
    i, j = np.meshgrid(np.arange(n_lat), np.arange(n_lon), indexing="ij")
    a = (i * (n_lon + 1) + j).reshape(-1)
    b, c = a + 1, a + n_lon + 1
    tris = np.concatenate([np.stack([a, c, b], 1), np.stack([b, c, c + 1], 1)])
    keep = np.ptp(verts[tris], axis=1).max(axis=1) > 1e-9  # drop the degenerate pole triangles
    return verts, uvs, tris[keep]


SPHERE = uv_sphere()
# vertices slightly outside the sphere so that the facets straddle it (mean radius ≈ r): the
# silhouette then covers the exact projection to within a few hundredths of a percent instead of
# falling ~1 % short, and the surface deviates from the sphere by under 0.2 mm for r = 45 mm
SPHERE_SCALE = 2.0 / (1.0 + np.cos(np.pi / 24))


def quat_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion ``(x, y, z, w)``."""
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])  # fmt: skip


def cell_origin(cells: np.ndarray, n: int) -> np.ndarray:
    """UV origin (in cell units) of atlas cells numbered row by row from the image's top left;
    TinyRenderer reads texture rows bottom-up, so row ``i`` sits at ``v = n − 1 − i``."""
    return np.stack([cells % n, n - 1 - cells // n], 1).astype(np.float64)


def leaf_mesh(centers, axes, sizes, cells, n_cells: int, n: int = 8):
    """Pointed-ellipse leaves with a slight midrib fold, both faces, UVs into the atlas cells.

    Returns per-leaf blocks: vertices, normals ``(L, 2m, 3)``, UVs ``(L, 2m, 2)`` and triangles
    ``(L, 2n, 3)`` indexing the leaf's own ``2m`` vertices (front face, then back face).
    """
    s = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    along = 0.5 * np.cos(s)  # outline in (length, width) leaf coordinates, pointed at both ends
    across = 0.5 * np.sin(s) * np.abs(np.sin(s)) ** 0.3
    bend = 0.08 * np.abs(across)  # the blade rises away from the midrib
    local = np.concatenate([[[0.0, 0.0, 0.0]], np.stack([along, across, bend], 1)])
    normal = np.cross(axes[:, 0], axes[:, 1])
    frame = np.stack(
        [axes[:, 0] * sizes[:, :1], axes[:, 1] * sizes[:, 1:], normal * sizes[:, :1]], 1
    )
    verts = centers[:, None] + np.einsum("vk,lkd->lvd", local, frame)
    m = len(local)
    uvs = (cell_origin(cells, n_cells)[:, None, :] + 0.5 + local[None, :, :2] * 0.96) / n_cells
    rim = np.arange(1, n + 1)
    fan = np.stack([np.zeros(n, int), rim, np.roll(rim, -1)], 1)
    tris = np.concatenate([fan, fan[:, ::-1] + m])
    normals = np.repeat(normal[:, None], m, axis=1)
    return (
        np.concatenate([verts, verts], axis=1),
        np.concatenate([normals, -normals], axis=1),
        np.concatenate([uvs, uvs], axis=1),
        np.broadcast_to(tris, (len(centers), *tris.shape)),
    )


def branch_mesh(scene: SceneDescription, piece_m: float = 0.5, sides: int = 10, rings: int = 6):
    """Branches as capped tubes cut into pieces of at most ``piece_m`` (each piece is placed in
    a tile like a leaf), UV-mapped onto the atlas' bark cell.

    Returns per-piece blocks like :func:`leaf_mesh` and the pieces' centres ``(P, 3)``.
    """
    starts, ends, radii = [], [], []
    for a, b, r in zip(scene.branch_from, scene.branch_to, scene.branch_radius):
        t = np.linspace(0.0, 1.0, max(1, int(np.ceil(np.linalg.norm(b - a) / piece_m))) + 1)
        starts += [a + t0 * (b - a) for t0 in t[:-1]]
        ends += [a + t1 * (b - a) for t1 in t[1:]]
        radii += [float(r)] * (len(t) - 1)
    a, b, r = np.array(starts).reshape(-1, 3), np.array(ends).reshape(-1, 3), np.array(radii)
    n = len(r)
    axis = b - a
    z = axis / np.linalg.norm(axis, axis=1, keepdims=True)
    ref = np.where(np.abs(z[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    x = np.cross(z, ref)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(z, x)
    ang = np.linspace(0.0, 2.0 * np.pi, sides, endpoint=False)
    ring = np.cos(ang)[None, :, None] * x[:, None] + np.sin(ang)[None, :, None] * y[:, None]
    t = np.linspace(0.0, 1.0, rings)
    tube = a[:, None, None] + t[None, :, None, None] * axis[:, None, None]
    tube = tube + r[:, None, None, None] * ring[:, None]
    rim = r[:, None, None] * ring
    verts = np.concatenate(
        [tube.reshape(n, -1, 3), a[:, None], a[:, None] + rim, b[:, None], b[:, None] + rim], 1
    )
    tube_normals = np.broadcast_to(ring[:, None], (n, rings, sides, 3)).reshape(n, -1, 3)
    cap_normals = [np.repeat(s * z[:, None], sides + 1, axis=1) for s in (-1.0, 1.0)]
    normals = np.concatenate([tube_normals, *cap_normals], 1)
    # triangles shared by every piece: the tube's quads, then a fan per cap (outward winding)
    i, j = np.meshgrid(np.arange(rings - 1), np.arange(sides), indexing="ij")
    a0, a1 = (i * sides + j).reshape(-1), (i * sides + (j + 1) % sides).reshape(-1)
    quads = [np.stack([a0, a1, a1 + sides], 1), np.stack([a0, a1 + sides, a0 + sides], 1)]
    caps = []
    for centre, flip in ((rings * sides, True), (rings * sides + sides + 1, False)):
        k = centre + 1 + np.arange(sides)
        fan = np.stack([np.full(sides, centre), k, np.roll(k, -1)], 1)
        caps.append(fan[:, ::-1] if flip else fan)
    tris = np.concatenate([*quads, *caps])
    # UVs: along the piece and around it, inside the bark cell (the atlas' last one)
    cells = scene.atlas_cells
    cell = cell_origin(np.array([cells * cells - 1]), cells)[0]
    tube_uv = np.stack(np.meshgrid(t, ang / (2 * np.pi), indexing="ij"), -1).reshape(-1, 2)
    cap_uv = np.full((2 * (sides + 1), 2), 0.5)
    uv = (cell + 0.02 + 0.96 * np.concatenate([tube_uv, cap_uv])) / cells
    uvs = np.broadcast_to(uv, (n, *uv.shape))
    return verts, normals, uvs, np.broadcast_to(tris, (n, *tris.shape)), (a + b) / 2.0
