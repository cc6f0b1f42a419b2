"""One active-perception episode in the simulator: start view, moves, the seed's stop rule.

An episode (:func:`make_episode`) is a scene seed, a target fruit and a start pose. The target is
one whose start view triggers exploration under :class:`~fruitnet.harvest.perception.
PerceptionParams` (confidence < 0.6 or occlusion > 0.4, Zhang et al.) and that the camera sees
at least a little (``min_start_visible``: the robot explores a fruit it has found). Everything
is derived from ``(seed, index)``, so the same seed gives the same episodes whatever runs them.

:class:`ActiveEnv` then runs it: a move is a displacement in the *approach frame* (the start
pose's camera frame, mm), clipped to ±``step_mm`` per axis and to the exploration workspace (by
default the grid's box, ±60 × ±60 × ±30 mm); a move the robot cannot reach is refused (the
camera stays, the move counts); the episode ends when the target reaches
``stop_confidence`` (and, with ``stop_needs_occlusion``, occlusion ≤ ``explore_occlusion``),
after ``max_moves`` moves, or when the policy stops. Success = that stop condition met within
the limit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from fruitnet.active.perception import Observation, Perception
from fruitnet.harvest.perception import Action, PerceptionParams, decide

__all__ = [
    "START_RULES",
    "STREAMS",
    "ActiveEnv",
    "EnvConfig",
    "Episode",
    "EpisodeResult",
    "derive_seed",
    "make_episode",
]


#: :attr:`EnvConfig.start` values.
START_RULES = ("trigger", "unsatisfied")


def derive_seed(*keys: int) -> int:
    """A 32-bit seed from non-negative integer keys (numpy ``SeedSequence``: well mixed, stable)."""
    return int(np.random.SeedSequence([int(k) for k in keys]).generate_state(1)[0])


@dataclass
class EnvConfig:
    """Episode rules.

    Attributes:
        params: The seed's trigger and stop thresholds.
        max_moves: Move budget of an episode.
        step_mm: Largest displacement of one move along one axis.
        stop_needs_occlusion: Stop (and succeed) only when the occlusion is also at most
            ``params.explore_occlusion``; False is the seed's rule (confidence alone).
        min_start_visible: Least ground-truth visible fraction of the target at the start.
        probe_size: Render size of views a policy probes (greedy, oracle) under ground-truth
            perception; ``None`` = full size. A detector always sees full-size frames.
        workspace_mm: Half-extent ``(x, y, z)`` of the box around the start pose the camera may
            explore, approach frame; a move that would leave it stops at its wall. The default
            is the grid's extent, which makes the grid oracle the upper bound of every policy
            moving on the 30 mm lattice; ``None``: unbounded.
        scene_tries: Scenes tried per episode before giving up (each with a new scene seed).
        target_tries: Targets tried per scene.
        start: Which start views an episode may begin from: ``"trigger"`` (the seed's rule:
            the view triggers exploration) or ``"unsatisfied"`` (any view short of the stop
            rule: every state in which the closed loop still moves, e.g. visible 0.6–0.8, which
            the trigger rule never starts from).
    """

    params: PerceptionParams = field(default_factory=PerceptionParams)
    max_moves: int = 6
    step_mm: float = 30.0
    stop_needs_occlusion: bool = True
    min_start_visible: float = 0.05
    probe_size: int | None = 128
    workspace_mm: tuple[float, float, float] | None = (60.0, 60.0, 30.0)
    scene_tries: int = 20
    target_tries: int = 8
    start: str = "trigger"

    def __post_init__(self) -> None:
        if self.start not in START_RULES:
            raise ValueError(
                f"EnvConfig: start must be one of {', '.join(START_RULES)}, got {self.start!r}"
            )
        if self.max_moves < 0:
            raise ValueError(f"EnvConfig: max_moves must be >= 0, got {self.max_moves}")
        if not (math.isfinite(self.step_mm) and self.step_mm > 0):
            raise ValueError(f"EnvConfig: step_mm must be > 0, got {self.step_mm}")
        if not 0 <= self.min_start_visible <= 1:
            raise ValueError(
                f"EnvConfig: min_start_visible must be in [0, 1], got {self.min_start_visible}"
            )

    def inside(self, offset_mm: np.ndarray) -> bool:
        """Whether an offset lies in the workspace."""
        ws = self.workspace_mm
        return ws is None or bool((np.abs(offset_mm) <= np.asarray(ws) + 1e-6).all())

    def triggers(self, obs: Observation) -> bool:
        """Whether a view starts exploration (the seed's rule)."""
        return decide(obs.confidence, obs.occlusion, False, self.params).action == Action.EXPLORE

    def starts(self, obs: Observation) -> bool:
        """Whether an episode may begin from a view (:attr:`start`)."""
        return self.triggers(obs) if self.start == "trigger" else not self.satisfied(obs)

    def satisfied(self, obs: Observation) -> bool:
        """Whether a view meets the stop (success) condition."""
        if obs.confidence < self.params.stop_confidence:
            return False
        return not self.stop_needs_occlusion or obs.occlusion <= self.params.explore_occlusion


@dataclass
class Episode:
    """A reproducible episode: scene, target, start pose.

    Attributes:
        index: Episode number within its seed.
        seed: The base seed.
        scene_seed: Seed of the procedural scene (``sim.reset``).
        target: Fruit index of the target.
        start_pose: Start ``CameraPose``; its camera frame is the approach frame.
    """

    index: int
    seed: int
    scene_seed: int
    target: int
    start_pose: Any


#: Seed streams: the same ``--seed`` gives different scenes to evaluation, grid collection and
#: detector frames, so that a model is never evaluated on the scenes it was trained on.
STREAMS = {"eval": 0, "collect": 1, "frames": 2}


def make_episode(
    sim: Any,
    perception: Perception,
    seed: int,
    index: int,
    config: EnvConfig | None = None,
    stream: str = "eval",
) -> tuple[Episode, Any, Observation]:
    """The episode ``index`` of ``seed``: the first scene and target that trigger exploration.

    Scenes ``derive_seed(STREAMS[stream], seed, index, attempt)`` are tried in turn; in each,
    targets in a seeded random order, each at its own seeded start pose. The simulator is left on
    the episode's scene.

    Returns:
        The episode, its start frame and the start observation.

    Raises:
        ValueError: No target in ``config.scene_tries`` scenes triggers exploration.
    """
    cfg = config or EnvConfig()
    key = STREAMS[stream]
    for attempt in range(cfg.scene_tries):
        scene_seed = derive_seed(key, seed, index, attempt)
        sim.reset(scene_seed)
        rng = np.random.default_rng(derive_seed(key, seed, index, attempt, 1))
        for target in rng.permutation(len(sim.fruits))[: cfg.target_tries]:
            target = int(target)
            pose = sim.start_pose(target, rng)
            if not sim.reachable(pose):
                continue
            frame, obs = perception.look(sim, pose, target)
            if obs.visible_fraction >= cfg.min_start_visible and cfg.starts(obs):
                return Episode(index, seed, scene_seed, target, pose), frame, obs
    raise ValueError(
        f"episode {index} of seed {seed}: no fruit whose start view "
        f"{'triggers exploration' if cfg.start == 'trigger' else 'falls short of the stop rule'}"
        f" in {cfg.scene_tries} scenes; check the scene config or the trigger thresholds"
    )


@dataclass
class EpisodeResult:
    """What happened in one episode under one policy (JSON-ready via :meth:`to_dict`)."""

    policy: str
    index: int
    scene_seed: int
    target: int
    success: bool
    moves: int
    refused: int
    path_mm: float
    start: Observation
    final: Observation
    views_rendered: int
    probe_views: int
    offsets_mm: list[list[float]]
    seconds: float = 0.0

    @property
    def visibility_gain(self) -> float:
        """Final − start ground-truth visible fraction."""
        return self.final.visible_fraction - self.start.visible_fraction

    def to_dict(self) -> dict:
        """JSON-ready mapping."""
        return {
            "policy": self.policy,
            "index": self.index,
            "scene_seed": self.scene_seed,
            "target": self.target,
            "success": self.success,
            "moves": self.moves,
            "refused": self.refused,
            "path_mm": round(self.path_mm, 3),
            "visibility_gain": round(self.visibility_gain, 5),
            "start": self.start.to_dict(),
            "final": self.final.to_dict(),
            "views_rendered": self.views_rendered,
            "probe_views": self.probe_views,
            "offsets_mm": self.offsets_mm,
            "seconds": round(self.seconds, 4),
        }


class ActiveEnv:
    """Runs episodes on one simulator with one perception.

    Attributes (after :meth:`reset`):
        offset: Current camera offset from the start pose, approach frame, mm.
        obs: Current observation; ``frame`` the current full-size frame.
        moves, refused, path_mm: Moves made (refused ones included), refused moves, mm travelled.
        views_rendered: Every render of the episode (observations and probes); ``probe_views``
            the probes alone.
        done: Whether the episode is over; ``success`` whether it met the stop condition.
    """

    def __init__(self, sim: Any, perception: Perception, config: EnvConfig | None = None) -> None:
        self.sim = sim
        self.perception = perception
        self.config = config or EnvConfig()
        self.episode: Episode | None = None
        self._scene: int | None = None

    def reset(self, episode: Episode) -> Observation:
        """Start ``episode`` (re-building the scene only when the simulator holds another)."""
        if self._scene != episode.scene_seed:
            self.sim.reset(episode.scene_seed)
            self._scene = episode.scene_seed
        self.episode = episode
        self.offset = np.zeros(3)
        self.moves = self.refused = 0
        self.path_mm = 0.0
        self.views_rendered = self.probe_views = 0
        self.trajectory = [self.offset.tolist()]
        self.frame, self.obs = self._look(self.offset, None)
        self.start = self.obs
        self.success = self.config.satisfied(self.obs)
        self.done = self.success or self.config.max_moves == 0
        return self.obs

    def mark_scene(self, scene_seed: int) -> None:
        """Tell the env that the simulator already holds ``scene_seed`` (after
        :func:`make_episode`), so :meth:`reset` need not rebuild it."""
        self._scene = scene_seed

    def pose_at(self, offset_mm: ArrayLike) -> Any:
        """The camera pose at ``offset_mm`` from the start pose (approach frame)."""
        return self.sim.offset_pose(self.episode.start_pose, np.asarray(offset_mm, np.float64))

    def _look(self, offset_mm: np.ndarray, size: int | None) -> tuple[Any, Observation]:
        self.views_rendered += 1
        return self.perception.look(self.sim, self.pose_at(offset_mm), self.episode.target, size)

    def step(self, displacement_mm: ArrayLike) -> Observation:
        """Move by ``displacement_mm`` (clipped to ±``step_mm`` per axis and to the workspace),
        or stay if the robot cannot reach the new pose.

        Raises:
            RuntimeError: The episode is over.
            ValueError: A displacement that is not 3 finite numbers.
        """
        if self.episode is None or self.done:
            raise RuntimeError("ActiveEnv.step: the episode is over; call reset")
        d = np.asarray(displacement_mm, np.float64).reshape(-1)
        if d.shape != (3,) or not np.isfinite(d).all():
            raise ValueError(
                f"ActiveEnv.step: displacement must be 3 finite mm, got {displacement_mm!r}"
            )
        step = self.config.step_mm
        goal = self.offset + np.clip(d, -step, step)
        if self.config.workspace_mm is not None:
            ws = np.asarray(self.config.workspace_mm, np.float64)
            goal = np.clip(goal, -ws, ws)
        d = goal - self.offset
        self.moves += 1
        if self.sim.reachable(self.pose_at(goal)):
            self.offset = goal
            self.path_mm += float(np.linalg.norm(d))
            self.frame, self.obs = self._look(self.offset, None)
        else:
            self.refused += 1
        self.trajectory.append(self.offset.tolist())
        self.success = self.config.satisfied(self.obs)
        self.done = self.success or self.moves >= self.config.max_moves
        return self.obs

    def stop(self) -> None:
        """End the episode where the camera is (a policy that sees nothing better to do)."""
        self.done = True

    def probe(self, offsets_mm: Sequence[ArrayLike] | np.ndarray) -> list[Observation | None]:
        """Render and observe views at absolute ``offsets_mm`` without moving (a camera array or
        the grid oracle); ``None`` for a view outside the workspace or unreachable. Each render
        counts in ``views_rendered`` and ``probe_views``."""
        size = None if self.perception.needs_full_size else self.config.probe_size
        out = []
        for off in np.asarray(offsets_mm, np.float64).reshape(-1, 3):
            pose = self.pose_at(off)
            if not self.config.inside(off) or not self.sim.reachable(pose):
                out.append(None)
                continue
            self.views_rendered += 1
            self.probe_views += 1
            out.append(self.perception.look(self.sim, pose, self.episode.target, size)[1])
        return out

    def result(self, policy: str, seconds: float = 0.0) -> EpisodeResult:
        """The episode's record."""
        ep = self.episode
        return EpisodeResult(
            policy, ep.index, ep.scene_seed, ep.target, bool(self.success), self.moves,
            self.refused, self.path_mm, self.start, self.obs, self.views_rendered,
            self.probe_views, [[round(v, 3) for v in o] for o in self.trajectory], seconds,
        )  # fmt: skip
