"""The orchard simulator: a procedural fruit tree, an eye-in-hand RGB-D camera, exact ground truth.

Each :class:`OrchardSim` owns its pybullet ``DIRECT`` client (never the global default one), so
several simulators coexist in one process and each worker process builds its own. Frames come
from ``getCameraImage`` with the CPU ``ER_TINY_RENDERER``; visible masks are read from the
segmentation buffer, amodal masks are the exact perspective projection of each fruit's sphere
(:func:`fruitnet.active.sim.camera.sphere_mask`), and a visible mask is always a subset of its
amodal mask. (A second render without occluders would cost a whole extra frame and still merge
fruits that hide one another; the analytic mask is exact and costs about a millisecond.)

Speed: TinyRenderer's cost is a fixed part per frame, about 0.3 µs per triangle it is given
and ~0.2 µs per shaded pixel; so before each render the bodies whose bounding sphere lies
outside the view are hidden (exact: same frames), bodies are created front to back for early
depth rejection, and pixels that hit nothing get the scene's backdrop in numpy, not from a
background mesh.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
from numpy.typing import ArrayLike

from fruitnet.active.sim.build import SceneBodies, build_scene, require_pybullet
from fruitnet.active.sim.camera import (
    CameraPose,
    linearize_depth,
    projection_matrix,
    sphere_area,
    sphere_boxes,
    view_matrix,
)
from fruitnet.active.sim.config import SimConfig, check_size
from fruitnet.active.sim.frame import FruitTruth, SimFrame
from fruitnet.active.sim.scene import SceneDescription, make_scene
from fruitnet.active.sim.textures import render_backdrop
from fruitnet.active.sim.truth import assemble_frame, project_fruit
from fruitnet.structures.camera import Intrinsics

__all__ = ["OrchardSim"]


class OrchardSim:
    """A procedural orchard scene rendered by pybullet with exact per-fruit ground truth.

    Example:
        >>> with OrchardSim(SimConfig(image_size=160)) as sim:  # doctest: +SKIP
        ...     sim.reset(seed=3)
        ...     pose = sim.start_pose(0, np.random.default_rng(0))
        ...     frame = sim.render(pose)
        ...     frame.occlusion[frame.index_of(0)]
    """

    def __init__(self, config: SimConfig | None = None) -> None:
        self.config = config if config is not None else SimConfig()
        self._p = require_pybullet()
        self._client = self._p.connect(self._p.DIRECT)
        self._robot = None
        self._scene: SceneDescription | None = None
        self._bodies: SceneBodies | None = None
        self._lut = np.full(1, -1, np.int32)
        self.seed: int | None = None
        if self.config.robot:
            from fruitnet.active.sim.robot import PandaArm

            self._robot = PandaArm(
                camera_in_hand_m=self.config.camera_in_hand_m,
                position_tol_mm=self.config.position_tol_mm,
                axis_tol_deg=self.config.axis_tol_deg,
            )
            self._robot.place_base(self.config.robot_base_m or (0.0, -0.75, 1.0), (0.0, 1.0, 0.0))

    # ----------------------------------------------------------------- lifecycle
    def close(self) -> None:
        """Disconnect the pybullet client(s); the simulator is unusable afterwards."""
        if self._client is not None:
            self._p.disconnect(physicsClientId=self._client)
            self._client = None
        if self._robot is not None:
            self._robot.close()
            self._robot = None

    def __enter__(self) -> OrchardSim:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown may have torn pybullet down
            pass

    def __getstate__(self) -> dict:
        # a pybullet client cannot cross processes: a copy rebuilds the same scene from the seed
        return {"config": self.config, "seed": self.seed}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["config"])
        if state["seed"] is not None:
            self.reset(state["seed"])

    # ----------------------------------------------------------------- scene
    def reset(self, seed: int) -> None:
        """Build the procedural scene of ``seed`` (same seed → the same scene, bit for bit)."""
        if self._client is None:
            raise RuntimeError("OrchardSim: reset() after close()")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"OrchardSim.reset: seed must be a non-negative integer, got {seed!r}")
        self.load(make_scene(self.config.scene, int(seed)))
        self.seed = int(seed)

    def load(self, scene: SceneDescription) -> None:
        """Build a given scene description (e.g. a hand-made one); ``seed`` becomes ``None``."""
        if self._client is None:
            raise RuntimeError("OrchardSim: load() after close()")
        self._p.resetSimulation(physicsClientId=self._client)
        self._scene = scene
        self._bodies = build_scene(self._client, scene)
        self._lut = self._bodies.fruit_lookup()
        self._shown = np.ones(len(self._bodies.parts), bool)
        self.seed = None

    @property
    def scene(self) -> SceneDescription:
        """The current scene description (``RuntimeError`` before :meth:`reset`)."""
        if self._scene is None:
            raise RuntimeError("OrchardSim: call reset(seed) first")
        return self._scene

    @property
    def num_fruits(self) -> int:
        """Number of fruits of the current scene."""
        return len(self.scene.fruit_radii)

    @property
    def fruits(self) -> list[FruitTruth]:
        """Ground truth of every fruit of the current scene, in index order."""
        s = self.scene
        return [
            FruitTruth(
                index=k,
                center_world=s.fruit_centers[k].copy(),
                diameter_mm=float(s.fruit_radii[k] * 2000.0),
                colour=s.fruit_colours[k],
                cluster=int(s.fruit_clusters[k]),
            )
            for k in range(len(s.fruit_radii))
        ]

    def _check_fruit(self, fruit, name: str = "fruit") -> int:
        n = self.num_fruits
        if isinstance(fruit, bool) or not isinstance(fruit, (int, np.integer)):
            raise TypeError(f"OrchardSim: {name} must be an integer fruit index, got {fruit!r}")
        if not 0 <= fruit < n:
            raise IndexError(
                f"OrchardSim: {name} index {fruit} out of range 0..{n - 1} ({n} fruits)"
            )
        return int(fruit)

    # ----------------------------------------------------------------- camera
    def intrinsics(self, size: int | None = None) -> Intrinsics:
        """Pinhole intrinsics of a ``size``² render (default ``SimConfig.image_size``)."""
        size = self.config.image_size if size is None else size
        check_size(size, "OrchardSim: render size")
        f = size / 2.0 / np.tan(np.radians(self.config.fov_deg) / 2.0)
        c = (size - 1) / 2.0
        return Intrinsics(fx=f, fy=f, cx=c, cy=c, width=int(size), height=int(size))

    def start_pose(self, target: int, rng: np.random.Generator) -> CameraPose:
        """A start viewpoint in front of the tree looking at ``target``'s centre.

        The camera sits on the robot's side of the canopy (world ``−y``) at a distance drawn
        from ``SimConfig.distance_mm``, with yaw / pitch jitter of ``SimConfig.jitter_deg``.
        With a robot and no fixed ``robot_base_m``, the pose carries where the Panda's base is
        parked for this approach (``pose.robot_base``: behind the camera, so that the start
        pose is the arm's rest pose, or at ``robot_base_offset_m``).
        """
        target = self._check_fruit(target, "target")
        centre = self.scene.fruit_centers[target]
        yaw, pitch = np.radians(rng.normal(0.0, self.config.jitter_deg, 2))
        back = np.array([np.sin(yaw) * np.cos(pitch), -np.cos(yaw) * np.cos(pitch), np.sin(pitch)])
        distance = rng.uniform(*self.config.distance_mm) / 1000.0
        pose = CameraPose(position=centre + back * distance, look_at=centre.copy())
        if self._robot is not None and self.config.robot_base_m is None:
            forward = -back * [1.0, 1.0, 0.0]
            forward /= np.linalg.norm(forward)
            right = np.cross(forward, [0.0, 0.0, 1.0])
            if self.config.robot_base_offset_m is None:  # the start pose is the arm's rest pose
                rest, _ = self._robot.rest_camera()
                off = (rest[1], rest[0], -rest[2])
            else:
                off = self.config.robot_base_offset_m
            base = pose.position + off[0] * right - off[1] * forward + [0.0, 0.0, off[2]]
            pose.robot_base = np.array([*base, np.arctan2(forward[1], forward[0])])
        return pose

    def offset_pose(self, base: CameraPose, offset_mm: ArrayLike) -> CameraPose:
        """``base`` moved by ``offset_mm`` (in ``base``'s camera frame), re-aimed at its look_at."""
        off = np.asarray(offset_mm, np.float64).reshape(-1)
        if off.shape != (3,) or not np.isfinite(off).all():
            raise ValueError(
                f"OrchardSim.offset_pose: offset_mm must be 3 finite numbers, got {offset_mm!r}"
            )
        position = base.position + base.rotation.T @ (off / 1000.0)
        robot_base = None if base.robot_base is None else base.robot_base.copy()
        return CameraPose(position, base.look_at.copy(), base.up.copy(), robot_base)

    def reachable(self, pose: CameraPose) -> bool:
        """Whether the camera can be put at ``pose`` (always True without a robot).

        With ``SimConfig(robot=True)``: whether the Panda's IK puts its hand camera there within
        ``position_tol_mm`` / ``axis_tol_deg``, the base at ``robot_base_m`` or else at
        ``pose.robot_base`` (set by :meth:`start_pose`, kept by :meth:`offset_pose`; a pose
        without one uses the last base). Deterministic: every query starts from the arm's rest
        configuration.
        """
        if self._robot is None:
            return True
        if pose.robot_base is not None and self.config.robot_base_m is None:
            x, y, z, yaw = pose.robot_base
            self._robot.place_base((x, y, z), (np.cos(yaw), np.sin(yaw), 0.0))
        return self._robot.reachable(pose)

    # ----------------------------------------------------------------- rendering
    def _cull(self, pose: CameraPose, intr: Intrinsics) -> None:
        """Hide the bodies whose bounding sphere lies entirely outside the view frustum.

        TinyRenderer transforms every triangle of every shown body; a hidden one (alpha 0) costs
        nothing, and a body outside the frustum cannot change any pixel.
        """
        spheres = self._bodies.part_spheres
        if not len(spheres):
            return
        c = pose.world_to_camera_mm(spheres[:, :3]) / 1000.0
        r = spheres[:, 3] + 0.005
        w, h = intr.width, intr.height
        show = (c[:, 2] > self.config.near_m - r) & (c[:, 2] < self.config.far_m + r)
        # side planes through the optical centre and the outer pixel edges
        for axis, lo, hi, f, cc in (
            (0, -0.5, w - 0.5, intr.fx, intr.cx),
            (1, -0.5, h - 0.5, intr.fy, intr.cy),
        ):
            for edge, sign in ((lo, 1.0), (hi, -1.0)):
                a = (edge - cc) / f  # the plane holds x = a·z; inside: sign·(x − a z) >= 0
                dist = sign * (c[:, axis] - a * c[:, 2]) / np.sqrt(1.0 + a * a)
                show &= dist > -r
        changed = np.nonzero(show != self._shown)[0]
        for i in changed:
            body, link, rgba = self._bodies.parts[i]
            colour = rgba if show[i] else [*rgba[:3], 0.0]
            self._p.changeVisualShape(body, link, rgbaColor=colour, physicsClientId=self._client)
        self._shown = show

    def render(
        self,
        pose: CameraPose,
        *,
        size: int | None = None,
        targets: Sequence[int] | None = None,
        amodal: bool = True,
    ) -> SimFrame:
        """Render ``pose`` and the ground truth of the fruits in view (or of ``targets``).

        Args:
            pose: Camera pose.
            size: Square image side (default ``SimConfig.image_size``).
            targets: Fruit indices to report, in this order, in view or not; default every fruit
                whose projection touches the image.
            amodal: Also return the full-image amodal masks (occlusion, truncation and amodal
                boxes are computed either way).
        """
        scene = self.scene
        intr = self.intrinsics(size)
        w = h = intr.width
        cfg = self.config
        if cfg.cull and not cfg.shadows:  # an off-screen body only matters through its shadow
            self._cull(pose, intr)
        _, _, rgba, dbuf, seg = self._p.getCameraImage(
            w, h, view_matrix(pose), projection_matrix(intr, cfg.near_m, cfg.far_m),
            renderer=self._p.ER_TINY_RENDERER, shadow=int(cfg.shadows),
            physicsClientId=self._client, **scene.light,
        )  # fmt: skip
        rgba = np.asarray(rgba, np.uint8).reshape(h, w, 4)
        seg = np.asarray(seg, np.int32).reshape(h, w)
        rgb = cv2.cvtColor(rgba, cv2.COLOR_RGBA2RGB)
        empty = (seg < 0).view(np.uint8)
        if empty.any():  # rays that hit nothing see the backdrop (depth 0: beyond the far plane)
            cv2.copyTo(render_backdrop(scene.backdrop, pose, intr), empty, rgb)
        depth = linearize_depth(np.asarray(dbuf, np.float32).reshape(h, w), cfg.near_m, cfg.far_m)
        fruit_map = self._lut[seg + 1]  # seg >= -1 and every body id is in the table

        centers = pose.world_to_camera_mm(scene.fruit_centers)
        radii = scene.fruit_radii * 1000.0
        if targets is None:
            candidates = range(len(radii))
        else:
            candidates = [self._check_fruit(t, "target") for t in targets]
        candidates = np.asarray(candidates, np.int64)
        boxes = sphere_boxes(centers[candidates], radii[candidates], intr)
        areas = sphere_area(centers[candidates], radii[candidates], intr)
        rows = []  # (fruit, evaluated box, its mask, full projection in pixels)
        for k, box, area in zip(candidates.tolist(), boxes, areas):
            row = project_fruit(centers[k], radii[k], box, float(area), intr)
            if targets is not None or row[2] > 0:
                rows.append((k, row[0], row[1], row[3]))
        return assemble_frame(rgb, depth, fruit_map, rows, centers, radii, intr, pose, amodal)
