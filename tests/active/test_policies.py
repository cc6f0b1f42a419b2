"""The policies on the analytic fake simulator: what each does, what it costs."""

from __future__ import annotations

import numpy as np
import pytest

from fruitnet.active.env import ActiveEnv, EnvConfig, make_episode
from fruitnet.active.grid import ViewGrid, best_view, neighbour_directions
from fruitnet.active.perception import GroundTruthPerception
from fruitnet.active.policies import (
    GreedyPolicy,
    LearnedPolicy,
    OraclePolicy,
    RandomPolicy,
    ScanPolicy,
    StayPolicy,
    approach_from_camera,
    make_policy,
    run_episode,
)


@pytest.fixture
def setup(fake_sim):
    env = ActiveEnv(fake_sim, GroundTruthPerception(), EnvConfig(max_moves=6))
    ep, _, _ = make_episode(fake_sim, env.perception, 0, 2, env.config)
    return env, ep


def play(env, policy, ep, seed=0):
    run_episode(env, policy, ep, np.random.default_rng(seed))
    return env.result(policy.name)


def test_stay_makes_no_move(setup):
    env, ep = setup
    r = play(env, StayPolicy(), ep)
    assert r.moves == 0 and r.path_mm == 0 and r.visibility_gain == 0 and not r.success
    assert r.views_rendered == 1 and r.probe_views == 0


def test_oracle_goes_to_the_grid_best_in_at_most_three_moves(setup, fake_sim):
    env, ep = setup
    r = play(env, OraclePolicy(), ep)
    assert r.probe_views == 75 and r.moves <= 3
    grid = ViewGrid()
    truth = [fake_sim.render(env.pose_at(o), size=160, targets=[ep.target]).visible_fraction[0]
             for o in grid.offsets]  # fmt: skip
    best = grid.offsets[best_view(truth, grid)]
    if not r.success:  # it stops early only on success; otherwise it ends at the grid's best
        np.testing.assert_allclose(r.offsets_mm[-1], best)
    assert r.final.visible_fraction >= max(truth) - 0.02 or r.success
    assert r.success  # the fake's clear view lies within ±60/±30 mm plus the start's jitter


def test_greedy_probes_its_neighbours_and_climbs(setup):
    env, ep = setup
    env.config.workspace_mm = None
    r = play(env, GreedyPolicy(), ep)
    # 26 probes before each move, and 26 more when it stops at a local maximum
    assert r.probe_views in (26 * r.moves, 26 * (r.moves + 1))
    assert r.visibility_gain > 0 and r.moves >= 1
    steps = np.diff(np.array(r.offsets_mm), axis=0)
    assert (np.abs(steps).max(1) == 30).all()
    r6 = play(env, GreedyPolicy(connectivity=6), ep)
    assert r6.probe_views in (6 * r6.moves, 6 * (r6.moves + 1))
    steps = np.diff(np.array(r6.offsets_mm), axis=0)
    assert ((steps != 0).sum(1) == 1).all()  # axis moves only
    # inside the workspace box, neighbours beyond its walls are not rendered
    env.config.workspace_mm = (60.0, 60.0, 30.0)
    rb = play(env, GreedyPolicy(), ep)
    dirs = neighbour_directions(26)
    probed = rb.offsets_mm if not rb.success else rb.offsets_mm[:-1]
    inside = [int((np.abs(np.add(o, dirs)) <= [60, 60, 30]).all(1).sum()) for o in probed]
    assert rb.probe_views == sum(inside) and max(inside) <= 26


def test_random_is_reproducible_per_episode_rng_and_moves_on_the_lattice(setup):
    env, ep = setup
    a, b, c = (play(env, RandomPolicy(), ep, seed) for seed in (5, 5, 6))
    assert a.offsets_mm == b.offsets_mm != c.offsets_mm
    assert (np.abs(np.array(a.offsets_mm)) <= [60, 60, 30]).all()  # walls of the workspace
    env.config.workspace_mm = None
    free = play(env, RandomPolicy(), ep, 5)
    steps = np.diff(np.array(free.offsets_mm), axis=0)
    assert set(np.unique(steps)) <= {-30.0, 0.0, 30.0} and (np.abs(steps).sum(1) > 0).all()


def test_scan_follows_its_waypoints_and_skips_refused_ones(fake_sim_class):
    sim = fake_sim_class(forbidden=lambda pose: pose.position[2] > 1.02)  # nothing 30 mm up
    env = ActiveEnv(sim, GroundTruthPerception(), EnvConfig(max_moves=5))
    ep, _, _ = make_episode(sim, env.perception, 0, 0, env.config)
    env.config.stop_needs_occlusion = True
    env.config.params.stop_confidence = 1.0  # never succeed: see the whole pattern
    r = play(env, ScanPolicy(), ep)
    # ring: (30,0) (30,-30)x (0,-30)x (-30,-30)x (-30,0): the refused ones are skipped and
    # (-30,0), 60 mm away, takes two moves of 30
    assert r.offsets_mm == [[0, 0, 0], [30, 0, 0], [30, 0, 0], [30, 0, 0], [30, 0, 0],
                            [0, 0, 0]]  # fmt: skip
    assert r.moves == 5 and r.refused == 3
    far = ScanPolicy([(60, 0, 0)])
    r = play(env, far, ep)
    assert r.offsets_mm == [[0, 0, 0], [30, 0, 0], [60, 0, 0]] and r.moves == 2


class FixedPredictor:
    """Predicts the same three steps (camera frame) for every frame; records its inputs."""

    def __init__(self, steps):
        self.steps = np.asarray(steps, np.float64)
        self.calls = []

    def predict(self, rgb, box=None):
        self.calls.append((rgb.shape, None if box is None else tuple(box)))
        return self.steps


def test_learned_executes_the_first_predicted_step_in_the_approach_frame(setup):
    env, ep = setup
    env.config.params.stop_confidence = 1.0
    env.config.max_moves = 2
    predictor = FixedPredictor([[30, 0, 0], [99, 99, 99], [99, 99, 99]])
    r = play(env, LearnedPolicy(predictor, plan=1), ep)
    assert len(predictor.calls) == 2 and predictor.calls[0][0] == (64, 64, 3)
    assert predictor.calls[0][1] is not None  # the target's box goes with the frame
    first = np.array(r.offsets_mm[1])
    np.testing.assert_allclose(first, [30, 0, 0], atol=1e-9)
    # the second step is +30 mm along the *current* camera x, rotated into the approach frame
    env.reset(ep)
    env.step([30, 0, 0])
    expect = first + approach_from_camera(env, np.array([30.0, 0, 0]))
    np.testing.assert_allclose(r.offsets_mm[2], np.clip(expect - first, -30, 30) + first, atol=1e-3)
    assert abs(expect[2]) > 0.5  # re-aimed camera: its x axis is not the approach x
    stop = play(env, LearnedPolicy(FixedPredictor(np.zeros((3, 3)))), ep)
    assert stop.moves == 0  # a model that says "stay" stops


def test_learned_follows_its_three_step_plan_before_looking_again(setup):
    env, ep = setup
    env.config.params.stop_confidence = 1.0
    env.config.max_moves = 3
    predictor = FixedPredictor([[30, 0, 0], [0, -30, 0], [0, 0, 1]])  # third step < 3 mm
    r = play(env, LearnedPolicy(predictor), ep)
    # one prediction for the two real steps, a second one after them
    assert len(predictor.calls) == 2 and r.moves == 3
    moves = np.diff(np.asarray(r.offsets_mm, np.float64), axis=0)
    # both steps of the plan are in the start view's frame (= the approach frame): no re-aiming
    np.testing.assert_allclose(moves[0], [30, 0, 0], atol=1e-9)
    np.testing.assert_allclose(moves[1], [0, -30, 0], atol=1e-9)
    with pytest.raises(ValueError, match="plan must be"):
        LearnedPolicy(predictor, plan=0)


def test_make_policy_names_and_errors():
    for name in ("stay", "random", "scan", "greedy", "oracle"):
        assert make_policy(name).name == name
    assert make_policy("learned", predictor=FixedPredictor(np.zeros((3, 3)))).name == "learned"
    with pytest.raises(ValueError, match="needs direction-model weights"):
        make_policy("learned")
    with pytest.raises(ValueError, match="unknown policy 'gredy'"):
        make_policy("gredy")
