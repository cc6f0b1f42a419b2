"""Synthetic orchard generator: procedurally rendered fruits with exact masks, depth and pose.

Files by concern: :mod:`scene` (random scene description), :mod:`camera` (undistorted Intrinsics),
:mod:`render` (z-buffered rasteriser), :mod:`groundtruth` (masks, boxes, occlusion, pose),
:mod:`polygons` (masks to polygon labels), :mod:`writer` (dataset files), :mod:`default` (the
cached default datasets).
"""

from fruitnet.data.synthetic.camera import camera_for_size
from fruitnet.data.synthetic.default import (
    default_dataset_name,
    ensure_default_dataset,
    fruitnet_home,
)
from fruitnet.data.synthetic.groundtruth import decode_rle, encode_rle
from fruitnet.data.synthetic.scene import CLASSES
from fruitnet.data.synthetic.writer import generate_dataset, render_scene

__all__ = [
    "CLASSES",
    "camera_for_size",
    "default_dataset_name",
    "decode_rle",
    "encode_rle",
    "ensure_default_dataset",
    "fruitnet_home",
    "generate_dataset",
    "render_scene",
]
