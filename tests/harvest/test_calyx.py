"""Calyx pose vector, angle, grasp points (2-D and 3-D) and the calyx matcher."""

import numpy as np
import pytest

from fruitnet.harvest.calyx import box_center, calyx_pose, match_calyces
from fruitnet.harvest.transforms import rigid_transform

from .scenes import make_scene


def box_at(cx, cy, r):
    """Edge-coordinate box of a disc centred on pixel-centre coordinates (cx, cy)."""
    return [cx - r + 0.5, cy - r + 0.5, cx + r + 0.5, cy + r + 0.5]


def test_box_center_is_in_pixel_centre_coordinates():
    np.testing.assert_allclose(box_center([10, 20, 31, 41]), [20, 30])


@pytest.mark.parametrize(
    ("calyx", "angle"),
    [((100, 80), 90.0), ((120, 100), 180.0), ((85, 115), -45.0), ((100, 121), -90.0)],
)
def test_angle_and_perpendicular_grasp_points_on_the_box_ellipse(calyx, angle):
    fruit = box_at(100, 100, 40)
    pose = calyx_pose(fruit, box_at(*calyx, 5))
    assert pose.valid and pose.contour == "ellipse"
    assert pose.angle_deg == pytest.approx(angle, abs=1e-9)
    v = np.array(pose.vector_px)
    np.testing.assert_allclose(v, np.subtract((100, 100), calyx))
    g = np.array(pose.grasp_px)
    np.testing.assert_allclose(np.linalg.norm(g - (100, 100), axis=1), [40, 40], atol=1e-9)
    np.testing.assert_allclose((g - (100, 100)) @ v, [0, 0], atol=1e-9)  # perpendicular


def test_grasp_points_on_an_elliptic_box():
    pose = calyx_pose([0, 0, 81, 41], box_at(40, 5, 3))  # vertical vector → horizontal line
    np.testing.assert_allclose(sorted(p[0] for p in pose.grasp_px), [-0.5, 80.5], atol=1e-9)


def test_grasp_points_on_the_mask_contour():
    s = make_scene(radius=30.0, center=(160.0, 120.0))
    box = [100, 60, 221, 181]  # a loose box: the mask contour must decide
    pose = calyx_pose(box, box_at(160, 100, 4), mask=s.amodal, fruit_center=(160, 120))
    assert pose.contour == "mask"
    g = np.array(pose.grasp_px)
    np.testing.assert_allclose(np.abs(g[:, 0] - 160), [30, 30], atol=0.75)
    np.testing.assert_allclose(g[:, 1], [120, 120], atol=1e-9)


def test_three_d_outputs_and_base_frame():
    s = make_scene(radius=40.0, center=(160.0, 120.0))
    calyx = box_at(160, 96, 6)
    t = rigid_transform(np.eye(3), [100.0, 0.0, 0.0])
    pose = calyx_pose(s.box, calyx, depth=s.depth, camera=s.camera, cam_to_base=t)
    g_cam = np.array(pose.grasp_cam_mm)
    assert np.allclose(g_cam[:, 2], g_cam[0, 2]) and abs(g_cam[0, 2] - s.depth_center_mm) < 3
    # grasp points lie about one radius (40 mm) either side of the centre
    np.testing.assert_allclose(np.abs(g_cam[:, 0] - g_cam.mean(0)[0]), [40, 40], rtol=0.03)
    np.testing.assert_allclose(np.array(pose.grasp_base_mm), g_cam + [100, 0, 0], atol=1e-9)
    v = np.array(pose.vector_cam_mm)  # calyx sits on the near surface, above the centre
    assert v[1] > 0 and v[2] > 0
    fixed = calyx_pose(s.box, calyx, camera=s.camera, fruit_depth_mm=500.0)
    assert np.allclose(np.array(fixed.grasp_cam_mm)[:, 2], 500.0) and fixed.vector_cam_mm is None


def test_bad_input():
    same = calyx_pose(box_at(50, 50, 20), box_at(50, 50, 3))
    assert not same.valid and "undefined" in same.reason and same.angle_deg is None
    assert "empty" in calyx_pose([5, 5, 5, 30], box_at(5, 5, 2)).reason
    assert "finite" in calyx_pose([0, 0, np.nan, 1], box_at(5, 5, 2)).reason
    s = make_scene()
    no_cam = calyx_pose(s.box, box_at(160, 100, 4), depth=s.depth)
    assert no_cam.valid and no_cam.grasp_cam_mm is None and "intrinsics" in no_cam.reason
    holes = calyx_pose(s.box, box_at(160, 100, 4), depth=np.zeros_like(s.depth), camera=s.camera)
    assert holes.grasp_cam_mm is None and "no valid depth" in holes.reason


def test_matcher_is_optimal_and_one_to_one():
    fruits = [box_at(100, 100, 40), box_at(160, 100, 40), box_at(400, 400, 20)]
    # calyx 0 sits inside both fruit boxes and nearer fruit 1's centre; calyx 1 can only belong
    # to fruit 1. Nearest-first per calyx would give fruit 1 calyx 0 and leave calyx 1 unpaired;
    # the optimal assignment pairs 0↔0 and 1↔1. Calyx 2 is far from every fruit.
    calyces = [box_at(135, 100, 4), box_at(170, 90, 4), box_at(600, 50, 4)]
    assert match_calyces(fruits, calyces) == [(0, 0), (1, 1)]
    assert match_calyces(fruits, []) == [] and match_calyces([], calyces) == []
    # nearest outside the box is accepted within max_gap of the radius
    assert match_calyces([box_at(100, 100, 20)], [box_at(100, 126, 3)]) == [(0, 0)]
    assert match_calyces([box_at(100, 100, 20)], [box_at(100, 140, 3)]) == []
