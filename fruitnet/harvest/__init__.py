"""Harvest post-processors: what a picking robot needs to know about each detected fruit.

Files by concern: :mod:`camera` (intrinsics, back-projection, robust depth), :mod:`transforms`
(hand-eye chains), :mod:`tracking` (IoU tracker, moving average), :mod:`edges` and
:mod:`circlefit` (the image and geometry halves of the diameter method), :mod:`diameter`
(Zhu et al., Biomimetics 2024), :mod:`occlusion` and :mod:`perception` (occlusion rate and
active-perception rule, Zhang et al., Sensors 2026), :mod:`occlusion_calibrator` (a learned
occlusion rate from the mask estimates and the fruit's geometry, fitted on generated scenes),
:mod:`calyx` (pose and grasp points, Zhuang et al., Horticulturae 2026), :mod:`ripeness` (Mei
et al., Agriculture 2025), :mod:`pipeline` (everything after a detector, instance masks
included), :mod:`record` (its per-fruit result), :mod:`draw` and :mod:`analyze` (files in, json
and previews out), :mod:`inputs` (frame conversion and the finiteness checks every function
applies: a result a robot may act on is finite, or invalid with a reason, or bad input raises a
``ValueError`` naming the field).

Example:
    >>> from fruitnet.harvest import Intrinsics, estimate_diameter
    >>> cam = Intrinsics(fx=600, fy=600, cx=319.5, cy=239.5)
    >>> cam.pixel_to_camera([319.5, 239.5], 500.0).tolist()
    [0.0, 0.0, 500.0]
"""

from fruitnet.harvest.calyx import CalyxPose, calyx_pose, match_calyces
from fruitnet.harvest.camera import Intrinsics, box_centre_depth, robust_depth
from fruitnet.harvest.diameter import DiameterParams, DiameterResult, estimate_diameter
from fruitnet.harvest.occlusion import (
    OcclusionCalibration,
    OcclusionParams,
    OcclusionResult,
    calibrate_occlusion,
    occlusion_rate,
)
from fruitnet.harvest.occlusion_calibrator import OcclusionCalibrator, fit_occlusion_calibrator
from fruitnet.harvest.perception import Action, Decision, PerceptionParams, decide
from fruitnet.harvest.pipeline import FruitRecord, HarvestPipeline
from fruitnet.harvest.ripeness import (
    RipenessParams,
    RipenessResult,
    class_ripeness,
    colour_ripeness,
)
from fruitnet.harvest.tracking import IoUTracker, MovingAverage
from fruitnet.harvest.transforms import HandEye, apply_transform, invert_transform, rigid_transform

__all__ = [
    "Action",
    "CalyxPose",
    "Decision",
    "DiameterParams",
    "DiameterResult",
    "FruitRecord",
    "HandEye",
    "HarvestPipeline",
    "Intrinsics",
    "IoUTracker",
    "MovingAverage",
    "OcclusionCalibration",
    "OcclusionCalibrator",
    "OcclusionParams",
    "OcclusionResult",
    "PerceptionParams",
    "RipenessParams",
    "RipenessResult",
    "apply_transform",
    "box_centre_depth",
    "calibrate_occlusion",
    "calyx_pose",
    "class_ripeness",
    "colour_ripeness",
    "decide",
    "estimate_diameter",
    "fit_occlusion_calibrator",
    "invert_transform",
    "match_calyces",
    "occlusion_rate",
    "rigid_transform",
    "robust_depth",
]
