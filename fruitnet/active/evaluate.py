"""Closed-loop evaluation: every policy on the same episodes, with the field's metrics.

Episode ``i`` of seed ``S`` (the ``eval`` seed stream of :func:`fruitnet.active.env.make_episode`,
never a scene of the grid dataset) is played by every policy in turn on the same scene, target
and start pose; a policy's own randomness comes from ``(S, i, policy)``, so results do not depend
on the number of workers or on which policies run. With a detector in the loop the trigger uses
its confidence, so its episodes are not those of ground-truth perception.

Metrics per policy (contract section D):

- ``success_rate``: share of episodes whose target reached the stop condition (confidence ≥ 0.8
  and occlusion ≤ 0.4 by default) within the move limit; ``success_ci95`` its Wilson interval.
- ``mean_moves``: moves per episode (refused ones included); ``mean_path_mm``: mm travelled.
- ``visibility_gain``: mean final − start ground-truth visible fraction of the target.
- ``final_occlusion``: mean occlusion at the end (as perceived).
- ``views_rendered``: renders per episode (observations and probes; greedy's camera-array
  views and the oracle's 75 grid views are ``probe_views``).
- ``episodes_per_s``: episodes per second of one process.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fruitnet.active.collect import default_sim_factory, sim_config_dict
from fruitnet.active.env import ActiveEnv, EnvConfig, derive_seed, make_episode
from fruitnet.active.grid import ViewGrid
from fruitnet.active.parallel import WORKER, run_indices
from fruitnet.active.perception import DetectorPerception, GroundTruthPerception
from fruitnet.active.policies import POLICIES, make_policy, run_episode

__all__ = ["EvalSettings", "evaluate", "format_table", "summarize", "wilson_interval"]


def default_predictor_factory(weights: str, device: str = "cpu", tta: bool = False) -> Any:
    """The direction model of a checkpoint (contract C); ``tta``: with the mirrored crop."""
    from fruitnet.active.direction import DirectionPredictor

    return DirectionPredictor.from_checkpoint(weights, device=device, tta=tta)


@dataclass
class EvalSettings:
    """What a worker needs to play episodes (picklable).

    Attributes:
        seed: Base seed of the episodes.
        policies: Policy names, in report order.
        sim: ``SimConfig`` as a dict.
        env: Episode rules.
        weights: Direction-model checkpoint (the ``learned`` policy).
        detector: Detector weights for perception in the loop (``None`` = ground truth).
        grid: The oracle's grid.
        oracle_score: The oracle's view score (the dataset's).
        greedy_connectivity: Neighbours greedy probes (26 or 6).
        device: Where the models run.
        sim_factory: ``SimConfig dict -> simulator``.
        predictor_factory: ``(weights, device, tta) -> direction predictor``.
        tta: The learned policy's predictor also sees the mirrored crop.
    """

    seed: int
    policies: tuple[str, ...]
    sim: dict
    env: EnvConfig = field(default_factory=EnvConfig)
    weights: str | None = None
    detector: str | None = None
    grid: ViewGrid = field(default_factory=ViewGrid)
    oracle_score: str = "visibility"
    greedy_connectivity: int = 26
    device: str = "cpu"
    sim_factory: Callable[[dict], Any] = default_sim_factory
    predictor_factory: Callable[..., Any] = default_predictor_factory
    tta: bool = False


def _init(settings: EvalSettings, threads: int | None) -> None:
    if threads and (settings.weights or settings.detector):
        import torch

        torch.set_num_threads(threads)
    sim = settings.sim_factory(settings.sim)
    if settings.detector is None:
        perception = GroundTruthPerception()
    else:
        perception = DetectorPerception.from_weights(settings.detector, device=settings.device)
    predictor = None
    if "learned" in settings.policies:
        predictor = settings.predictor_factory(settings.weights, device=settings.device,
                                               tta=settings.tta)  # fmt: skip
    policies = {
        name: make_policy(name, predictor=predictor, grid=settings.grid,
                          score=settings.oracle_score,
                          greedy_connectivity=settings.greedy_connectivity)
        for name in settings.policies
    }  # fmt: skip
    WORKER.update(sim=sim, eval=settings, env=ActiveEnv(sim, perception, settings.env),
                  perception=perception, policies=policies)  # fmt: skip


def _episode(index: int) -> list[dict]:
    s: EvalSettings = WORKER["eval"]
    env: ActiveEnv = WORKER["env"]
    episode, _, _ = make_episode(WORKER["sim"], WORKER["perception"], s.seed, index, s.env)
    env.mark_scene(episode.scene_seed)
    records = []
    for name, policy in WORKER["policies"].items():
        rng = np.random.default_rng(derive_seed(s.seed, index, 100 + POLICIES.index(name)))
        t0 = time.perf_counter()
        run_episode(env, policy, episode, rng)
        records.append(env.result(name, time.perf_counter() - t0).to_dict())
    return records


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % for ``z = 1.96``)."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def summarize(records: Sequence[dict], policies: Sequence[str]) -> dict[str, dict]:
    """Per-policy metrics (see the module docstring) from per-episode records."""
    out = {}
    for name in policies:
        rows = [r for r in records if r["policy"] == name]
        n = len(rows)
        if not n:
            continue
        wins = sum(r["success"] for r in rows)
        seconds = sum(r["seconds"] for r in rows)
        moves_ok = [r["moves"] for r in rows if r["success"]]

        def mean(key, rows=rows):
            return float(np.mean([key(r) for r in rows]))

        out[name] = {
            "episodes": n,
            "success_rate": wins / n,
            "success_ci95": [round(v, 4) for v in wilson_interval(wins, n)],
            "mean_moves": mean(lambda r: r["moves"]),
            "mean_moves_success": float(np.mean(moves_ok)) if moves_ok else None,
            "mean_path_mm": mean(lambda r: r["path_mm"]),
            "visibility_gain": mean(lambda r: r["visibility_gain"]),
            "start_visible": mean(lambda r: r["start"]["visible_fraction"]),
            "final_visible": mean(lambda r: r["final"]["visible_fraction"]),
            "final_occlusion": mean(lambda r: r["final"]["occlusion"]),
            "final_confidence": mean(lambda r: r["final"]["confidence"]),
            "refused_moves": mean(lambda r: r["refused"]),
            "views_rendered": mean(lambda r: r["views_rendered"]),
            "probe_views": mean(lambda r: r["probe_views"]),
            "seconds": round(seconds, 3),
            "episodes_per_s": n / seconds if seconds > 0 else None,
        }
    return out


def format_table(results: dict[str, dict]) -> str:
    """A Markdown table of :func:`summarize`'s metrics."""
    head = ("| policy | success | 95 % CI | moves | path mm | vis. gain | final occl. | views | "
            "ep/s |\n|---|---|---|---|---|---|---|---|---|")  # fmt: skip
    lines = [head]
    for name, m in results.items():
        lo, hi = m["success_ci95"]
        eps = "-" if m["episodes_per_s"] is None else f"{m['episodes_per_s']:.2f}"
        lines.append(
            f"| {name} | {m['success_rate']:.1%} | {lo:.0%}–{hi:.0%} | {m['mean_moves']:.2f} | "
            f"{m['mean_path_mm']:.0f} | {m['visibility_gain']:+.3f} | "
            f"{m['final_occlusion']:.3f} | {m['views_rendered']:.1f} | {eps} |"
        )
    return "\n".join(lines)


def evaluate(
    episodes: int,
    seed: int = 0,
    *,
    policies: Sequence[str] | None = None,
    weights: str | os.PathLike | None = None,
    detector: str | os.PathLike | None = None,
    sim_config: Any = None,
    env: EnvConfig | None = None,
    workers: int = 1,
    json_path: str | os.PathLike | None = None,
    oracle_score: str = "visibility",
    greedy_connectivity: int = 26,
    device: str = "cpu",
    progress: bool = True,
    log: Callable[[str], None] | None = None,
    sim_factory: Callable[[dict], Any] = default_sim_factory,
    predictor_factory: Callable[..., Any] = default_predictor_factory,
    tta: bool = False,
) -> dict[str, dict]:
    """Play ``episodes`` episodes with every policy; per-policy metrics.

    Args:
        episodes: Episodes (each played by every policy).
        seed: Base seed: the same seed gives the same episodes.
        policies: Names from :data:`~fruitnet.active.policies.POLICIES` (default all);
            ``learned`` is skipped, with a message, when ``weights`` is ``None``.
        weights: Direction-model checkpoint.
        detector: Detector weights for perception in the loop (default ground truth).
        sim_config: ``SimConfig`` or dict.
        env: Episode rules (trigger/stop thresholds, move limit, ...).
        workers: Processes, each with its own simulator (episodes are split among them).
        json_path: Write the metrics here (``{policy: metrics}``), and every episode's record
            with the settings to ``<stem>.episodes.json`` beside it.
        oracle_score: The oracle's view score.
        greedy_connectivity: Neighbours greedy probes per move (26 or 6).
        device: Where the models run.
        progress: Show a progress bar.
        log: Where messages go (default stderr).
        sim_factory: Builds a simulator from a ``SimConfig`` dict.
        predictor_factory: Loads the direction model.
        tta: Test-time augmentation for the learned policy: each prediction averages the crop's
            and its mirror image's (:class:`~fruitnet.active.direction.DirectionPredictor`).

    Returns:
        ``{policy: metrics}`` in the order of ``policies``.
    """
    log = log or (lambda m: print(m, file=sys.stderr, flush=True))
    if episodes < 1:
        raise ValueError(f"eval: --episodes must be >= 1, got {episodes}")
    if workers < 0:
        raise ValueError(f"eval: --workers must be >= 0, got {workers}")
    names = list(POLICIES if policies is None else policies)
    unknown = [p for p in names if p not in POLICIES]
    if unknown:
        raise ValueError(
            f"eval: unknown policies {unknown}; expected some of {', '.join(POLICIES)}"
        )
    for flag, path in (("--weights", weights), ("--detector", detector)):
        if path is not None and not Path(path).is_file():
            raise ValueError(f"eval: {flag} {path} not found")
    if "learned" in names and weights is None:
        log("learned policy skipped: no direction-model weights (--weights)")
        names.remove("learned")
    if not names:
        raise ValueError("eval: no policy to run")
    env = env or EnvConfig()
    sim = (
        sim_config_dict(sim_config)
        if sim_factory is default_sim_factory
        else dict(sim_config or {})
    )
    settings = EvalSettings(
        int(seed), tuple(names), sim, env, None if weights is None else str(weights),
        None if detector is None else str(detector), ViewGrid(), oracle_score,
        greedy_connectivity, device, sim_factory, predictor_factory, bool(tta),
    )  # fmt: skip
    threads = max(1, (os.cpu_count() or 1) // max(workers, 1))
    t0 = time.perf_counter()
    per_episode = run_indices(list(range(episodes)), _episode, _init, (settings, threads), workers,
                              progress, "episodes")  # fmt: skip
    records = [r for rows in per_episode for r in rows]
    results = summarize(records, names)
    if json_path is not None:
        path = Path(json_path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(results, indent=2) + "\n")
        detail = {
            "seed": int(seed),
            "episodes": episodes,
            "perception": "ground-truth" if detector is None else str(detector),
            "weights": settings.weights,
            "tta": settings.tta,
            "env": {"max_moves": env.max_moves, "step_mm": env.step_mm,
                    "stop_needs_occlusion": env.stop_needs_occlusion,
                    "min_start_visible": env.min_start_visible, "probe_size": env.probe_size,
                    "workspace_mm": env.workspace_mm,
                    **env.params.__dict__},
            "sim": sim,
            "seconds": round(time.perf_counter() - t0, 2),
            "records": records,
        }  # fmt: skip
        path.with_name(f"{path.stem}.episodes.json").write_text(json.dumps(detail) + "\n")
    return results
