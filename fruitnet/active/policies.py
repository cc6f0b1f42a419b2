"""Where to move the camera next: the learned direction model and the baselines it is compared to.

A policy sees the :class:`~fruitnet.active.env.ActiveEnv` (current frame, observation, offset)
and returns the next displacement in the approach frame (mm; the env clips it to ±30 mm per
axis), or ``None`` to stop where it is.

- ``learned``: the direction model (:class:`fruitnet.active.direction.DirectionPredictor`)
  predicts the next three steps from the current frame and the target's box; they are executed
  one move at a time (rotated from the camera frame they were predicted in into the approach
  frame; steps below ``min_step_mm`` skipped), checking the stop rule after each, then the model
  predicts again from the new view (``plan=1``: after every move). It stops when the predicted
  first step is below ``min_step_mm`` on every axis (the model says this view is the best).
- ``stay``: never moves (0 moves; the start view is final).
- ``random``: one of the 26 lattice directions (each axis −30, 0 or +30 mm), uniformly.
- ``scan``: a fixed pattern of waypoints, by default the ring of the 8 views 30 mm around the
  start in the image plane, then the ring at 60 mm.
- ``greedy``: the camera-array gradient of 3DMTS (Lehnert et al. 2018): render the neighbouring
  views one step away (the 26 lattice neighbours by default, ``connectivity=6`` for the faces
  only) and move to the best one by the perceived confidence; stop at a local maximum. Its
  renders count in ``probe_views`` (26 per move).
- ``oracle``: render the whole 5 × 5 × 3 grid from the start (75 probes), then go to its best
  view (:func:`fruitnet.active.grid.best_view`) in at most 3 moves; the upper bound of what the
  learned model imitates.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from fruitnet.active.env import ActiveEnv
from fruitnet.active.grid import (
    ViewGrid,
    best_view,
    combine_score,
    neighbour_directions,
)
from fruitnet.active.perception import Observation

__all__ = [
    "POLICIES",
    "GreedyPolicy",
    "LearnedPolicy",
    "OraclePolicy",
    "Policy",
    "RandomPolicy",
    "ScanPolicy",
    "StayPolicy",
    "approach_from_camera",
    "make_policy",
]

#: Policy names in report order.
POLICIES = ("learned", "stay", "random", "scan", "greedy", "oracle")


class Policy:
    """Base class: ``reset`` at the start of each episode, then ``act`` until the env is done."""

    name = "policy"

    def reset(self, env: ActiveEnv, rng: np.random.Generator) -> None:
        """Start an episode; ``rng`` is the episode's own generator (same for every run)."""
        self.rng = rng

    def act(self, env: ActiveEnv) -> np.ndarray | None:
        """The next displacement (approach frame, mm), or ``None`` to stop."""
        raise NotImplementedError


class StayPolicy(Policy):
    """Never moves."""

    name = "stay"

    def act(self, env: ActiveEnv) -> np.ndarray | None:
        return None


class RandomPolicy(Policy):
    """A uniformly random lattice direction, one step at a time."""

    name = "random"

    def act(self, env: ActiveEnv) -> np.ndarray | None:
        dirs = neighbour_directions(26, env.config.step_mm)
        return dirs[int(self.rng.integers(len(dirs)))]


def ring(radius_mm: float) -> list[tuple[float, float, float]]:
    """The 8 views of the square ring at ``radius_mm`` in the image plane, clockwise from the
    right, each one step from the previous when ``radius_mm`` is one step."""
    r = radius_mm
    return [(r, 0, 0), (r, -r, 0), (0, -r, 0), (-r, -r, 0), (-r, 0, 0), (-r, r, 0), (0, r, 0),
            (r, r, 0)]  # fmt: skip


class ScanPolicy(Policy):
    """Visit fixed waypoints (approach-frame offsets, mm) in order; a waypoint farther than one
    step takes several moves, one whose move is refused is skipped.

    Args:
        waypoints: Offsets from the start; default the 30 mm ring, then the 60 mm ring.
    """

    name = "scan"

    def __init__(self, waypoints: Sequence[Sequence[float]] | None = None) -> None:
        pts = waypoints if waypoints is not None else [*ring(30.0), (60, 0, 0), *ring(60.0)[1:]]
        self.waypoints = np.asarray(pts, np.float64).reshape(-1, 3)

    def reset(self, env: ActiveEnv, rng: np.random.Generator) -> None:
        super().reset(env, rng)
        self.k = 0
        self.last = None

    def act(self, env: ActiveEnv) -> np.ndarray | None:
        refused = self.last is not None and np.allclose(env.offset, self.last)
        while self.k < len(self.waypoints) and (
            refused or np.allclose(self.waypoints[self.k], env.offset)
        ):
            self.k += 1  # reached, or out of reach: the next waypoint
            refused = False
        if self.k >= len(self.waypoints):
            return None
        self.last = env.offset.copy()
        return self.waypoints[self.k] - env.offset


def view_score(obs: Observation | None, kind: str = "confidence") -> float:
    """A probed view's score (NaN when unreachable): ``confidence`` (what the robot perceives),
    or a :data:`fruitnet.active.grid.SCORES` kind."""
    if obs is None:
        return float("nan")
    if kind == "confidence":
        return obs.confidence
    return combine_score(kind, obs.visible_fraction, obs.confidence)


class GreedyPolicy(Policy):
    """Local search over the neighbouring views (see the module docstring).

    Args:
        connectivity: 26 (faces, edges and corners of the lattice) or 6 (faces).
        score: What is maximised: ``confidence`` (perceived) or a grid score kind.
    """

    name = "greedy"

    def __init__(self, connectivity: int = 26, score: str = "confidence") -> None:
        self.connectivity = connectivity
        self.score = score

    def act(self, env: ActiveEnv) -> np.ndarray | None:
        dirs = neighbour_directions(self.connectivity, env.config.step_mm)
        scores = np.array([view_score(o, self.score) for o in env.probe(env.offset + dirs)])
        if not np.isfinite(scores).any():
            return None
        j = int(np.nanargmax(scores))
        if scores[j] <= view_score(env.obs, self.score) + 1e-9:
            return None  # a local maximum: no neighbour is better
        return dirs[j]


class OraclePolicy(Policy):
    """Probe the whole grid at the start, then go to its best view.

    Args:
        grid: The viewpoint grid (the dataset's).
        score: The dataset's view score (``visibility`` by default).
    """

    name = "oracle"

    def __init__(self, grid: ViewGrid | None = None, score: str = "visibility") -> None:
        self.grid = grid or ViewGrid()
        self.score = score

    def reset(self, env: ActiveEnv, rng: np.random.Generator) -> None:
        super().reset(env, rng)
        self.goal = None

    def act(self, env: ActiveEnv) -> np.ndarray | None:
        if self.goal is None:
            offsets = self.grid.offsets
            scores = [view_score(o, self.score) for o in env.probe(offsets)]
            self.goal = offsets[best_view(scores, self.grid)]
        d = np.clip(self.goal - env.offset, -env.config.step_mm, env.config.step_mm)
        return None if not np.any(d) else d


def approach_from_camera(env: ActiveEnv, displacement_mm: np.ndarray) -> np.ndarray:
    """A displacement in the current camera frame → the approach (start camera) frame.

    ``CameraPose.rotation`` is world → camera (rows = camera axes in the world).
    """
    current = env.pose_at(env.offset).rotation
    start = env.episode.start_pose.rotation
    return start @ (current.T @ np.asarray(displacement_mm, np.float64))


class LearnedPolicy(Policy):
    """The direction model in the loop (see the module docstring).

    Args:
        predictor: A ``DirectionPredictor`` (anything with ``predict(rgb, box) -> [3, 3]`` mm).
        min_step_mm: Stop when the predicted first step is smaller than this on every axis.
        plan: Predicted steps executed before the model looks again: 3 (default) follows the
            seed's 9-D output (the next three steps, from the view they were predicted in);
            1 predicts again after every move.
    """

    name = "learned"

    def __init__(self, predictor: Any, min_step_mm: float = 3.0, plan: int = 3) -> None:
        if plan < 1:
            raise ValueError(f"LearnedPolicy: plan must be >= 1 step, got {plan}")
        self.predictor = predictor
        self.min_step_mm = min_step_mm
        self.plan = int(plan)
        self.queue: list[np.ndarray] = []

    def reset(self, env: ActiveEnv, rng: np.random.Generator) -> None:
        super().reset(env, rng)
        self.queue = []

    def act(self, env: ActiveEnv) -> np.ndarray | None:
        if not self.queue:
            steps = np.asarray(self.predictor.predict(env.frame.rgb, env.obs.box), np.float64)
            steps = steps.reshape(-1, 3)[: self.plan]
            if np.abs(steps[0]).max() < self.min_step_mm:
                return None
            # every step of the plan is in the frame of the view it was predicted from
            self.queue = [
                approach_from_camera(env, step)
                for step in steps
                if np.abs(step).max() >= self.min_step_mm
            ]
        return self.queue.pop(0)


def make_policy(name: str, *, predictor: Any = None, grid: ViewGrid | None = None,
                score: str = "visibility", greedy_connectivity: int = 26) -> Policy:  # fmt: skip
    """A policy by name (:data:`POLICIES`); ``learned`` needs ``predictor``."""
    if name == "learned":
        if predictor is None:
            raise ValueError("the learned policy needs direction-model weights (--weights)")
        return LearnedPolicy(predictor)
    if name == "stay":
        return StayPolicy()
    if name == "random":
        return RandomPolicy()
    if name == "scan":
        return ScanPolicy()
    if name == "greedy":
        return GreedyPolicy(greedy_connectivity)
    if name == "oracle":
        return OraclePolicy(grid, score)
    raise ValueError(f"unknown policy {name!r}; expected one of {', '.join(POLICIES)}")


def run_episode(env: ActiveEnv, policy: Policy, episode: Any, rng: np.random.Generator) -> None:
    """Play ``episode`` with ``policy`` until the env is done (results in ``env.result``)."""
    env.reset(episode)
    policy.reset(env, rng)
    while not env.done:
        d = policy.act(env)
        if d is None:
            env.stop()
            break
        env.step(d)
