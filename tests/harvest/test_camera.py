"""Intrinsics loading, pixel ↔ camera round trips and robust box depth."""

import json

import numpy as np
import pytest

from fruitnet.harvest.camera import Intrinsics, box_centre_depth, robust_depth


def test_from_file_accepts_camera_json_yaml_and_gt(tmp_path):
    cam = {
        "fx": 500.0,
        "fy": 510.0,
        "cx": 319.5,
        "cy": 239.5,
        "width": 640,
        "height": 480,
        "dist": [0.0] * 5,
    }
    (tmp_path / "camera.json").write_text(json.dumps(cam))
    a = Intrinsics.from_file(tmp_path / "camera.json")
    assert (a.fx, a.fy, a.cx, a.cy, a.width, a.height) == (500, 510, 319.5, 239.5, 640, 480)
    assert not a.has_distortion
    (tmp_path / "cam.yaml").write_text(
        "K: [[400, 0, 100], [0, 401, 80], [0, 0, 1]]\ndist_coeffs: [0.1, 0, 0, 0, 0]\n"
    )
    b = Intrinsics.from_file(tmp_path / "cam.yaml")
    assert (b.fx, b.fy, b.cx, b.cy) == (400, 401, 100, 80) and b.has_distortion
    gt = {"width": 320, "height": 240, "camera": {"fx": 300, "fy": 300, "cx": 1, "cy": 2}}
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    c = Intrinsics.from_file(tmp_path / "gt.json")
    assert (c.fx, c.width, c.height) == (300, 320, 240)


def test_from_file_errors_name_the_problem(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.json"):
        Intrinsics.from_file(tmp_path / "nope.json")
    (tmp_path / "bad.json").write_text(json.dumps({"fx": 1, "fy": 1, "cx": 0}))
    with pytest.raises(ValueError, match="'cy'"):
        Intrinsics.from_file(tmp_path / "bad.json")


def test_pixel_camera_round_trip_exact(camera):
    rng = np.random.default_rng(0)
    uv = rng.uniform(0, 320, (50, 2))
    z = rng.uniform(200, 2000, 50)
    xyz = camera.pixel_to_camera(uv, z)
    np.testing.assert_allclose(xyz[:, 2], z)
    np.testing.assert_allclose(xyz[:, 0], (uv[:, 0] - camera.cx) / camera.fx * z, rtol=1e-12)
    np.testing.assert_allclose(camera.camera_to_pixel(xyz), uv, atol=1e-9)


def test_distorted_round_trip_matches_opencv():
    import cv2

    cam = Intrinsics(600, 600, 320, 240, 640, 480, dist=[-0.2, 0.05, 0.001, -0.002, 0.0])
    rng = np.random.default_rng(1)
    xyz = np.column_stack([rng.uniform(-200, 200, (30, 2)), rng.uniform(500, 900, 30)])
    uv = cam.camera_to_pixel(xyz)
    ref, _ = cv2.projectPoints(xyz, np.zeros(3), np.zeros(3), cam.matrix, cam.dist)
    np.testing.assert_allclose(uv, ref.reshape(-1, 2), atol=1e-9)
    back = cam.pixel_to_camera(uv, xyz[:, 2])
    np.testing.assert_allclose(back, xyz, atol=1e-6)
    # distortion is actually applied: ignoring it would move points by pixels
    assert np.abs(uv - Intrinsics(600, 600, 320, 240).camera_to_pixel(xyz)).max() > 1


def test_robust_depth_ignores_holes_and_nan():
    depth = np.full((100, 100), 800.0)
    depth[40:60, 40:60] = 500.0
    depth[45:50, 40:60] = 0.0
    depth[50:52, 40:60] = np.nan
    assert robust_depth(depth, [30, 30, 70, 70]) == 500.0
    assert robust_depth(np.zeros((100, 100), np.uint16), [30, 30, 70, 70]) is None
    assert robust_depth(depth, [200, 200, 300, 300]) is None
    assert robust_depth(depth, [np.nan, 0, 10, 10]) is None


def test_box_centre_depth_adds_the_radius(scene):
    # sphere surface seen in the box centre is ~R in front of the centre
    z = box_centre_depth(scene.depth, scene.box, scene.camera.focal)
    surface = robust_depth(scene.depth, scene.box)
    assert surface < scene.depth_center_mm - 0.8 * scene.diameter_mm / 2
    assert abs(z - scene.depth_center_mm) < 0.01 * scene.depth_center_mm
