"""Leaf types that every layer of fruitnet may import: detections and camera intrinsics.

Nothing here imports another fruitnet package, so data (the synthetic camera), inference (what a
predictor returns) and harvest (what the post-processors read) share these types without
importing each other.
"""

from fruitnet.structures.camera import Intrinsics
from fruitnet.structures.detections import Detections

__all__ = ["Detections", "Intrinsics"]
