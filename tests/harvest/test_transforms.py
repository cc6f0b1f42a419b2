"""Rigid transforms and hand-eye chains."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fruitnet.harvest.transforms import HandEye, apply_transform, invert_transform, rigid_transform


def _random_transform(seed):
    rng = np.random.default_rng(seed)
    return rigid_transform(Rotation.random(random_state=seed).as_matrix(), rng.normal(0, 300, 3))


def test_pixel_camera_base_round_trip_exact(camera):
    t_ee_cam, t_base_ee = _random_transform(1), _random_transform(2)
    hand = HandEye("eye_in_hand", cam_to_ee=t_ee_cam)
    uv = np.array([[10.5, 20.25], [160.0, 120.0], [300.0, 230.0]])
    z = np.array([400.0, 650.0, 1200.0])
    base = hand.to_base(camera.pixel_to_camera(uv, z), ee_pose=t_base_ee)
    manual = (t_base_ee @ t_ee_cam @ np.c_[camera.pixel_to_camera(uv, z), np.ones(3)].T).T[:, :3]
    np.testing.assert_allclose(base, manual, atol=1e-9)
    back_cam = apply_transform(invert_transform(hand.camera_to_base(t_base_ee)), base)
    np.testing.assert_allclose(camera.camera_to_pixel(back_cam), uv, atol=1e-9)
    np.testing.assert_allclose(back_cam[:, 2], z, atol=1e-9)


def test_eye_to_hand_and_incomplete_chain():
    t = _random_transform(3)
    fixed = HandEye("eye_to_hand", cam_to_base=t)
    p = np.array([1.0, 2.0, 3.0])
    np.testing.assert_allclose(fixed.to_base(p), t[:3, :3] @ p + t[:3, 3])
    assert HandEye("eye_in_hand", cam_to_ee=t).to_base(p) is None  # no end-effector pose


def test_invert_and_validation():
    t = _random_transform(4)
    np.testing.assert_allclose(invert_transform(t) @ t, np.eye(4), atol=1e-12)
    with pytest.raises(ValueError, match="orthonormal"):
        rigid_transform(np.diag([1.0, 1.0, 2.0]))
    with pytest.raises(ValueError, match="cam_to_ee"):
        HandEye("eye_in_hand")
    with pytest.raises(ValueError, match="4x4"):
        apply_transform(np.eye(3), np.zeros(3))
