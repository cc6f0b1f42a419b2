"""Settings of the orchard simulator and its scenes, serialisable to a JSON-ready dict and back."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields

import numpy as np

__all__ = ["FRUIT_COLOURS", "SceneConfig", "SimConfig", "check_size"]

# base RGB of each ripeness class (the blush colour of "mixed" is the red one)
FRUIT_COLOURS = {
    "red": (0.72, 0.07, 0.06),
    "yellow": (0.90, 0.78, 0.18),
    "green": (0.45, 0.70, 0.18),
    "mixed": (0.80, 0.75, 0.25),
}


@dataclass
class SceneConfig:
    """Parameters of the procedural scenes (lengths in millimetres, ranges ``(low, high)``).

    Attributes:
        n_clusters: Range of the number of fruit clusters (a single fruit is a cluster of 1).
        cluster_sizes: Probability of a cluster holding 1, 2, 3 or 4 fruits.
        diameter_mm: Fruit diameter range.
        colour_weights: Probability of each ripeness class (keys of ``FRUIT_COLOURS``).
        canopy_mm: Half-extent ``(x, z)`` of the region holding the fruits around the canopy centre.
        canopy_height_mm: Height of the canopy centre above the ground.
        n_leaves: Range of the number of canopy leaves.
        leaf_length_mm: Leaf length range (width is 0.45–0.6 of it).
        front_leaf_prob: Probability that a fruit gets leaves hanging in front of it.
        front_leaf_gap_mm: Range of the gap between such a leaf and the fruit's front surface.
        n_branches: Range of the number of limbs off the trunk.
        front_branch_prob: Probability that a cluster gets a thin branch across its front.
        n_background_leaves: Number of leaves in the far foliage layer.
        background_mm: Depth range (world ``y``) of the far foliage layer (the panorama is behind).
    """

    n_clusters: tuple[int, int] = (6, 10)
    cluster_sizes: tuple[float, float, float, float] = (0.35, 0.3, 0.2, 0.15)
    diameter_mm: tuple[float, float] = (55.0, 90.0)
    colour_weights: dict[str, float] | None = None
    canopy_mm: tuple[float, float] = (450.0, 350.0)
    canopy_height_mm: float = 1300.0
    n_leaves: tuple[int, int] = (160, 240)
    leaf_length_mm: tuple[float, float] = (60.0, 110.0)
    front_leaf_prob: float = 0.55
    front_leaf_gap_mm: tuple[float, float] = (10.0, 80.0)
    n_branches: tuple[int, int] = (5, 9)
    front_branch_prob: float = 0.2
    n_background_leaves: int = 140
    background_mm: tuple[float, float] = (280.0, 450.0)

    def __post_init__(self) -> None:
        if self.colour_weights is None:
            self.colour_weights = {"red": 0.4, "yellow": 0.15, "green": 0.2, "mixed": 0.25}
        unknown = set(self.colour_weights) - set(FRUIT_COLOURS)
        if unknown:
            raise ValueError(
                f"SceneConfig: unknown fruit colours {sorted(unknown)}; "
                f"known: {sorted(FRUIT_COLOURS)}"
            )
        for name in ("n_clusters", "n_leaves", "n_branches", "diameter_mm", "leaf_length_mm",
                     "front_leaf_gap_mm", "background_mm"):  # fmt: skip
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi:
                raise ValueError(f"SceneConfig: {name} must be (low, high) with 0 <= low <= high")
            setattr(self, name, tuple(getattr(self, name)))
        if self.n_clusters[0] < 1:
            raise ValueError("SceneConfig: n_clusters must allow at least one fruit")
        self.cluster_sizes = tuple(float(p) for p in self.cluster_sizes)
        if (
            len(self.cluster_sizes) != 4
            or min(self.cluster_sizes) < 0
            or sum(self.cluster_sizes) <= 0
        ):
            raise ValueError("SceneConfig: cluster_sizes must be 4 non-negative probabilities")
        self.canopy_mm = tuple(self.canopy_mm)

    def to_dict(self) -> dict:
        """JSON-ready mapping."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> SceneConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError`` naming them."""
        names = {f.name for f in fields(cls)}
        unknown = set(data) - names
        if unknown:
            raise ValueError(f"SceneConfig: unknown keys {sorted(unknown)}; known: {sorted(names)}")
        return cls(**data)


_TUPLE_FIELDS = ("distance_mm", "robot_base_m", "robot_base_offset_m", "camera_in_hand_m")


@dataclass
class SimConfig:
    """Settings of an :class:`OrchardSim` (serialisable with :meth:`to_dict` / :meth:`from_dict`).

    Attributes:
        image_size: Default render size (square images, pixels).
        fov_deg: Field of view of the square image, degrees.
        near_m: Near clipping plane, metres.
        far_m: Far clipping plane, metres (depth beyond it is 0).
        distance_mm: Range of the start-pose distance to the target's centre.
        jitter_deg: Standard deviation of the start pose's angular jitter (yaw and pitch).
        shadows: Render shadows (about twice the render time).
        cull: Hide the bodies outside the view before rendering (exact: same frames, faster).
        robot: Mount the camera on a Franka Panda and refuse poses its IK cannot reach.
        robot_base_m: Fixed world position of the Panda base; ``None`` parks the base behind
            each start pose (a mobile platform driving up to the target).
        robot_base_offset_m: Where the base is parked relative to a start pose: ``(right,
            behind, up)`` along the pose's horizontal axes; ``None``: where the start pose is
            the arm's rest pose (camera 0.3 m ahead of the base, 0.7 m up, looking forward).
        camera_in_hand_m: Camera optical centre in the Panda hand frame (optical axis = hand z).
        position_tol_mm: IK position tolerance of :meth:`OrchardSim.reachable`.
        axis_tol_deg: IK tolerance on the optical-axis direction.
        scene: Procedural scene parameters.
    """

    image_size: int = 320
    fov_deg: float = 60.0
    near_m: float = 0.02
    far_m: float = 4.0
    distance_mm: tuple[float, float] = (250.0, 350.0)
    jitter_deg: float = 8.0
    shadows: bool = False
    cull: bool = True
    robot: bool = False
    robot_base_m: tuple[float, float, float] | None = None
    robot_base_offset_m: tuple[float, float, float] | None = None
    camera_in_hand_m: tuple[float, float, float] = (0.0, 0.06, 0.0)
    position_tol_mm: float = 10.0
    axis_tol_deg: float = 8.0
    scene: SceneConfig = field(default_factory=SceneConfig)

    def __post_init__(self) -> None:
        check_size(self.image_size, "SimConfig.image_size")
        self.image_size = int(self.image_size)
        if not 1.0 <= self.fov_deg <= 150.0:
            raise ValueError(f"SimConfig.fov_deg must be in [1, 150], got {self.fov_deg}")
        if not 0 < self.near_m < self.far_m:
            raise ValueError(f"SimConfig: need 0 < near_m < far_m, got {self.near_m}, {self.far_m}")
        for name in _TUPLE_FIELDS:
            value = getattr(self, name)
            if value is not None:
                setattr(self, name, tuple(float(v) for v in value))
        lo, hi = self.distance_mm
        if not 0 < lo <= hi:
            raise ValueError(
                f"SimConfig.distance_mm must be 0 < low <= high, got {self.distance_mm}"
            )
        if isinstance(self.scene, dict):
            self.scene = SceneConfig.from_dict(self.scene)

    def to_dict(self) -> dict:
        """JSON-ready mapping (the scene nested as a dict)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> SimConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError`` naming them."""
        names = {f.name for f in fields(cls)}
        unknown = set(data) - names
        if unknown:
            raise ValueError(f"SimConfig: unknown keys {sorted(unknown)}; known: {sorted(names)}")
        data = dict(data)
        if isinstance(data.get("scene"), dict):
            data["scene"] = SceneConfig.from_dict(data["scene"])
        return cls(**data)


def check_size(size, name: str) -> None:
    """Refuse anything but an integer image side in [16, 4096] (``ValueError`` naming ``name``)."""
    if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or not 16 <= size <= 4096:
        raise ValueError(f"{name} must be an integer in [16, 4096] pixels, got {size!r}")
