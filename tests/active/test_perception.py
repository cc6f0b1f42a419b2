"""Perception in the loop: ground truth, and a detector matched to the target by IoU."""

from __future__ import annotations

import numpy as np
import pytest

from fruitnet.active.perception import DetectorPerception, GroundTruthPerception, box_iou_np
from fruitnet.structures.detections import Detections

from .conftest import masks_to_boxes


class FakeDetector:
    """Returns fixed detections (boxes offset from the target's visible box) for any frame."""

    def __init__(self, make):
        self.make = make
        self.calls = 0

    def predict(self, rgb, bgr=True):
        assert bgr is False  # simulator frames are RGB
        self.calls += 1
        return self.make(rgb)


@pytest.fixture
def view(fake_sim):
    fake_sim.reset(0)
    pose = fake_sim.start_pose(1, np.random.default_rng(0))
    return fake_sim, pose, fake_sim.render(pose, targets=[1])


def test_ground_truth_confidence_is_the_visible_fraction(view):
    sim, pose, frame = view
    frame, obs = GroundTruthPerception().look(sim, pose, 1, size=48)
    assert obs.size == 48 and frame.rgb.shape == (48, 48, 3)
    assert obs.confidence == obs.visible_fraction == pytest.approx(frame.visible_fraction[0])
    assert obs.occlusion == pytest.approx(frame.occlusion[0]) and obs.detected
    np.testing.assert_array_equal(obs.box, frame.boxes[0])
    # a fruit that is not in the frame: nothing visible, fully occluded
    missing = GroundTruthPerception().observe(frame, 3)
    assert (missing.confidence, missing.occlusion, missing.box) == (0.0, 1.0, None)


def test_the_detector_target_is_the_best_iou_prediction(view):
    sim, pose, frame = view
    gt = frame.boxes[0]
    shifted = gt + [2, 0, 2, 0]
    far = np.array([0, 0, 5, 5], np.float64)

    def dets(rgb):
        return Detections(np.stack([far, shifted, gt + [8, 8, 8, 8]]), [0.9, 0.55, 0.7], [0, 0, 0])

    perception = DetectorPerception(FakeDetector(dets))
    obs = perception.observe(frame, 1)
    assert obs.detected and obs.confidence == pytest.approx(0.55)
    np.testing.assert_allclose(obs.box, shifted)
    assert obs.occlusion == pytest.approx(frame.occlusion[0])  # boxes only: ground truth
    assert obs.visible_fraction == pytest.approx(frame.visible_fraction[0])
    # a miss (no prediction overlaps enough): confidence 0, the GT box is what the tracker keeps
    missed = DetectorPerception(FakeDetector(lambda rgb: Detections(far[None], [0.9], [0])))
    obs = missed.observe(frame, 1)
    assert not obs.detected and obs.confidence == 0.0
    np.testing.assert_array_equal(obs.box, gt)
    empty = DetectorPerception(FakeDetector(lambda rgb: Detections(np.zeros((0, 4)), [], [])))
    assert empty.observe(frame, 1).confidence == 0.0
    with pytest.raises(ValueError, match="min_iou"):
        DetectorPerception(FakeDetector(dets), min_iou=0)


def test_a_segmentation_detector_gives_the_occlusion_from_its_masks(view):
    sim, pose, frame = view
    h, w = frame.rgb.shape[:2]
    amodal = frame.amodal_masks[0]
    visible = amodal.copy()
    visible[int(np.flatnonzero(amodal.any(1)).mean()) :] = False  # bottom half hidden
    box = masks_to_boxes(visible[None])  # the detector's box is its visible mask's

    def dets(rgb):
        return Detections(box, [0.8], [0], masks=visible[None], image_shape=(h, w),
                          amodal_masks=amodal[None])  # fmt: skip

    obs = DetectorPerception(FakeDetector(dets)).observe(frame, 1)
    expect = 1 - visible.sum() / amodal.sum()
    assert abs(expect - frame.occlusion[0]) > 0.05  # the masks', not the simulator's
    assert obs.occlusion == pytest.approx(expect, abs=0.03)  # the disc the amodal mask confirms
    gt_only = DetectorPerception(FakeDetector(dets), mask_occlusion=False).observe(frame, 1)
    assert gt_only.occlusion == pytest.approx(frame.occlusion[0])


def test_box_iou():
    ious = box_iou_np(
        np.array([0, 0, 10, 10.0]), [[0, 0, 10, 10], [5, 0, 15, 10], [20, 20, 30, 30]]
    )
    np.testing.assert_allclose(ious, [1.0, 1 / 3, 0.0])
