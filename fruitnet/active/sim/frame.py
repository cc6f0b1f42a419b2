"""One rendered frame of the orchard simulator with its exact per-fruit ground truth."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fruitnet.active.sim.camera import CameraPose
from fruitnet.structures.camera import Intrinsics

__all__ = ["FruitTruth", "SimFrame"]


@dataclass(frozen=True)
class FruitTruth:
    """Ground truth of one fruit of the current scene (independent of any camera).

    Attributes:
        index: Fruit index in the scene (``0..N-1``).
        center_world: ``(3,)`` centre in world metres.
        diameter_mm: Diameter in millimetres.
        colour: Ripeness class: ``"red"``, ``"yellow"``, ``"green"`` or ``"mixed"``.
        cluster: Index of its cluster (fruits of one cluster touch).
    """

    index: int
    center_world: np.ndarray
    diameter_mm: float
    colour: str
    cluster: int


@dataclass
class SimFrame:
    """A render: image, depth and the ground truth of the fruits it shows.

    Rows ``k`` of every per-fruit array describe fruit ``fruit_ids[k]``.

    Attributes:
        rgb: ``(H, W, 3)`` uint8 RGB.
        depth: ``(H, W)`` float32 depth along the optical axis (camera ``Z``) in mm; 0 where
            nothing was hit (beyond the far plane).
        fruit_ids: ``(K,)`` fruit indices whose projection touches the image (or the requested
            ``targets``, in their order).
        visible_masks: ``(K, H, W)`` bool, pixels where the fruit is the nearest surface.
        amodal_masks: ``(K, H, W)`` bool, the fruit's exact full projection clipped to the image
            (``None`` when rendered with ``amodal=False``).
        occlusion: ``(K,)`` ``1 − |visible| / |amodal in image|`` (1 when not in the image).
        truncation: ``(K,)`` fraction of the full projection outside the image.
        visible_fraction: ``(K,)`` ``|visible| / |full projection|``, which equals
            ``(1 − occlusion)(1 − truncation)``.
        boxes: ``(K, 4)`` xyxy px (exclusive ends) of the visible mask; NaN rows when invisible.
        amodal_boxes: ``(K, 4)`` xyxy px of the amodal mask in the image; NaN when outside.
        centers_camera_mm: ``(K, 3)`` fruit centres in the camera frame (OpenCV), mm.
        diameters_mm: ``(K,)`` fruit diameters, mm.
        visible_pixels: ``(K,)`` ``|visible|``; amodal_pixels ``(K,)`` ``|amodal in image|``;
            full_pixels ``(K,)`` ``|full projection|`` counted on the pixel grid extended beyond
            the image.
        pose: The camera pose of the render.
        intrinsics: Intrinsics of the render (its size).
    """

    rgb: np.ndarray
    depth: np.ndarray
    fruit_ids: np.ndarray
    visible_masks: np.ndarray
    amodal_masks: np.ndarray | None
    occlusion: np.ndarray
    truncation: np.ndarray
    visible_fraction: np.ndarray
    boxes: np.ndarray
    amodal_boxes: np.ndarray
    centers_camera_mm: np.ndarray
    diameters_mm: np.ndarray
    visible_pixels: np.ndarray
    amodal_pixels: np.ndarray
    full_pixels: np.ndarray
    pose: CameraPose
    intrinsics: Intrinsics

    def __len__(self) -> int:
        return len(self.fruit_ids)

    def index_of(self, fruit: int) -> int | None:
        """Row of fruit index ``fruit`` in this frame, ``None`` when it is not in it."""
        hits = np.nonzero(self.fruit_ids == int(fruit))[0]
        return int(hits[0]) if len(hits) else None

    def truth(self, fruit: int) -> dict:
        """Scalar ground truth of one fruit as a JSON-ready dict (``KeyError`` when absent)."""
        row = self.index_of(fruit)
        if row is None:
            raise KeyError(
                f"fruit {fruit} is not in this frame (fruits: {self.fruit_ids.tolist()})"
            )

        def box(b):
            return None if np.isnan(b).any() else [float(x) for x in b]

        return {
            "fruit": int(fruit),
            "occlusion": float(self.occlusion[row]),
            "truncation": float(self.truncation[row]),
            "visible_fraction": float(self.visible_fraction[row]),
            "box": box(self.boxes[row]),
            "amodal_box": box(self.amodal_boxes[row]),
            "center_camera_mm": self.centers_camera_mm[row].tolist(),
            "diameter_mm": float(self.diameters_mm[row]),
        }
