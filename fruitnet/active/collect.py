"""Collect the seed's next-best-view dataset: start images and 9-D direction labels.

Sample ``i`` of seed ``S`` is episode ``i`` of the ``collect`` seed stream
(:func:`fruitnet.active.env.make_episode`): a new procedural scene and a target whose start
view triggers exploration (``start="unsatisfied"``: any view short of the stop rule, so that the
data also covers the views the closed loop passes through on its way). The 5 × 5 × 3 grid
around the start pose is rendered and scored (:mod:`fruitnet.active.grid`; unreachable views
score NaN), the best view gives the label (:func:`~fruitnet.active.grid.direction_label`) and the
start view is saved at full size.

Views are scored at a reduced render size (``score_size``, 128 px by default) with only the
target's masks, which is what makes thousands of samples affordable (measured against 320 px
renders: a view's visible fraction within 0.005 on average, the chosen view's score 0.0015 lower;
a render costs 12 ms of CPU instead of 41). A detector score (``confidence``, ``product``)
needs full-size frames and a forward pass per view, several times slower.

Layout (contract section B)::

    DIR/dataset.json            manifest, written last
    DIR/images/000123.png       RGB start view
    DIR/labels/000123.json      label (direction_mm, best_offset_mm, scores, ...)

Every file is written to a temporary name and renamed, the label last, so a sample is complete
exactly when its label exists. A re-run with the same settings resumes: finished samples are
skipped; other settings are refused (``collect.json`` records the settings in the meantime).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fruitnet.active.env import EnvConfig, make_episode
from fruitnet.active.grid import (
    SCORES,
    ViewGrid,
    best_view,
    combine_score,
    direction_label,
    moves_needed,
)
from fruitnet.active.parallel import WORKER, run_indices
from fruitnet.active.perception import DetectorPerception, GroundTruthPerception
from fruitnet.harvest.perception import PerceptionParams

__all__ = [
    "CollectSettings",
    "collect",
    "collect_sample",
    "default_sim_factory",
    "png_bytes",
    "write_atomic",
]

VERSION = 1
SETTINGS_FILE = "collect.json"


def default_sim_factory(config: Any) -> Any:
    """An :class:`~fruitnet.active.sim.OrchardSim` for a ``SimConfig`` (or its dict)."""
    from fruitnet.active.sim.simulator import OrchardSim, SimConfig

    if isinstance(config, dict):
        config = SimConfig.from_dict(config)
    return OrchardSim(config)


def sim_config_dict(config: Any) -> dict:
    """A ``SimConfig`` as a JSON-ready dict (``None`` → the defaults)."""
    from fruitnet.active.sim.simulator import SimConfig

    if config is None:
        config = SimConfig()
    if isinstance(config, dict):
        config = SimConfig.from_dict(config)
    return json.loads(json.dumps(config.to_dict()))


@dataclass
class CollectSettings:
    """Everything a worker needs to produce sample ``i`` (picklable).

    Attributes:
        out: Dataset folder.
        seed: Base seed.
        sim: ``SimConfig`` as a dict.
        grid: The viewpoint grid.
        score: View score (:data:`fruitnet.active.grid.SCORES`).
        score_size: Render size of the scored views (ground-truth scores only).
        detector: Detector weights for ``confidence``/``product`` scores and the trigger.
        env: Trigger rule, start-visibility minimum and move size.
        sim_factory: ``SimConfig dict -> simulator`` (a module-level function).
    """

    out: str
    seed: int
    sim: dict
    grid: ViewGrid = field(default_factory=ViewGrid)
    score: str = "visibility"
    score_size: int = 128
    detector: str | None = None
    env: EnvConfig = field(default_factory=EnvConfig)
    sim_factory: Callable[[dict], Any] = default_sim_factory

    def manifest(self) -> dict:
        """The settings part of ``dataset.json`` (what must match to resume)."""
        return {
            "version": VERSION,
            "seed": self.seed,
            "image_size": int(self.sim.get("image_size", 320)),
            "grid": self.grid.to_dict(),
            "score": self.score,
            "score_size": self.score_size if self.score == "visibility" else None,
            "detector": self.detector,
            "trigger": {
                "explore_confidence": self.env.params.explore_confidence,
                "explore_occlusion": self.env.params.explore_occlusion,
                "min_start_visible": self.env.min_start_visible,
                "start": self.env.start,
            },
            "step_mm": self.env.step_mm,
            "steps": 3,
            "sim": self.sim,
        }


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def png_bytes(rgb: np.ndarray) -> bytes:
    """An RGB image encoded as PNG."""
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]))
    if not ok:
        raise OSError("could not encode a PNG")
    return buf.tobytes()


def _box(box: np.ndarray | None) -> list[float] | None:
    if box is None or not np.isfinite(box).all():
        return None
    return [float(v) for v in box]


def collect_sample(sim: Any, perception: Any, settings: CollectSettings, index: int) -> dict:
    """Produce sample ``index``: pick the episode, score the grid, write image and label.

    Returns:
        The label dict (also written to ``labels/NNNNNN.json``).
    """
    cfg = settings.env
    episode, start, obs = make_episode(sim, perception, settings.seed, index, cfg, stream="collect")
    row = start.index_of(episode.target)  # the full-size start view (boxes, occlusion are exact)
    detector_score = settings.score != "visibility"
    # the visibility score needs no detector: small renders of the target's masks only
    scorer = perception if detector_score else GroundTruthPerception()
    scores = []
    for offset in settings.grid.offsets:
        pose = sim.offset_pose(episode.start_pose, offset)
        if not sim.reachable(pose):
            scores.append(float("nan"))
            continue
        size = None if detector_score else settings.score_size
        _, view = scorer.look(sim, pose, episode.target, size)
        scores.append(combine_score(settings.score, view.visible_fraction, view.confidence))
    best = best_view(scores, settings.grid)
    offset = settings.grid.offsets[best]
    name = f"{index:06d}"
    out = Path(settings.out)
    write_atomic(out / "images" / f"{name}.png", png_bytes(start.rgb))
    centre = settings.grid.center_index
    label = {
        "image": f"images/{name}.png",
        "direction_mm": direction_label(offset, 3, cfg.step_mm).tolist(),
        "best_offset_mm": offset.tolist(),
        "scores": scores,
        "start_score": scores[centre],
        "best_score": scores[best],
        "best_index": best,
        "moves": moves_needed(offset, cfg.step_mm),
        "target_box": _box(start.boxes[row]),
        "target_amodal_box": _box(start.amodal_boxes[row]),
        "occlusion": float(start.occlusion[row]),
        "truncation": float(start.truncation[row]),
        "visible_fraction": float(start.visible_fraction[row]),
        "start_confidence": obs.confidence,
        "scene_seed": episode.scene_seed,
        "target": episode.target,
        "diameter_mm": float(start.diameters_mm[row]),
        "distance_mm": float(episode.start_pose.distance_mm),
        "start_pose": episode.start_pose.to_dict(),
    }
    write_atomic(out / "labels" / f"{name}.json", json.dumps(label).encode())
    return label


# --------------------------------------------------------------------------- workers
def _perception(settings: CollectSettings) -> Any:
    if settings.detector is None:
        return GroundTruthPerception()
    return DetectorPerception.from_weights(settings.detector)


def _init_worker(settings: CollectSettings, threads: int | None) -> None:
    if settings.detector is not None and threads:
        import torch

        torch.set_num_threads(threads)
    WORKER["settings"] = settings
    WORKER["sim"] = settings.sim_factory(settings.sim)
    WORKER["perception"] = _perception(settings)


def _work(index: int) -> int:
    collect_sample(WORKER["sim"], WORKER["perception"], WORKER["settings"], index)
    return index


def finished_samples(out: str | os.PathLike, n: int) -> set[int]:
    """Indices below ``n`` whose label (valid JSON) and image are both written in ``out``."""
    out = Path(out)
    done = set()
    for i in range(n):
        path = out / "labels" / f"{i:06d}.json"
        if path.is_file() and (out / "images" / f"{i:06d}.png").is_file():
            try:
                json.loads(path.read_text())
            except (OSError, ValueError):
                continue
            done.add(i)
    return done


def _check_resume(out: Path, manifest: dict) -> None:
    for name in (SETTINGS_FILE, "dataset.json"):
        path = out / name
        if not path.is_file():
            continue
        old = json.loads(path.read_text())
        if isinstance(old.get("trigger"), dict):  # written before the start rule was recorded
            old["trigger"].setdefault("start", "trigger")
        old = {k: old.get(k) for k in manifest}
        if old != manifest:
            diff = sorted(k for k in manifest if old.get(k) != manifest[k])
            raise ValueError(
                f"{out} holds a grid dataset collected with other settings ({', '.join(diff)}); "
                "use another --out or delete it"
            )


def collect(
    out: str | os.PathLike,
    n: int,
    seed: int = 0,
    *,
    workers: int = 2,
    score: str = "visibility",
    score_size: int = 128,
    detector: str | os.PathLike | None = None,
    sim_config: Any = None,
    grid: ViewGrid | None = None,
    params: PerceptionParams | None = None,
    env: EnvConfig | None = None,
    start: str | None = None,
    progress: bool = True,
    sim_factory: Callable[[dict], Any] = default_sim_factory,
) -> Path:
    """Collect ``n`` samples into ``out`` (see the module docstring).

    Args:
        out: Dataset folder (created; a partial one of the same settings is resumed).
        n: Samples.
        seed: Base seed: the same seed and settings give the same dataset.
        workers: Processes, each with its own simulator (``0``/``1``: this process).
        score: ``visibility`` (ground truth), ``confidence`` or ``product`` (need ``detector``).
        score_size: Render size of the scored views for the ground-truth score.
        detector: fruitnet detector weights: its confidence scores the views and triggers
            exploration.
        sim_config: A ``SimConfig`` (or dict); default ``SimConfig()``.
        grid: Viewpoint grid (default 5 × 5 × 3 at 30 mm).
        params: Trigger thresholds (default the seed's).
        env: Episode rules (``params`` replaces its thresholds when given).
        start: Start views: ``"trigger"`` (the seed's rule, default) or ``"unsatisfied"``
            (any view short of the stop rule); replaces ``env.start`` when given.
        progress: Show a progress bar.
        sim_factory: Builds a simulator from a ``SimConfig`` dict in each worker.

    Returns:
        Path of ``dataset.json``.

    Raises:
        ValueError: Bad counts, an unknown score, a detector score without a detector, a grid
            the three-step label cannot span, or a folder holding another dataset.
    """
    if n < 1:
        raise ValueError(f"collect: --n must be >= 1, got {n}")
    if workers < 0:
        raise ValueError(f"collect: --workers must be >= 0, got {workers}")
    if score not in SCORES:
        raise ValueError(f"collect: unknown score {score!r}; expected one of {', '.join(SCORES)}")
    if score != "visibility" and detector is None:
        raise ValueError(f"collect: score {score!r} needs a detector (--detector WEIGHTS)")
    if detector is not None and not Path(detector).is_file():
        raise ValueError(f"collect: detector weights {detector} not found")
    grid = grid or ViewGrid()
    env = env or EnvConfig()
    if params is not None or start is not None:
        env = EnvConfig(**{**env.__dict__, "params": params or env.params,
                           "start": start or env.start})  # fmt: skip
    if moves_needed(np.abs(grid.offsets).max(0), env.step_mm) > 3:
        raise ValueError(f"collect: grid {grid.to_dict()} reaches farther than 3 steps of "
                         f"±{env.step_mm:g} mm")  # fmt: skip
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"collect: --out {out} is a file, not a folder")
    settings = CollectSettings(
        str(out), int(seed), sim_config_dict(sim_config) if sim_factory is default_sim_factory
        else dict(sim_config or {}), grid, score, int(score_size),
        None if detector is None else str(detector), env, sim_factory,
    )  # fmt: skip
    manifest = settings.manifest()
    _check_resume(out, manifest)
    for sub in ("images", "labels"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    write_atomic(out / SETTINGS_FILE, json.dumps(manifest, indent=2).encode())
    todo = sorted(set(range(n)) - finished_samples(out, n))
    t0 = time.perf_counter()
    threads = None if detector is None else max(1, (os.cpu_count() or 1) // max(workers, 1))
    run_indices(todo, _work, _init_worker, (settings, threads), workers, progress, "collect",
                done=n - len(todo))  # fmt: skip
    seconds = time.perf_counter() - t0
    manifest = {**manifest, "n": n, "seconds": round(seconds, 2), "collected": len(todo)}
    path = out / "dataset.json"
    write_atomic(path, json.dumps(manifest, indent=2).encode())
    (out / SETTINGS_FILE).unlink(missing_ok=True)
    return path
