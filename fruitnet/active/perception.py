"""What the robot perceives of its target in a simulator frame: confidence, occlusion, box.

Two perceptions share one interface (:class:`Perception`):

- :class:`GroundTruthPerception`: the simulator's exact ground truth; ``confidence`` is the
  target's visible fraction (visible pixels over its whole projection, inside the image or not),
  ``occlusion`` the simulator's occlusion rate.
- :class:`DetectorPerception`: a fruitnet detector in the loop (``fruitnet.load``). The target is
  the prediction with the best IoU against the target's ground-truth visible box (at least
  ``min_iou``); ``confidence`` is its score, 0 when the detector misses the target. The occlusion
  rate comes from the detector's masks when it is a segmentation model
  (:func:`fruitnet.harvest.occlusion.occlusion_rate`: the visible mask against a fitted
  reference disc, fitted on the outline its amodal mask confirms when the head predicts amodal
  masks), else from the ground truth.

Every :class:`Observation` also carries the ground-truth ``visible_fraction``, which the metrics
(visibility gain) use whatever the perception.

The target's ``box`` is what a tracker would hand the direction model: the detector's box when it
finds the target, else the ground-truth visible box, else the projected full (amodal) box; the
camera always looks at the target's centre, so a lost target stays near the image centre.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

__all__ = [
    "DetectorPerception",
    "GroundTruthPerception",
    "Observation",
    "Perception",
    "box_iou_np",
]


@dataclass
class Observation:
    """One view of the target.

    Attributes:
        confidence: Perceived confidence in ``[0, 1]`` (visible fraction for ground truth).
        occlusion: Perceived occlusion rate in ``[0, 1]``.
        visible_fraction: Ground-truth visible fraction of the target (0 when out of view).
        box: ``[4]`` xyxy px of the target in the frame (see the module docstring), or ``None``.
        detected: Whether the perception found the target (always True for ground truth with
            any visible pixel).
        size: Side of the rendered frame in px.
    """

    confidence: float
    occlusion: float
    visible_fraction: float
    box: np.ndarray | None = None
    detected: bool = True
    size: int = 0

    def to_dict(self) -> dict:
        """JSON-ready mapping (rounded)."""
        return {
            "confidence": round(self.confidence, 5),
            "occlusion": round(self.occlusion, 5),
            "visible_fraction": round(self.visible_fraction, 5),
            "box": None if self.box is None else [round(float(v), 2) for v in self.box],
            "detected": self.detected,
        }


class Perception(Protocol):
    """How the robot sees its target; :meth:`look` renders and observes one viewpoint.

    Attributes:
        name: ``ground-truth`` or ``detector``.
        needs_full_size: True when observations need the full-size RGB image (a detector), so
            views cannot be scored at a reduced render size.
    """

    name: str
    needs_full_size: bool

    def look(
        self, sim: Any, pose: Any, target: int, size: int | None = None
    ) -> tuple[Any, Observation]:
        """Render ``pose`` (at ``size``, default the simulator's) and observe ``target`` in it."""
        ...


def _gt(frame: Any, target: int) -> tuple[int | None, float, float, np.ndarray | None]:
    """Row, visible fraction, occlusion and the best known box of ``target`` in ``frame``."""
    row = frame.index_of(target)
    if row is None:
        return None, 0.0, 1.0, None
    vf = float(frame.visible_fraction[row])
    occ = float(frame.occlusion[row])
    vf = 0.0 if not math.isfinite(vf) else vf
    occ = 1.0 if not math.isfinite(occ) else occ
    box = None
    for boxes in (frame.boxes, getattr(frame, "amodal_boxes", None)):
        if boxes is not None and np.isfinite(boxes[row]).all():
            box = np.asarray(boxes[row], np.float64)
            break
    return row, vf, occ, box


class GroundTruthPerception:
    """The simulator's ground truth: confidence = visible fraction, occlusion as simulated.

    Args:
        amodal: Ask the simulator for amodal masks (not needed for the numbers used here).
    """

    name = "ground-truth"
    needs_full_size = False

    def __init__(self, amodal: bool = False) -> None:
        self.amodal = amodal

    def observe(self, frame: Any, target: int) -> Observation:
        """The target's observation in a rendered frame."""
        row, vf, occ, box = _gt(frame, target)
        visible = row is not None and vf > 0
        return Observation(vf, occ, vf, box, visible, int(frame.rgb.shape[0]))

    def look(
        self, sim: Any, pose: Any, target: int, size: int | None = None
    ) -> tuple[Any, Observation]:
        """Render only the target's masks (cheap) and observe it."""
        frame = sim.render(pose, size=size, targets=[target], amodal=self.amodal)
        return frame, self.observe(frame, target)


def box_iou_np(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """IoU of one xyxy box with ``[N, 4]`` boxes (numpy; 0 for empty unions)."""
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    x1 = np.maximum(box[0], boxes[:, 0])
    y1 = np.maximum(box[1], boxes[:, 1])
    x2 = np.minimum(box[2], boxes[:, 2])
    y2 = np.minimum(box[3], boxes[:, 3])
    inter = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    area = (box[2] - box[0]) * (box[3] - box[1])
    areas = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    union = area + areas - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


class DetectorPerception:
    """A fruitnet detector in the loop (see the module docstring).

    Args:
        predictor: A :class:`fruitnet.inference.predictor.Predictor` (or anything with
            ``predict(rgb, bgr=False) -> Detections``).
        min_iou: Least IoU with the target's ground-truth visible box for a prediction to be the
            target.
        mask_occlusion: Estimate the occlusion from the detector's masks when it has them.
    """

    name = "detector"
    needs_full_size = True

    def __init__(self, predictor: Any, min_iou: float = 0.3, mask_occlusion: bool = True) -> None:
        if not 0 < min_iou <= 1:
            raise ValueError(f"DetectorPerception: min_iou must be in (0, 1], got {min_iou}")
        self.predictor = predictor
        self.min_iou = min_iou
        self.mask_occlusion = mask_occlusion

    @classmethod
    def from_weights(
        cls, weights: str | os.PathLike, device: str = "cpu", conf: float = 0.01, **kwargs: Any
    ) -> DetectorPerception:
        """Load a detector checkpoint; ``conf`` is low so that unsure detections are seen."""
        import fruitnet

        return cls(fruitnet.load(weights, device=device, conf=conf), **kwargs)

    def observe(self, frame: Any, target: int) -> Observation:
        """Detect in the frame and match the target by IoU with its ground-truth visible box."""
        row, vf, gt_occ, gt_box = _gt(frame, target)
        size = int(frame.rgb.shape[0])
        visible_box = None if row is None else np.asarray(frame.boxes[row], np.float64)
        if visible_box is None or not np.isfinite(visible_box).all():
            return Observation(0.0, gt_occ, vf, gt_box, False, size)
        det = self.predictor.predict(frame.rgb, bgr=False)
        if len(det) == 0:
            return Observation(0.0, gt_occ, vf, gt_box, False, size)
        ious = box_iou_np(visible_box, det.boxes)
        j = int(np.argmax(ious))
        if ious[j] < self.min_iou:
            return Observation(0.0, gt_occ, vf, gt_box, False, size)
        occ = gt_occ
        if self.mask_occlusion and det.masks is not None:
            from fruitnet.harvest.occlusion import occlusion_rate

            amodal = None if det.amodal_masks is None else det.amodal_masks[j]
            result = occlusion_rate(frame.rgb, det.boxes[j], det.masks[j], amodal=amodal)
            if result.valid:
                occ = float(result.value)
        box = np.asarray(det.boxes[j], np.float64)
        return Observation(float(det.scores[j]), occ, vf, box, True, size)

    def look(
        self, sim: Any, pose: Any, target: int, size: int | None = None
    ) -> tuple[Any, Observation]:
        """Render at full size (the detector's input; ``size`` is ignored) and observe."""
        frame = sim.render(pose, targets=[target], amodal=False)
        return frame, self.observe(frame, target)
