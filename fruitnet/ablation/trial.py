"""One ablation trial: train a variant with one seed, validate it, benchmark it, store the json.

Runs in the ablation's process, a worker process (``--jobs``) or a Ray task (``--backend ray``):
the same function with the same arguments everywhere, so a seed gives the same numbers in every
backend. Everything it needs is passed in, and its only output is
``trials/<variant>/seed<k>.json`` (``complexity.json`` without training), written atomically.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from fruitnet.ablation.spec import Variant, class_names, variant_model_yaml
from fruitnet.ablation.subset import subset_data
from fruitnet.benchmark.speed import benchmark_models
from fruitnet.data.config import resolve_data
from fruitnet.device import torch_threads
from fruitnet.engine.trainer import train
from fruitnet.errors import AblationError, CheckpointError, TrainingError
from fruitnet.evaluation.validator import validate
from fruitnet.models.builder import build_model
from fruitnet.models.checkpoint import load_checkpoint
from fruitnet.models.complexity import FLOPS_CONVENTION, profile, weight_size_mb


def prepare_data(spec: Mapping[str, Any], out: Path) -> str:
    """The data YAML every variant uses; synthetic data is generated once under ``out/data``.

    With ``fraction`` it is the subset's YAML (:mod:`fruitnet.ablation.subset`).
    """
    data = resolve_data(spec.get("data"), out / "data")
    fraction = spec.get("fraction")
    return str(data if fraction is None else subset_data(data, fraction, out / "data"))


def write_trial_files(spec: Mapping[str, Any], variant: Variant, out: Path, data: str) -> Path:
    """``trials/<slug>/model.yaml`` and ``experiment.yaml``; returns the experiment path."""
    folder = out / "trials" / variant.slug
    folder.mkdir(parents=True, exist_ok=True)
    model_path = folder / "model.yaml"
    model_path.write_text(yaml.safe_dump(variant_model_yaml(spec, variant), sort_keys=False))
    scale = (variant.model or spec["model"]).get("scale")
    experiment = {
        "model": {"cfg": str(model_path.resolve()), **({"scale": scale} if scale else {})},
        "data": data,
        "train": {**(spec.get("train") or {}), "project": str((out / "runs").resolve()),
                  "exist_ok": True},
        "augment": dict(spec.get("augment") or {}),
    }  # fmt: skip
    path = folder / "experiment.yaml"
    path.write_text(yaml.safe_dump(experiment, sort_keys=False))
    return path


#: The memory format of trials whose YAML leaves ``train.channels_last`` at ``auto``.
CHANNELS_LAST = True


def trial_overrides(
    spec: Mapping[str, Any], variant: Variant, seed: int, threads: int | None = None
) -> list[str]:
    """The per-trial ``key=value`` overrides: seed, run name, torch threads, memory format.

    ``train.channels_last: auto`` (the default) would time both formats in each trial and keep
    the faster; the formats round differently and two trials probing at once can decide
    differently, so an ablation trains channels-last unless its YAML sets the format: the same
    seed gives the same numbers in every backend and on every re-run.
    """
    out = [f"train.seed={seed}", f"train.name={variant.slug}-s{seed}"]
    if not isinstance((spec.get("train") or {}).get("channels_last"), bool):
        out.append(f"train.channels_last={str(CHANNELS_LAST).lower()}")
    return out + ([f"train.threads={threads}"] if threads else [])


def result_path(out: Path, variant: Variant, seed: int | None) -> Path:
    name = "complexity.json" if seed is None else f"seed{seed}.json"
    return out / "trials" / variant.slug / name


def stamp_path(out: Path, variant: Variant, seed: int) -> Path:
    """Where the settings a trial's training run was started with are kept."""
    return result_path(out, variant, seed).with_suffix(".settings.json")


def stamp_settings(spec: dict[str, Any], variant: Variant, seed: int, out: Path) -> None:
    """Record the settings a trial's training is (about to be) started with (a dry run's
    training commands, or :func:`run_trial`); a stamp of other settings is an error."""
    stamp, settings = stamp_path(out, variant, seed), trial_settings(spec, variant, seed)
    if stamp.is_file():
        check_settings(json.loads(stamp.read_text()), settings, stamp, spec.get("source"))
    else:
        write_json(stamp, settings)


#: ``repeats``: rounds of the side-by-side timing of ``--rebench`` (the FPS spread).
BENCH_DEFAULTS = {"imgsz": 640, "runtime": "torch", "runs": 30, "warmup": 5, "repeats": 3}


def bench_settings(spec: dict[str, Any]) -> dict[str, Any]:
    out = {**BENCH_DEFAULTS, **(spec.get("benchmark") or {})}
    repeats = out["repeats"]
    if isinstance(repeats, bool) or not isinstance(repeats, int) or repeats < 1:
        raise AblationError(
            f"{spec.get('source')}: benchmark.repeats must be a positive integer, got {repeats!r}"
        )
    runtime = out["runtime"]
    out["runtimes"] = tuple(runtime.split(",")) if isinstance(runtime, str) else tuple(runtime)
    return out


def complexity(spec: dict[str, Any], variant: Variant) -> dict[str, Any]:
    """Params, GFLOPs (at the benchmark size) and fp16 weight MB of the untrained variant."""
    names = class_names(spec)
    model = build_model(variant_model_yaml(spec, variant), nc=len(names), names=names)
    info = profile(model, bench_settings(spec)["imgsz"])
    return {
        "params": int(info["params"]),
        "gflops": round(float(info["gflops"]), 3),
        "gflops_imgsz": info["imgsz"],
        "flops_convention": FLOPS_CONVENTION,
        "weight_mb": round(weight_size_mb(model), 3),
        "layers": [row[2] for row in variant_model_yaml(spec, variant)["backbone"]
                   + variant_model_yaml(spec, variant)["head"]],
    }  # fmt: skip


def trial_settings(spec: dict[str, Any], variant: Variant, seed: int | None) -> dict[str, Any]:
    """What a trial's numbers depend on; a stored trial is reused only if these are unchanged.

    The model enters as a digest of the variant's layer YAML; the benchmark settings are left out
    (speed is re-measured with ``--rebench``); ``fraction`` only when a subset is used (so trials
    made before it existed still match a full run).
    """
    model = json.dumps(variant_model_yaml(spec, variant), sort_keys=True, default=str)
    out: dict[str, Any] = {"model": hashlib.sha256(model.encode()).hexdigest()[:16],
                           "classes": class_names(spec)}  # fmt: skip
    if seed is None:
        return {**out, "gflops_imgsz": bench_settings(spec)["imgsz"]}
    out = {**out, "data": spec.get("data"), "train": spec.get("train") or {},
           "augment": spec.get("augment") or {}, "seed": seed}  # fmt: skip
    return out if spec.get("fraction") is None else {**out, "fraction": spec["fraction"]}


def check_settings(stored: dict[str, Any] | None, current: dict[str, Any], path: Path,
                   source: Any) -> None:  # fmt: skip
    """Raise if a finished trial at ``path`` was made with other settings than ``current``."""
    current = json.loads(json.dumps(current))  # as it reads back from the stored json
    if stored == current:
        return
    stored = stored or {}
    keys = sorted(k for k in current.keys() | stored.keys() if stored.get(k) != current.get(k))
    raise AblationError(
        f"{path}: made with other settings than {source} gives now (differing: "
        f"{', '.join(keys)}); use --out NEW_DIR, or delete {path.parent} to redo this trial"
    )


def _f(value: Any) -> float | None:
    return None if value is None else round(float(value), 5)


def summarize_metrics(metrics: dict[str, Any]) -> dict[str, Any]:
    """Overall and per-class P, R, mAP50, mAP50-95 (Ultralytics definitions) plus COCO mAP."""
    overall = {
        "P": _f(metrics.get("ul_precision")), "R": _f(metrics.get("ul_recall")),
        "mAP50": _f(metrics.get("ul_map50")), "mAP50-95": _f(metrics.get("ul_map50_95")),
        "coco_mAP50": _f(metrics.get("map50")), "coco_mAP50-95": _f(metrics.get("map50_95")),
    }  # fmt: skip
    per_class = {}
    for pc in (metrics.get("per_class") or {}).values():
        per_class[str(pc["name"])] = {
            "P": _f(pc.get("ul_precision", 0.0)), "R": _f(pc.get("ul_recall", 0.0)),
            "mAP50": _f(pc.get("ul_ap50", 0.0)), "mAP50-95": _f(pc.get("ul_ap50_95", 0.0)),
            "n_gt": int(pc.get("n_gt", 0)),
        }  # fmt: skip
    return {"overall": overall, "per_class": per_class}


def _trained(run_dir: Path, epochs: int) -> bool:
    last, best = run_dir / "weights" / "last.pt", run_dir / "weights" / "best.pt"
    if not (last.is_file() and best.is_file()):
        return False
    try:
        return int(load_checkpoint(last).get("epoch", -1)) >= epochs - 1
    except CheckpointError:
        return False


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Write ``data`` to ``path`` atomically (a reader never sees half a file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=1, ensure_ascii=False))
    os.replace(tmp, path)


def _speed_of(row: Any) -> dict[str, Any]:
    return {k: getattr(row, k) for k in ("fps", "infer_ms", "threads", "imgsz")}


def measure_speed(
    spec: dict[str, Any],
    weights: str | Path | list[str | Path],
    name: str | list[str],
    threads: int | None = None,
) -> dict[str, Any] | list[dict[str, Any]]:
    """FPS and inference ms per benchmarked runtime (``benchmark`` section of the spec).

    With lists of weights and names, all are timed side by side in one run (alternating blocks,
    :func:`fruitnet.benchmark.speed.benchmark_models`) and one dict per model is returned.
    """
    many = isinstance(weights, list)
    sources, names = (weights, name) if many else ([weights], [name])
    bench = bench_settings(spec)
    rows = benchmark_models(
        sources, imgsz=bench["imgsz"], runtimes=bench["runtimes"], runs=bench["runs"],
        warmup=bench["warmup"], threads=threads, names=names,
    )  # fmt: skip
    speeds = [{r.runtime: _speed_of(r) for r in rows if r.model == n} for n in names]
    return speeds if many else speeds[0]


def rebenchmark(spec: dict[str, Any], trials: list[tuple[dict[str, Any], Path]]) -> None:
    """Re-measure finished trials side by side in one run and rewrite their json (``--rebench``).

    Every trial is timed in each of ``benchmark.repeats`` rounds; its ``speed`` keeps the mean
    ``fps`` and ``infer_ms`` and the ``fps_rounds`` they come from.

    Args:
        trials: ``(result, json path)`` of each finished trial.
    """
    if not trials:
        return
    names = [f"{r['variant']} s{r['seed']}" for r, _ in trials]
    weights = [r["weights"] for r, _ in trials]
    rounds = [measure_speed(spec, weights, names) for _ in range(bench_settings(spec)["repeats"])]
    for i, (result, path) in enumerate(trials):
        mine = [speeds[i] for speeds in rounds]
        result["speed"] = {rt: {**mine[0][rt],
                                "fps": float(np.mean([s[rt]["fps"] for s in mine])),
                                "infer_ms": float(np.mean([s[rt]["infer_ms"] for s in mine])),
                                "fps_rounds": [s[rt]["fps"] for s in mine]}
                           for rt in mine[0]}  # fmt: skip
        write_json(path, result)


def run_trial(
    spec: dict[str, Any],
    variant: Variant,
    seed: int | None,
    out: Path,
    data: str | None,
    threads: int | None = None,
) -> dict[str, Any]:
    """Train (unless already trained), validate and benchmark one variant; write its json.

    With ``seed=None`` only the complexity columns are computed (``--no-train``). ``threads``:
    torch compute threads for the whole trial (training, validation, timing), whatever process
    or backend runs it (``None``: the trainer's choice).
    """
    with torch_threads(threads):
        return _run_trial(spec, variant, seed, out, data, threads)


def _run_trial(spec, variant, seed, out, data, threads) -> dict[str, Any]:
    settings = trial_settings(spec, variant, seed)
    result: dict[str, Any] = {
        "variant": variant.name, "seed": seed, "levels": variant.levels,
        "patches": variant.patches, "settings": settings, **complexity(spec, variant),
    }  # fmt: skip
    if seed is None:
        write_json(result_path(out, variant, None), result)
        return result
    experiment = write_trial_files(spec, variant, out, data)
    hyp = spec.get("train") or {}
    run_dir = out / "runs" / f"{variant.slug}-s{seed}"
    start = time.time()
    stamp = stamp_path(out, variant, seed)
    if _trained(run_dir, int(hyp.get("epochs", 30))):
        check_settings(json.loads(stamp.read_text()) if stamp.is_file() else None, settings,
                       run_dir, spec.get("source"))  # fmt: skip
    else:
        write_json(stamp, settings)
        try:
            trained = train(str(experiment), trial_overrides(spec, variant, seed, threads))
        except TrainingError as err:  # a non-finite loss: the same seed fails again, no retry
            result.update(status="failed", error=str(err))
            return result  # not written: a re-run tries again
        run_dir = trained.run_dir
    best = run_dir / "weights" / "best.pt"
    metrics = validate(best, data=data, imgsz=int(hyp.get("imgsz", 320)), batch=16)
    result.update(
        status="done",
        run_dir=str(run_dir),
        weights=str(best),
        threads=threads,
        seconds=round(time.time() - start, 1),
        **summarize_metrics(metrics),
        speed=measure_speed(spec, best, variant.name, threads),
    )
    write_json(result_path(out, variant, seed), result)
    return result
