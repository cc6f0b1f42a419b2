"""HarvestPipeline: detector → per-fruit diameter, occlusion, position, pose, ripeness, decision.

Example::

    pipe = HarvestPipeline(fruitnet.load("best.pt"), camera=Intrinsics.from_file("camera.json"))
    for record in pipe(rgb, depth_mm):
        print(record.to_dict())
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from fruitnet.harvest.calyx import box_center, calyx_pose, match_calyces
from fruitnet.harvest.camera import Intrinsics, box_centre_depth
from fruitnet.harvest.diameter import DiameterParams, DiameterResult, estimate_diameter
from fruitnet.harvest.inputs import as_uint8_image, drop_non_finite, is_finite
from fruitnet.harvest.occlusion import OcclusionParams, fruit_colour_mask, occlusion_rate
from fruitnet.harvest.occlusion_calibrator import OcclusionCalibrator, occlusion_features
from fruitnet.harvest.perception import Action, PerceptionParams, decide
from fruitnet.harvest.record import NUMBERS, FruitRecord
from fruitnet.harvest.ripeness import RipenessParams, colour_ripeness
from fruitnet.harvest.tracking import IoUTracker, MovingAverage
from fruitnet.harvest.transforms import HandEye, try_apply_transform
from fruitnet.structures.detections import Detections

__all__ = ["STEPS", "FruitRecord", "HarvestPipeline"]

STEPS = ("diameter", "occlusion", "position", "pose", "ripeness", "decision")


@dataclass
class _Frame:
    """Per-frame inputs shared by every fruit of the frame."""

    image: np.ndarray
    depth: np.ndarray | None
    colour: np.ndarray | None
    cam_to_base: np.ndarray | None
    exploring: bool


def _note(rec: FruitRecord, step: str, reason: str) -> None:
    if reason:
        rec.notes.append(f"{step}: {reason}")


def _rgb_predict(predict: Callable) -> Callable[[np.ndarray], Detections]:
    """``predict`` called with RGB frames: a detector with a ``bgr`` flag (fruitnet's torch
    ``Predictor`` reads arrays as BGR by default) is told the frame is RGB."""
    if not callable(predict):
        raise TypeError("HarvestPipeline: detector needs .predict(image) or to be callable")
    try:
        takes_bgr = "bgr" in inspect.signature(predict).parameters
    except (TypeError, ValueError):  # builtins without a signature
        takes_bgr = False
    if takes_bgr:
        return lambda image: predict(image, bgr=False)
    return predict


def _frame(image: np.ndarray) -> np.ndarray:
    rgb, why = as_uint8_image(image, rgb=True)
    if rgb is None:
        raise ValueError(f"HarvestPipeline: {why}")
    return rgb


def _unusable(dets: Detections, i: int) -> str:
    """Why detection ``i`` cannot be acted on (empty when it can)."""
    if not np.isfinite(dets.boxes[i]).all():
        return f"detector box {dets.boxes[i].tolist()} is not 4 finite numbers"
    score = float(dets.scores[i])
    if not (np.isfinite(score) and 0 <= score <= 1):
        return f"detector confidence {score} is not a finite number in [0, 1]"
    return ""


def _is_calyx(name: str) -> bool:
    return "calyx" in name.lower() or "sepal" in name.lower()


def _direction_model(direction):
    """A direction predictor from a predictor, a checkpoint path or ``None``."""
    if direction is None or hasattr(direction, "predict_batch"):
        return direction
    if isinstance(direction, (str, Path)):
        from fruitnet.active.direction import DirectionPredictor

        return DirectionPredictor.from_checkpoint(direction)
    raise TypeError(
        "HarvestPipeline: direction must be a DirectionPredictor, a checkpoint path or None, "
        f"got {type(direction).__name__}"
    )


def _mask_box(mask: np.ndarray) -> np.ndarray | None:
    """Pixel-edge ``x1, y1, x2, y2`` of a bool mask (``None`` when empty)."""
    cols, rows = np.flatnonzero(mask.any(0)), np.flatnonzero(mask.any(1))
    if not len(cols):
        return None
    return np.array([cols[0], rows[0], cols[-1] + 1, rows[-1] + 1], np.float64)


class HarvestPipeline:
    """Run a detector and the harvest post-processors on RGB(-D) frames.

    Args:
        detector: An object with ``.predict(image) -> Detections`` or a callable returning
            :class:`~fruitnet.structures.detections.Detections`. Frames are RGB; a ``predict``
            with a ``bgr`` keyword (fruitnet's torch ``Predictor``) is called with ``bgr=False``.
            Instance masks are used when the detections carry them: the diameter circle is
            fitted on the visible mask's contour where the amodal mask (``amodal_masks``)
            confirms it as the fruit's edge (falling back to the amodal mask's own contour,
            whose guessed outline errs more); with a visible mask only, on the image edges
            within the mask (``mask_diameter="edges"``, falling back to the mask's contour) or
            on its contour (``"contour"``); without masks on the image edges. Occlusion is the
            visible mask against a reference disc (``OcclusionParams.circle``: by default the
            median of the circles fitted on the mask's contour, on the image edges along it and
            on the image edges), with an amodal mask fitted on the stretches of the outline it
            confirms as the fruit's own edge (``OcclusionParams.amodal_value="ratio"``:
            ``1 - visible/amodal`` instead), else the colour rule (see :class:`FruitRecord`).
        camera: Intrinsics, or a path to a camera file (needed for mm and 3-D outputs).
        steps: Subset of :data:`STEPS` to run (default: all).
        hand_eye: Camera mounting, for base-frame outputs.
        calyx: Predicate on a class name marking calyx classes (default: name contains
            "calyx" or "sepal"); those detections are matched to fruits, not reported.
        track: Link fruits across frames with an IoU tracker and average their 3-D position
            and diameter over ``window`` frames (Zhu et al., Biomimetics 2024: 10).
        window: Moving-average window.
        max_missed: Frames a track survives without a detection.
        diameter: Diameter parameters.
        occlusion: Occlusion parameters.
        ripeness: Ripeness parameters.
        perception: Decision thresholds.
        mask_diameter: ``"edges"`` or ``"contour"``, the diameter with a visible mask only. A
            predicted mask's outline is coarser than the image's edges (its prototypes are at
            a quarter of the input resolution): on the synthetic orchard, yolov8n-seg's
            masks give a 2.2 % median diameter error by their contour and 1.3 % by the edges
            (``benchmarks/seg_harvest_accuracy.py``).
        use_amodal: Use the detections' amodal masks when they carry them; ``False`` treats an
            amodal model as a visible-mask one (its visible masks, circle fit and edges).
        direction: A next-best-view model for fruits the decision sends exploring: a
            :class:`~fruitnet.active.direction.DirectionPredictor`, the path of its checkpoint
            (``best.pt``, or its ONNX export ``best.onnx``), or anything with
            ``predict_batch(images, boxes) -> [N, steps, 3]`` mm. Their records carry
            ``direction_mm`` (one batched forward per frame); ``None``: no direction.
        occlusion_calibrator: An :class:`~fruitnet.harvest.occlusion_calibrator.OcclusionCalibrator`
            (or the path of its JSON) fitted on this detector's predictions: fruits with the
            masks it needs get its value (``occlusion_source="calibrated"``; the estimates it
            read stay in ``occlusion_mask`` / ``occlusion_amodal``). Every fruit with a mask
            reports its features (``FruitRecord.occlusion_features``) to fit one on.
    """

    def __init__(
        self,
        detector,
        camera: Intrinsics | str | Path | None = None,
        steps: Iterable[str] | None = None,
        *,
        hand_eye: HandEye | None = None,
        calyx: Callable[[str], bool] = _is_calyx,
        track: bool = False,
        window: int = 10,
        max_missed: int = 3,
        diameter: DiameterParams | None = None,
        occlusion: OcclusionParams | None = None,
        ripeness: RipenessParams | None = None,
        perception: PerceptionParams | None = None,
        mask_diameter: str = "edges",
        use_amodal: bool = True,
        direction=None,
        occlusion_calibrator: OcclusionCalibrator | str | Path | None = None,
    ) -> None:
        self.predict = _rgb_predict(detector.predict if hasattr(detector, "predict") else detector)
        if isinstance(camera, (str, Path)):
            camera = Intrinsics.from_file(camera)
        self.camera = camera
        self.steps = tuple(STEPS if steps is None else steps)
        unknown = set(self.steps) - set(STEPS)
        if unknown:
            raise ValueError(
                f"HarvestPipeline: unknown steps {sorted(unknown)}; choose from {list(STEPS)}"
            )
        self.hand_eye, self.is_calyx = hand_eye, calyx
        self.diameter_params = diameter or DiameterParams()
        if mask_diameter not in ("edges", "contour"):
            raise ValueError(
                f"HarvestPipeline: mask_diameter must be 'edges' or 'contour', "
                f"got {mask_diameter!r}"
            )
        self.mask_diameter, self.use_amodal = mask_diameter, bool(use_amodal)
        self.occlusion_params = occlusion or OcclusionParams()
        self.ripeness_params = ripeness or RipenessParams()
        self.perception_params = perception or PerceptionParams()
        self.tracker = IoUTracker(max_missed=max_missed) if track else None
        self.position_avg = MovingAverage(window)
        self.diameter_avg = MovingAverage(window)
        self.direction = _direction_model(direction)
        if isinstance(occlusion_calibrator, (str, Path)):
            occlusion_calibrator = OcclusionCalibrator.load(occlusion_calibrator)
        self.occlusion_calibrator = occlusion_calibrator

    def __call__(
        self,
        image: np.ndarray,
        depth: np.ndarray | None = None,
        ee_pose: np.ndarray | None = None,
        exploring: bool = False,
    ) -> list[FruitRecord]:
        """Process one frame.

        Args:
            image: ``[H, W, 3]`` RGB frame: uint8; uint16 (full range) and float (``[0, 1]``
                or ``[0, 255]``) frames are converted to uint8 once, before the detector (see
                :func:`~fruitnet.harvest.inputs.as_uint8_image`).
            depth: Optional ``[H, W]`` depth in mm aligned with ``image`` (0/NaN/inf = hole).
            ee_pose: ``T_base_ee`` for eye-in-hand base-frame outputs.
            exploring: Passed to :func:`~fruitnet.harvest.perception.decide`.

        Returns:
            One :class:`FruitRecord` per fruit detection (calyx detections excluded).

        Raises:
            ValueError: for a frame that cannot be read as RGB (its dtype, shape, NaN/inf or
                range; see :func:`~fruitnet.harvest.inputs.as_uint8_image`), a depth of another
                size, or an ``ee_pose`` that is not a finite 4×4 transform.
        """
        image = _frame(image)
        dets = self.predict(image)
        if not isinstance(dets, Detections):
            raise TypeError(f"detector returned {type(dets).__name__}, expected Detections")
        return self.process(image, dets, depth, ee_pose, exploring)

    def process(
        self,
        image: np.ndarray,
        dets: Detections,
        depth: np.ndarray | None = None,
        ee_pose: np.ndarray | None = None,
        exploring: bool = False,
    ) -> list[FruitRecord]:
        """Run the post-processors on given detections (see :meth:`__call__`)."""
        image = _frame(image)
        if depth is not None and np.asarray(depth).shape[:2] != image.shape[:2]:
            raise ValueError(
                f"depth shape {np.asarray(depth).shape} does not match the image {image.shape[:2]}"
            )
        names = [dets.names.get(int(c), str(int(c))) for c in dets.classes]
        calyx_idx = np.array([i for i, n in enumerate(names) if self.is_calyx(n)], np.int64)
        fruit_idx = np.array([i for i, n in enumerate(names) if not self.is_calyx(n)], np.int64)
        pairs = {}
        if "pose" in self.steps and len(calyx_idx):
            for fi, ci in match_calyces(dets.boxes[fruit_idx], dets.boxes[calyx_idx]):
                pairs[int(fruit_idx[fi])] = int(calyx_idx[ci])
        cam_to_base = None if self.hand_eye is None else self.hand_eye.camera_to_base(ee_pose)
        unusable = {int(i): why for i in fruit_idx if (why := _unusable(dets, i))}
        track_ids = None
        if self.tracker is not None:
            tracked = [i for i in fruit_idx.tolist() if i not in unusable]
            ids = self.tracker.update(dets.boxes[tracked])
            track_ids = dict(zip(tracked, ids.tolist()))
            self.position_avg.drop(self.tracker.expired)
            self.diameter_avg.drop(self.tracker.expired)
        amodal = getattr(dets, "amodal_masks", None) if self.use_amodal else None
        colour = None
        if depth is not None and dets.masks is None and "diameter" in self.steps:
            colour = fruit_colour_mask(image, self.occlusion_params)  # keeps leaves off depth
        frame = _Frame(image, depth, colour, cam_to_base, exploring)
        records = []
        for i in fruit_idx.tolist():
            rec = FruitRecord(
                box=dets.boxes[i].tolist(),
                class_id=int(dets.classes[i]),
                class_name=names[i],
                confidence=float(dets.scores[i]),
            )
            records.append(rec)
            if i in unusable:
                rec.valid, rec.reason = False, unusable[i]
                continue
            if track_ids is not None:
                rec.track_id = int(track_ids[i])
            mask = None if dets.masks is None else np.asarray(dets.masks[i], bool)
            full = None if amodal is None else np.asarray(amodal[i], bool)
            calyx_box = dets.boxes[pairs[i]] if i in pairs else None
            self._fruit(rec, frame, mask, full, calyx_box)
            dropped = drop_non_finite(rec, NUMBERS)
            if dropped:  # a safety net: each step already returns finite values or None
                rec.notes.append(f"non-finite {', '.join(dropped)} left out")
        if self.direction is not None:
            self._directions(image, records)
        return records

    def _directions(self, image: np.ndarray, records: list[FruitRecord]) -> None:
        """``direction_mm`` of every exploring fruit, from one batched forward."""
        exploring = [r for r in records if r.valid and r.decision == Action.EXPLORE.value]
        if not exploring:
            return
        steps = self.direction.predict_batch([image] * len(exploring), [r.box for r in exploring])
        for rec, moves in zip(exploring, np.asarray(steps, np.float64)):
            if is_finite(moves):
                rec.direction_mm = moves.tolist()
            else:
                rec.notes.append("direction: the model predicted a non-finite move")

    def _fruit(
        self,
        rec: FruitRecord,
        frame: _Frame,
        mask: np.ndarray | None,
        amodal: np.ndarray | None,
        calyx_box: np.ndarray | None,
    ) -> None:
        box = np.asarray(rec.box)
        # this fruit's ROI edges, mask contour and circles, shared by the diameter and the
        # occlusion's reference disc (which repeats the diameter's fit on the same mask)
        cache: dict = {}
        dia = self._diameter(rec, frame, box, mask, amodal, cache)
        valid = dia is not None and dia.valid
        center = np.asarray(dia.center_px) if valid else box_center(box)
        rec.center_px = center.tolist()
        if "occlusion" in self.steps:
            # box only: the diameter's image-edge circle; with a mask occlusion_rate fits its
            # reference disc on the mask and the image (OcclusionParams.circle)
            circle = (*dia.center_px, dia.radius_px) if valid and mask is None else None
            occ = occlusion_rate(frame.image, box, mask, self.occlusion_params, circle, amodal,
                                 cache)  # fmt: skip
            rec.occlusion, rec.occlusion_source = occ.value, occ.source
            rec.occlusion_colour, rec.occlusion_mask = occ.colour, occ.mask
            rec.occlusion_amodal = occ.amodal
            _note(rec, "occlusion", occ.reason)
            if mask is not None:
                self._calibrate(rec, occ, frame, box, dia, mask, amodal)
        z = dia.depth_mm if valid else None
        if z is None and ("position" in self.steps or "pose" in self.steps):
            z = self._centre_depth(frame.depth, box)
        if "position" in self.steps:
            self._position(rec, center, z, frame.cam_to_base)
        if "pose" in self.steps:
            self._pose(rec, frame, box, calyx_box, mask, center, z)
        if "ripeness" in self.steps:
            rip = colour_ripeness(frame.image, box, mask, rec.class_name, self.ripeness_params)
            rec.ripeness, rec.ripe_red_rule = rip.score, rip.ripe_red_rule
            rec.mean_rgb = None if rip.mean_rgb is None else list(rip.mean_rgb)
            _note(rec, "ripeness", rip.reason)
        if "decision" in self.steps:
            d = decide(rec.confidence, rec.occlusion, frame.exploring, self.perception_params)
            rec.decision, rec.decision_reason = d.action.value, d.reason

    def _calibrate(self, rec, occ, frame, box, dia, mask, amodal) -> None:
        """The fruit's calibrator features and, with a calibrator, its calibrated occlusion."""
        inlier = dia.inlier_ratio if dia is not None and dia.valid else 0.0
        feats = occlusion_features(occ, box, frame.image.shape, rec.confidence, inlier, mask,
                                   amodal)  # fmt: skip
        rec.occlusion_features = feats
        cal = self.occlusion_calibrator
        if cal is None or feats is None:
            return
        if cal.amodal and amodal is None:
            _note(rec, "occlusion", "the calibrator needs an amodal mask; left uncalibrated")
            return
        rec.occlusion = float(cal.predict(feats)[0])
        rec.occlusion_source = "calibrated"

    def _diameter(
        self,
        rec: FruitRecord,
        frame: _Frame,
        box: np.ndarray,
        mask: np.ndarray | None,
        amodal: np.ndarray | None,
        cache: dict,
    ) -> DiameterResult | None:
        """The fruit's circle; ``cache`` is shared with the calls on the visible ``mask`` only
        (:func:`~fruitnet.harvest.diameter.estimate_diameter`'s contract)."""
        if "diameter" not in self.steps and "occlusion" not in self.steps:
            return None
        shared = cache if mask is not None else None
        fruit_px = mask if mask is not None else frame.colour
        contours = []  # (mask, box, amodal mask confirming its outline) to fit, best first
        if mask is not None:
            contours.append((mask, box, amodal))
        full_box = None if amodal is None else _mask_box(amodal)
        if full_box is not None:  # the fruit's full extent, which may reach beyond the box
            union = np.concatenate([np.minimum(box[:2], full_box[:2]),
                                    np.maximum(box[2:], full_box[2:])])  # fmt: skip
            contours.append((amodal, union, None))  # another mask: not on the cache
        edges_first = mask is not None and amodal is None and self.mask_diameter == "edges"
        dia = None
        if edges_first:
            # a predicted visible mask is coarser than the image's edges: fit the edges on the
            # mask's pixels first (Canny + RANSAC), the mask's own contour only when they fail
            dia = estimate_diameter(frame.image, box, frame.depth, self.camera,
                                    self.diameter_params, mask=fruit_px, cache=shared)  # fmt: skip
        params = replace(self.diameter_params, source="mask")
        for contour, fit_box, confirm in contours if dia is None or not dia.valid else []:
            dia = estimate_diameter(frame.image, fit_box, frame.depth, self.camera, params,
                                    contour, fruit_px, shared if contour is mask else None,
                                    confirm)  # fmt: skip
            if dia.valid:
                break
        if dia is None or (not dia.valid and not edges_first):
            # no mask, or no contour gave a circle: the image edges
            dia = estimate_diameter(frame.image, box, frame.depth, self.camera,
                                    self.diameter_params, mask=fruit_px, cache=shared)  # fmt: skip
        if dia.valid and "diameter" in self.steps:
            rec.diameter_px, rec.diameter_mm = dia.diameter_px, dia.diameter_mm
            rec.diameter_inlier_ratio = dia.inlier_ratio
        _note(rec, "diameter", dia.reason or dia.mm_reason)
        return dia

    def _pose(
        self,
        rec: FruitRecord,
        frame: _Frame,
        box: np.ndarray,
        calyx_box: np.ndarray | None,
        mask: np.ndarray | None,
        center: np.ndarray,
        z: float | None,
    ) -> None:
        if calyx_box is None:
            _note(rec, "pose", "no calyx matched to this fruit")
            return
        pose = calyx_pose(
            box,
            calyx_box,
            mask,
            frame.depth,
            self.camera,
            frame.cam_to_base,
            fruit_center=tuple(center),
            fruit_depth_mm=z,
        )
        rec.calyx_box = np.asarray(calyx_box).tolist()
        rec.pose_vector_px = None if pose.vector_px is None else list(pose.vector_px)
        rec.pose_angle_deg, rec.pose_vector_cam_mm = pose.angle_deg, pose.vector_cam_mm
        rec.grasp_px, rec.grasp_cam_mm = pose.grasp_px, pose.grasp_cam_mm
        rec.grasp_base_mm = pose.grasp_base_mm
        _note(rec, "pose", pose.reason)

    def _centre_depth(self, depth: np.ndarray | None, box: np.ndarray) -> float | None:
        if depth is None or self.camera is None:
            return None
        return box_centre_depth(depth, box, self.camera.focal)

    def _position(
        self, rec: FruitRecord, center: np.ndarray, z: float | None, cam_to_base: np.ndarray | None
    ) -> None:
        if self.camera is None:
            rec.notes.append("position: no camera intrinsics")
            return
        if z is None:
            rec.notes.append("position: no valid depth on the fruit")
            return
        with np.errstate(over="ignore", invalid="ignore"):
            cam = self.camera.pixel_to_camera(center, z)
        if not is_finite(cam):
            rec.notes.append(f"position: depth {z} mm overflows the camera coordinates")
            return
        rec.center_cam_mm = cam.tolist()
        if cam_to_base is not None:
            base = try_apply_transform(cam_to_base, cam)
            if base is None:
                rec.notes.append("position: the base-frame position overflows float64")
            else:
                rec.center_base_mm = base.tolist()
        if rec.track_id is not None:
            avg = self.position_avg.update(rec.track_id, cam)
            rec.center_cam_mm_avg = None if avg is None else avg.tolist()
            if rec.diameter_mm is not None:
                avg = self.diameter_avg.update(rec.track_id, [rec.diameter_mm])
                rec.diameter_mm_avg = None if avg is None else float(avg[0])
