"""A small deterministic stand-in for ``OrchardSim``: real camera geometry, analytic visibility.

Fruit ``k`` sits at ``(0.2 k, 0.5, 1.0)`` m; the start pose looks at it from world ``-y``, so the
approach frame is x = world x, y = -world z, z = world y. Each fruit is fully visible from one
*clear point*: 300 mm in front of it, moved by a seeded offset in the approach frame; its visible
fraction falls linearly to 0 at ``falloff_mm`` from that point (occlusion = 1 - visible fraction,
no truncation). Frames carry the fields of contract A's ``SimFrame``: a disc at the image
centre with the visible share of its rows kept.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from fruitnet.active.sim.camera import CameraPose
from fruitnet.structures.camera import Intrinsics

FALLOFF_MM = 120.0


@dataclass
class FakeFrame:
    """The ``SimFrame`` fields the active-perception code reads."""

    rgb: np.ndarray
    fruit_ids: np.ndarray
    visible_masks: np.ndarray
    amodal_masks: np.ndarray | None
    occlusion: np.ndarray
    truncation: np.ndarray
    visible_fraction: np.ndarray
    boxes: np.ndarray
    amodal_boxes: np.ndarray
    diameters_mm: np.ndarray
    pose: CameraPose

    def index_of(self, fruit: int) -> int | None:
        hits = np.flatnonzero(self.fruit_ids == int(fruit))
        return int(hits[0]) if len(hits) else None


@dataclass(frozen=True)
class FakeFruit:
    index: int
    center_world: np.ndarray
    diameter_mm: float


def masks_to_boxes(masks: np.ndarray) -> np.ndarray:
    """xyxy (exclusive ends) of ``[K, H, W]`` masks; NaN rows when empty."""
    out = np.full((len(masks), 4), np.nan)
    for k, m in enumerate(masks):
        ys, xs = np.nonzero(m)
        if len(xs):
            out[k] = (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
    return out


class FakeSim:
    """``OrchardSim``'s interface (contract A) over an analytic scene; counts its renders.

    Args:
        image_size: Default render size.
        n_fruits: Fruits per scene.
        forbidden: Optional ``pose -> bool``: poses the "robot" cannot reach.
    """

    def __init__(self, image_size: int = 64, n_fruits: int = 4, forbidden=None) -> None:
        self.image_size = image_size
        self.n_fruits = n_fruits
        self.forbidden = forbidden
        self.renders = 0
        self.resets = 0
        self.seed = None

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def reset(self, seed: int) -> None:
        rng = np.random.default_rng(seed)
        self.seed = seed
        self.resets += 1
        self.centers = np.array([[0.2 * k, 0.5, 1.0] for k in range(self.n_fruits)])
        xy = rng.choice([-60.0, -30.0, 30.0, 60.0], size=(self.n_fruits, 2))
        z = rng.choice([-30.0, 0.0, 30.0], size=(self.n_fruits, 1))
        self.clear_offsets = np.concatenate([xy, z], 1)

    @property
    def fruits(self) -> list[FakeFruit]:
        return [FakeFruit(k, self.centers[k], 70.0) for k in range(self.n_fruits)]

    def intrinsics(self, size=None) -> Intrinsics:
        s = size or self.image_size
        return Intrinsics(fx=s, fy=s, cx=(s - 1) / 2, cy=(s - 1) / 2, width=s, height=s)

    def start_pose(self, target: int, rng: np.random.Generator) -> CameraPose:
        c = self.centers[target]
        d = rng.uniform(0.25, 0.35)
        return CameraPose(position=c + [0.0, -d, 0.0], look_at=c.copy())

    def offset_pose(self, base: CameraPose, offset_mm) -> CameraPose:
        off = np.asarray(offset_mm, np.float64)
        return CameraPose(base.position + base.rotation.T @ (off / 1000.0), base.look_at.copy())

    def reachable(self, pose: CameraPose) -> bool:
        return self.forbidden is None or not self.forbidden(pose)

    def clear_point(self, k: int) -> np.ndarray:
        """World position of fruit ``k``'s fully visible viewpoint."""
        c = self.centers[k]
        ref = CameraPose(position=c + [0.0, -0.3, 0.0], look_at=c.copy())
        return ref.camera_mm_to_world(self.clear_offsets[k] + [0.0, 0.0, 0.0])

    def visible_fraction(self, pose: CameraPose, k: int) -> float:
        dist = np.linalg.norm(pose.position - self.clear_point(k)) * 1000.0
        return float(np.clip(1.0 - dist / FALLOFF_MM, 0.0, 1.0))

    def render(self, pose, *, size=None, targets=None, amodal=True) -> FakeFrame:
        self.renders += 1
        s = size or self.image_size
        ids = np.array(list(range(self.n_fruits)) if targets is None else list(targets), np.int64)
        yy, xx = np.mgrid[:s, :s]
        disc = (xx - (s - 1) / 2) ** 2 + (yy - (s - 1) / 2) ** 2 <= (s / 6) ** 2
        rows = np.flatnonzero(disc.any(1))
        vfs = np.array([self.visible_fraction(pose, int(k)) for k in ids])
        visible = np.zeros((len(ids), s, s), bool)
        for i, vf in enumerate(vfs):
            keep = rows[: int(round(vf * len(rows)))]
            visible[i, keep] = disc[keep]
        full = np.repeat(disc[None], len(ids), 0)
        n_vis, n_full = visible.sum((1, 2)), full.sum((1, 2))
        rgb = np.zeros((s, s, 3), np.uint8)
        rgb[visible.any(0)] = (200, 30, 30)
        return FakeFrame(
            rgb=rgb, fruit_ids=ids, visible_masks=visible, amodal_masks=full if amodal else None,
            occlusion=1.0 - n_vis / n_full, truncation=np.zeros(len(ids)),
            visible_fraction=n_vis / n_full, boxes=masks_to_boxes(visible),
            amodal_boxes=masks_to_boxes(full), diameters_mm=np.full(len(ids), 70.0), pose=pose,
        )  # fmt: skip


@pytest.fixture
def fake_sim() -> FakeSim:
    """A fresh :class:`FakeSim` (64 px frames, 4 fruits)."""
    return FakeSim()


@pytest.fixture
def fake_sim_class() -> type[FakeSim]:
    """The :class:`FakeSim` class, for tests that need their own settings."""
    return FakeSim
