"""The orchard simulator: ground-truth consistency, geometry, reproducibility, errors, robot."""

from __future__ import annotations

import json
import pickle
from dataclasses import replace

import cv2
import numpy as np
import pytest

pytest.importorskip("pybullet")

from fruitnet.active.sim import (  # noqa: E402
    CameraPose,
    OrchardSim,
    SceneConfig,
    SimConfig,
    make_scene,
)
from fruitnet.active.sim.camera import (  # noqa: E402
    linearize_depth,
    sphere_area,
    sphere_boxes,
    sphere_mask,
)


@pytest.fixture(scope="module")
def sim():
    with OrchardSim(SimConfig(image_size=160)) as s:
        s.reset(3)
        yield s


def bare_scene(centers, diameters_mm, leaves=(), seed: int = 0):
    """A procedural scene stripped to the given fruits and leaves (centre, length, width mm).

    Leaves face the camera (normal along world -y) like a sheet hanging in front of a fruit.
    """
    base = make_scene(SceneConfig(), seed)
    n = len(centers)
    leaves = list(leaves)
    return replace(
        base,
        fruit_centers=np.asarray(centers, np.float64).reshape(n, 3),
        fruit_radii=np.asarray(diameters_mm, np.float64) / 2000.0,
        fruit_rgba=np.tile([0.8, 0.1, 0.1, 1.0], (n, 1)),
        fruit_skin_index=np.zeros(n, np.int64),
        fruit_colours=["red"] * n,
        fruit_clusters=np.arange(n),
        fruit_spin=np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)),
        leaf_centers=np.array([c for c, _, _ in leaves], np.float64).reshape(-1, 3),
        leaf_axes=np.tile([[[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]], (len(leaves), 1, 1)),
        leaf_sizes=np.array([[a / 1000, b / 1000] for _, a, b in leaves]).reshape(-1, 2),
        leaf_cell=np.zeros(len(leaves), np.int64),
        branch_from=np.zeros((0, 3)),
        branch_to=np.zeros((0, 3)),
        branch_radius=np.zeros(0),
    )


def front_pose(target, distance_m=0.3):
    target = np.asarray(target, np.float64)
    return CameraPose(position=target + [0.0, -distance_m, 0.0], look_at=target)


# ------------------------------------------------------------------ frame contents
def test_frame_fields_are_consistent(sim):
    rng = np.random.default_rng(0)
    for target in range(min(4, sim.num_fruits)):
        frame = sim.render(sim.start_pose(target, rng))
        k, h, w = frame.visible_masks.shape
        assert (h, w) == (160, 160) and frame.rgb.shape == (160, 160, 3)
        assert frame.rgb.dtype == np.uint8 and frame.depth.dtype == np.float32
        assert target in frame.fruit_ids.tolist()
        assert frame.amodal_masks.shape == (k, h, w)
        assert not (frame.visible_masks & ~frame.amodal_masks).any()  # visible ⊆ amodal
        vis = frame.visible_masks.sum((1, 2))
        amo = frame.amodal_masks.sum((1, 2))
        assert (amo > 0).all()  # listed fruits touch the image
        np.testing.assert_allclose(frame.occlusion, 1 - vis / amo)
        np.testing.assert_allclose(
            frame.visible_fraction, (1 - frame.occlusion) * (1 - frame.truncation), atol=1e-12
        )
        # a visible fruit pixel back-projects (K, depth) onto the fruit's sphere
        for row in range(k):
            m = frame.visible_masks[row]
            if m.any():
                vs, us = np.nonzero(m)
                points = frame.intrinsics.pixel_to_camera(np.stack([us, vs], 1), frame.depth[m])
                dist = np.linalg.norm(points - frame.centers_camera_mm[row], axis=1)
                r = frame.diameters_mm[row] / 2
                assert np.abs(dist - r).max() < 2.0  # the tessellated sphere is inscribed
                x1, y1, x2, y2 = frame.boxes[row]
                ys, xs = np.nonzero(m)
                assert (x1, y1, x2, y2) == (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
            else:
                assert np.isnan(frame.boxes[row]).all()
    assert frame.index_of(-5) is None


def test_scene_has_occlusion_mix():
    occ = []
    with OrchardSim(SimConfig(image_size=64)) as s:
        for seed in range(5):
            s.reset(seed)
            rng = np.random.default_rng(seed)
            for t in range(s.num_fruits):
                occ.append(s.render(s.start_pose(t, rng), targets=[t], amodal=False).occlusion[0])
    occ = np.array(occ)
    assert 0.2 < (occ > 0.4).mean() < 0.8
    assert (occ < 0.15).mean() > 0.1


def test_unoccluded_fruit_geometry():
    centre = np.array([0.0, 0.0, 1.3])
    with OrchardSim(SimConfig(image_size=320)) as s:
        s.load(bare_scene([centre], [70.0]))
        eye = centre + [0.03, -0.3, -0.02]  # looking straight ahead (+y), fruit up-left
        pose = CameraPose(position=eye, look_at=eye + [0.0, 1.0, 0.0])
        frame = s.render(pose)
        intr = s.intrinsics()
    assert frame.fruit_ids.tolist() == [0]
    assert frame.occlusion[0] < 0.03 and frame.truncation[0] == 0.0
    uv = intr.camera_to_pixel(frame.centers_camera_mm[0])
    vs, us = np.nonzero(frame.amodal_masks[0])
    assert np.hypot(us.mean() - uv[0], vs.mean() - uv[1]) <= 1.0
    vs, us = np.nonzero(frame.visible_masks[0])
    assert np.hypot(us.mean() - uv[0], vs.mean() - uv[1]) <= 1.0  # the render agrees with K
    u, v = np.round(uv).astype(int)
    z, r = frame.centers_camera_mm[0, 2], 35.0
    assert abs(frame.depth[v, u] - (z - r)) <= 2.0
    assert frame.diameters_mm[0] == pytest.approx(70.0)
    np.testing.assert_allclose(frame.centers_camera_mm[0], [-30.0, -20.0, 300.0], atol=1e-9)
    # nothing else in view: background depth 0, except the odd rim pixel of the tessellated
    # sphere whose facets straddle the exact outline (the masks are clipped to it)
    rim = cv2.dilate(frame.visible_masks[0].astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    extra = (frame.depth > 0) & ~frame.visible_masks[0]
    assert not (extra & ~rim).any() and extra.sum() < 0.01 * frame.visible_masks[0].sum()


def test_leaf_in_front_occludes_and_moving_sideways_clears():
    centre = np.array([0.0, 0.0, 1.3])
    leaf = (centre + [0.0, -0.08, 0.0], 80.0, 70.0)  # 8 cm in front, larger than the fruit
    with OrchardSim(SimConfig(image_size=160)) as s:
        s.load(bare_scene([centre], [70.0], leaves=[leaf]))
        base = front_pose(centre)
        straight = s.render(base, targets=[0])
        side = s.render(s.offset_pose(base, [120.0, 0.0, 0.0]), targets=[0])
    assert straight.occlusion[0] > 0.8
    assert side.occlusion[0] < straight.occlusion[0] - 0.4


def test_fruit_on_fruit_occlusion():
    front, back = np.array([0.0, -0.04, 1.3]), np.array([0.0, 0.04, 1.3])
    with OrchardSim(SimConfig(image_size=160)) as s:
        s.load(bare_scene([front, back], [70.0, 90.0]))
        frame = s.render(front_pose(front))
    f, b = frame.index_of(0), frame.index_of(1)
    assert frame.occlusion[f] < 0.03
    assert frame.occlusion[b] > 0.4
    assert not (frame.visible_masks[f] & frame.visible_masks[b]).any()
    # the hidden part of the back fruit is exactly the part under the front one
    hidden = frame.amodal_masks[b] & ~frame.visible_masks[b]
    assert (hidden & frame.visible_masks[f]).sum() >= 0.97 * hidden.sum()


def test_truncation_and_targets_outside():
    centre = np.array([0.0, 0.0, 1.3])
    with OrchardSim(SimConfig(image_size=160)) as s:
        s.load(bare_scene([centre, centre + [0.0, 0.0, 1.0]], [70.0, 70.0]))
        intr = s.intrinsics()
        half_fov = np.arctan(intr.cx / intr.fx)
        pose = CameraPose(
            position=centre + [0.3 * np.tan(half_fov) + 0.0, -0.3, 0.0],
            look_at=centre + [0.3 * np.tan(half_fov), 0.0, 0.0],
        )
        frame = s.render(pose, targets=[1, 0])
    assert frame.fruit_ids.tolist() == [1, 0]
    assert frame.truncation[1] == pytest.approx(0.5, abs=0.03)  # centre on the left edge
    assert frame.occlusion[1] < 0.03
    assert frame.visible_fraction[1] == pytest.approx(0.5, abs=0.03)
    assert frame.amodal_boxes[1][0] == 0
    assert frame.visible_masks[0].sum() == 0 and frame.truncation[0] == 1.0
    assert frame.occlusion[0] == 1.0 and frame.visible_fraction[0] == 0.0
    assert np.isnan(frame.boxes[0]).all()


def test_amodal_flag_and_small_size(sim):
    pose = sim.start_pose(0, np.random.default_rng(1))
    a = sim.render(pose, size=64)
    b = sim.render(pose, size=64, amodal=False)
    assert b.amodal_masks is None and a.rgb.shape == (64, 64, 3)
    np.testing.assert_array_equal(a.visible_masks, b.visible_masks)
    np.testing.assert_array_equal(a.occlusion, b.occlusion)
    assert sim.intrinsics(64).width == 64 and sim.intrinsics().width == 160


# ------------------------------------------------------------------ geometry helpers
def test_sphere_helpers_match_brute_force():
    with OrchardSim(SimConfig(image_size=120)) as s:
        intr = s.intrinsics()
    rng = np.random.default_rng(0)
    for _ in range(20):
        c = np.array([*rng.uniform(-150, 150, 2), rng.uniform(150, 600)])
        r = rng.uniform(20, 60)
        box = tuple(sphere_boxes(c, [r], intr)[0])
        wide = (box[0] - 5, box[1] - 5, box[2] + 5, box[3] + 5)
        mask = sphere_mask(c, r, intr, wide)
        ys, xs = np.nonzero(mask)
        assert xs.min() + wide[0] >= box[0] and xs.max() + wide[0] < box[2]
        assert ys.min() + wide[1] >= box[1] and ys.max() + wide[1] < box[3]
        assert mask.sum() == pytest.approx(sphere_area(c, [r], intr)[0], rel=0.03)


def test_linearize_depth_inverts_the_buffer():
    near, far = 0.02, 4.0
    z = np.array([0.05, 0.3, 1.0, 3.9])
    d = (far - far * near / z) / (far - near)
    np.testing.assert_allclose(linearize_depth(d, near, far), z * 1000, rtol=1e-6)
    assert linearize_depth(np.array([1.0]), near, far)[0] == 0.0


# ------------------------------------------------------------------ poses
def test_start_and_offset_pose(sim):
    rng = np.random.default_rng(5)
    target = sim.fruits[1]
    pose = sim.start_pose(1, rng)
    np.testing.assert_allclose(pose.look_at, target.center_world)
    assert 250.0 <= pose.distance_mm <= 350.0
    assert pose.position[1] < target.center_world[1]  # the robot's side of the canopy
    moved = sim.offset_pose(pose, [30.0, -20.0, 10.0])
    np.testing.assert_allclose(pose.world_to_camera_mm(moved.position), [30.0, -20.0, 10.0])
    np.testing.assert_allclose(moved.look_at, pose.look_at)
    centre_cam = moved.world_to_camera_mm(target.center_world)
    np.testing.assert_allclose(centre_cam[:2], 0.0, atol=1e-9)  # still aimed at the target


# ------------------------------------------------------------------ reproducibility
def test_same_seed_same_frames_and_clients_coexist(sim):
    pose = sim.start_pose(0, np.random.default_rng(2))
    ref = sim.render(pose)
    with OrchardSim(SimConfig(image_size=160)) as other:
        other.reset(3)
        with OrchardSim(SimConfig(image_size=160)) as third:
            third.reset(4)
            third.render(pose)
            again = other.render(pose)
        different = OrchardSim(SimConfig(image_size=160))
        different.reset(4)
        diff_frame = different.render(pose)
        different.close()
    np.testing.assert_array_equal(ref.rgb, again.rgb)
    np.testing.assert_array_equal(ref.depth, again.depth)
    np.testing.assert_array_equal(ref.visible_masks, again.visible_masks)
    np.testing.assert_array_equal(ref.amodal_masks, again.amodal_masks)
    assert not np.array_equal(ref.rgb, diff_frame.rgb)
    a, b = make_scene(SceneConfig(), 3), make_scene(SceneConfig(), 4)
    assert a.fruit_centers.shape != b.fruit_centers.shape or not np.allclose(
        a.fruit_centers, b.fruit_centers
    )


def test_culling_is_exact(sim):
    rng = np.random.default_rng(7)
    poses = [sim.start_pose(t, rng) for t in range(min(3, sim.num_fruits))]
    with OrchardSim(SimConfig(image_size=160, cull=False)) as plain:
        plain.reset(3)
        for pose in poses:
            a, b = sim.render(pose), plain.render(pose)
            np.testing.assert_array_equal(a.rgb, b.rgb)
            np.testing.assert_array_equal(a.depth, b.depth)
            np.testing.assert_array_equal(a.visible_masks, b.visible_masks)


def test_pickle_rebuilds_the_scene(sim):
    pose = sim.start_pose(0, np.random.default_rng(3))
    copy = pickle.loads(pickle.dumps(sim))
    try:
        np.testing.assert_array_equal(copy.render(pose).rgb, sim.render(pose).rgb)
    finally:
        copy.close()


def test_config_round_trip():
    cfg = SimConfig(image_size=96, robot=True, robot_base_m=(0.0, -0.8, 1.0))
    cfg.scene = SceneConfig(n_clusters=(2, 3), colour_weights={"red": 1.0})
    back = SimConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert back == cfg
    with pytest.raises(ValueError, match="unknown keys"):
        SimConfig.from_dict({"image_sise": 3})
    with pytest.raises(ValueError, match="unknown fruit colours"):
        SceneConfig(colour_weights={"purple": 1.0})


# ------------------------------------------------------------------ errors
def test_clear_errors(sim):
    n = sim.num_fruits
    with pytest.raises(IndexError, match=f"0..{n - 1}"):
        sim.start_pose(n, np.random.default_rng(0))
    with pytest.raises(IndexError, match="out of range"):
        sim.render(sim.start_pose(0, np.random.default_rng(0)), targets=[-1])
    with pytest.raises(ValueError, match="16, 4096"):
        sim.render(sim.start_pose(0, np.random.default_rng(0)), size=8)
    with pytest.raises(ValueError, match="16, 4096"):
        sim.intrinsics(100.5)
    with pytest.raises(ValueError, match="3 finite numbers"):
        sim.offset_pose(sim.start_pose(0, np.random.default_rng(0)), [1.0, 2.0])
    with pytest.raises(ValueError, match="coincide"):
        CameraPose(position=[0, 0, 1], look_at=[0, 0, 1])
    with pytest.raises(ValueError, match="image_size"):
        SimConfig(image_size=0)
    fresh = OrchardSim(SimConfig(image_size=32))
    with pytest.raises(RuntimeError, match="reset"):
        _ = fresh.fruits
    fresh.close()
    with pytest.raises(RuntimeError, match="close"):
        fresh.reset(0)


def test_fruits_ground_truth(sim):
    fruits = sim.fruits
    assert [f.index for f in fruits] == list(range(sim.num_fruits))
    assert all(55.0 <= f.diameter_mm <= 90.0 for f in fruits)
    assert {f.colour for f in fruits} <= {"red", "yellow", "green", "mixed"}
    clusters = [f.cluster for f in fruits]
    for i, a in enumerate(fruits):  # fruits never interpenetrate; cluster mates touch
        for b in fruits[i + 1 :]:
            gap = np.linalg.norm(a.center_world - b.center_world) * 1000
            assert gap >= (a.diameter_mm + b.diameter_mm) / 2 - 1e-6
    for c in set(clusters):
        members = [f for f in fruits if f.cluster == c]
        for a in members[1:]:
            gaps = [
                np.linalg.norm(a.center_world - b.center_world) * 1000
                - (a.diameter_mm + b.diameter_mm) / 2
                for b in members
                if b is not a
            ]
            assert min(gaps) < 1.0


# ------------------------------------------------------------------ robot
def test_robot_reachability():
    offsets = [(x, y, z) for x in (-250, 0, 250) for y in (-250, 0, 250) for z in (-150, 150)]
    with OrchardSim(SimConfig(image_size=64, robot=True)) as s:
        s.reset(1)
        assert s.render(s.start_pose(0, np.random.default_rng(0))).rgb.shape == (64, 64, 3)
        pose = s.start_pose(0, np.random.default_rng(0))
        assert pose.robot_base is not None  # the base parked behind this approach
        assert s.reachable(pose)
        assert s.reachable(s.offset_pose(pose, [30.0, -30.0, 30.0]))
        assert not s.reachable(s.offset_pose(pose, [0.0, 0.0, -2000.0]))
        first = [s.reachable(s.offset_pose(pose, o)) for o in offsets]
        assert any(first) and not all(first)  # the arm's reach, not a constant
        # another approach (its own base) in between does not change this one's answers
        other = s.start_pose(3, np.random.default_rng(1))
        assert s.reachable(other)
        assert [s.reachable(s.offset_pose(pose, o)) for o in offsets] == first
        copy = CameraPose.from_dict(json.loads(json.dumps(pose.to_dict())))
        np.testing.assert_array_equal(copy.robot_base, pose.robot_base)
    with OrchardSim(SimConfig(image_size=64)) as s:
        s.reset(1)
        assert s.reachable(s.offset_pose(s.start_pose(0, np.random.default_rng(0)), [0, 0, -2000]))


@pytest.mark.slow
def test_occlusion_statistics_over_many_scenes():
    """Half of the start views are occluded (> 0.4) and a grid view is usually much better."""
    occluded, gains = [], []
    offsets = [(x, y, z) for x in (-60, 0, 60) for y in (-60, 0, 60) for z in (-30, 0, 30)]
    with OrchardSim(SimConfig(image_size=96)) as s:
        for seed in range(40):
            s.reset(seed)
            rng = np.random.default_rng(seed)
            target = int(rng.integers(s.num_fruits))
            start = s.start_pose(target, rng)
            first = s.render(start, targets=[target], amodal=False)
            occluded.append(first.occlusion[0] > 0.4)
            if occluded[-1]:
                best = max(
                    s.render(
                        s.offset_pose(start, o), targets=[target], amodal=False
                    ).visible_fraction[0]
                    for o in offsets
                )
                gains.append(best - first.visible_fraction[0])
    assert 0.3 < np.mean(occluded) < 0.7
    assert np.mean(gains) > 0.2
