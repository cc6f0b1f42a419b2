"""Episodes: target choice by the trigger rule, clipped and refused moves, stop rule, move limit."""

from __future__ import annotations

import numpy as np
import pytest

from fruitnet.active.env import ActiveEnv, EnvConfig, derive_seed, make_episode
from fruitnet.active.perception import GroundTruthPerception, Observation
from fruitnet.harvest.perception import PerceptionParams


def obs(conf, occ, vf=None):
    return Observation(conf, occ, conf if vf is None else vf)


def test_trigger_and_stop_rules_follow_the_perception_params():
    cfg = EnvConfig()
    assert cfg.triggers(obs(0.59, 0.0)) and cfg.triggers(obs(0.9, 0.41))
    assert not cfg.triggers(obs(0.6, 0.4))
    assert cfg.satisfied(obs(0.8, 0.4)) and not cfg.satisfied(obs(0.79, 0.0))
    assert not cfg.satisfied(obs(0.95, 0.45))  # confident but still occluded
    assert EnvConfig(stop_needs_occlusion=False).satisfied(obs(0.95, 0.45))  # the seed's rule
    strict = EnvConfig(params=PerceptionParams(0.7, 0.2, 0.9))
    assert strict.triggers(obs(0.65, 0.1)) and strict.triggers(obs(0.8, 0.3))
    assert not strict.satisfied(obs(0.85, 0.1)) and strict.satisfied(obs(0.9, 0.2))
    with pytest.raises(ValueError, match="max_moves"):
        EnvConfig(max_moves=-1)


def test_start_rule_trigger_or_anything_short_of_the_stop_rule():
    seed, loop = EnvConfig(), EnvConfig(start="unsatisfied")
    cases = [(obs(0.5, 0.5), True, True), (obs(0.7, 0.3), False, True),
             (obs(0.9, 0.45), True, True), (obs(0.85, 0.15), False, False)]  # fmt: skip
    for o, trig, short in cases:
        assert seed.starts(o) == trig and loop.starts(o) == short
    with pytest.raises(ValueError, match="start must be one of"):
        EnvConfig(start="any")


def test_unsatisfied_starts_include_views_the_trigger_rule_never_starts_from(fake_sim_class):
    perception, cfg = GroundTruthPerception(), EnvConfig(start="unsatisfied")
    starts = [make_episode(fake_sim_class(), perception, 5, i, cfg)[2] for i in range(12)]
    assert all(not cfg.satisfied(s) for s in starts)
    assert any(not cfg.triggers(s) for s in starts)  # e.g. visible 0.6-0.8


def test_episodes_trigger_exploration_and_are_reproducible(fake_sim_class):
    perception = GroundTruthPerception()
    cfg = EnvConfig()
    a, b = fake_sim_class(), fake_sim_class()
    eps = []
    for i in range(6):
        ep, frame, start = make_episode(a, perception, 3, i, cfg)
        assert cfg.triggers(start) and start.visible_fraction >= cfg.min_start_visible
        assert frame.index_of(ep.target) is not None and a.seed == ep.scene_seed
        again, _, start_again = make_episode(b, perception, 3, i, cfg)
        assert (again.scene_seed, again.target) == (ep.scene_seed, ep.target)
        np.testing.assert_array_equal(again.start_pose.position, ep.start_pose.position)
        assert start_again.visible_fraction == start.visible_fraction
        eps.append(ep)
    assert len({e.scene_seed for e in eps}) == 6
    other, _, _ = make_episode(a, perception, 3, 0, cfg, stream="collect")
    assert other.scene_seed != eps[0].scene_seed  # grid data never reuses evaluation scenes
    assert derive_seed(1, 2) == derive_seed(1, 2) != derive_seed(2, 1)


def test_no_triggering_target_is_an_error_naming_the_fix(fake_sim_class):
    cfg = EnvConfig(params=PerceptionParams(0.0, 1.0, 0.8), scene_tries=2)  # nothing triggers
    with pytest.raises(ValueError, match="no fruit whose start view triggers"):
        make_episode(fake_sim_class(), GroundTruthPerception(), 0, 0, cfg)


def test_moves_are_clipped_in_the_approach_frame_and_measured(fake_sim):
    env = ActiveEnv(fake_sim, GroundTruthPerception(), EnvConfig(max_moves=6))
    ep, _, _ = make_episode(fake_sim, env.perception, 0, 0, env.config)
    env.reset(ep)
    assert env.moves == 0 and env.views_rendered == 1 and not env.done
    env.step([100.0, -50.0, 5.0])
    np.testing.assert_allclose(env.offset, [30, -30, 5])
    assert env.moves == 1 and env.path_mm == pytest.approx(np.sqrt(30**2 + 30**2 + 5**2))
    # approach frame: x = world x, y = -world z, z = world y for the fake's start poses
    pose = env.pose_at(env.offset)
    np.testing.assert_allclose(pose.position - ep.start_pose.position, [0.03, 0.005, 0.03])
    np.testing.assert_allclose(pose.look_at, ep.start_pose.look_at)
    assert env.obs.visible_fraction == pytest.approx(
        fake_sim.render(pose, targets=[ep.target]).visible_fraction[0]
    )
    with pytest.raises(ValueError, match="finite"):
        env.step([np.nan, 0, 0])
    env.step([30.0, 0.0, 30.0])  # the workspace ends at x = 60, z = 30
    env.step([30.0, 0.0, 30.0])
    np.testing.assert_allclose(env.offset, [60, -30, 30])
    assert env.moves == 3 and env.path_mm == pytest.approx(np.sqrt(1825) + np.sqrt(1525))


def test_refused_moves_count_but_leave_the_camera(fake_sim_class):
    sim = fake_sim_class(forbidden=lambda pose: pose.position[2] > 1.02)  # no higher than 20 mm
    env = ActiveEnv(sim, GroundTruthPerception(), EnvConfig(max_moves=3))
    ep, _, _ = make_episode(sim, env.perception, 0, 0, env.config)
    env.reset(ep)
    before = env.obs
    env.step([0.0, -30.0, 0.0])  # image up = world up by 30 mm: refused
    assert env.moves == 1 and env.refused == 1 and env.path_mm == 0
    assert not env.offset.any() and env.obs is before and env.views_rendered == 1
    env.step([0.0, 30.0, 0.0])
    env.step([0.0, 30.0, 0.0])
    assert env.moves == 3 and env.refused == 1 and env.done
    assert env.offset.tolist() == [0, 60, 0] and env.path_mm == pytest.approx(60)
    with pytest.raises(RuntimeError, match="over"):
        env.step([0, 0, 0])
    result = env.result("test").to_dict()
    assert result["offsets_mm"] == [[0, 0, 0], [0, 0, 0], [0, 30, 0], [0, 60, 0]]
    assert result["moves"] == 3 and result["refused"] == 1


def test_reaching_the_clear_view_stops_with_success(fake_sim):
    env = ActiveEnv(fake_sim, GroundTruthPerception(), EnvConfig(max_moves=6))
    ep, _, _ = make_episode(fake_sim, env.perception, 1, 0, env.config)
    env.reset(ep)
    clear = ep.start_pose.world_to_camera_mm(fake_sim.clear_point(ep.target))
    while not env.done:
        env.step(clear - env.offset)
    assert env.success and env.moves <= 3
    assert env.obs.visible_fraction >= 0.8 and env.obs.occlusion <= 0.4
    result = env.result("walk")
    assert (
        result.visibility_gain
        == pytest.approx(env.obs.visible_fraction - result.start.visible_fraction)
        and result.visibility_gain > 0
    )


def test_probes_count_renders_and_skip_unreachable_views(fake_sim_class):
    sim = fake_sim_class(forbidden=lambda pose: pose.position[0] > 0.04)
    env = ActiveEnv(sim, GroundTruthPerception(), EnvConfig())
    ep, _, _ = make_episode(sim, env.perception, 0, 1, env.config)
    env.reset(ep)
    x0 = ep.start_pose.position[0]
    out = env.probe([[0, 0, 0], [30, 0, 0], [-30, 0, 0]])
    expect_none = [x0 + d > 0.04 for d in (0.0, 0.03, -0.03)]
    assert [o is None for o in out] == expect_none
    assert env.probe_views == 3 - sum(expect_none)
    assert env.views_rendered == 1 + env.probe_views and env.moves == 0
    assert all(o.size == env.config.probe_size for o in out if o is not None)
