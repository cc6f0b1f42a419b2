"""Running an ablation: every variant × seed trained, measured and tabulated, or one command
per trial for a scheduler (``--dry-run``).

Trials run one after another, in a local process pool (``jobs``) or as Ray tasks
(``backend="ray"``, :mod:`fruitnet.ablation.backends`), always through :func:`run_trial` with the
same threads per trial; a trial that raises is retried once, and if it fails again it is
reported in the table while the others go on. Finished trials are skipped on a re-run unless the
settings they depend on changed (an error, not a silent reuse). The tables (``results.md``,
``results.csv``, :mod:`fruitnet.ablation.table`) are rewritten as each trial finishes. The YAML
format is described in :mod:`fruitnet.ablation.spec`.
"""

from __future__ import annotations

import json
import shlex
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from fruitnet.ablation.backends import Backend, make_backend
from fruitnet.ablation.spec import Variant, expand, load_ablation
from fruitnet.ablation.table import write_tables
from fruitnet.ablation.trial import (
    check_settings,
    prepare_data,
    rebenchmark,
    result_path,
    run_trial,
    stamp_settings,
    trial_overrides,
    trial_settings,
    write_trial_files,
)
from fruitnet.device import available_cores
from fruitnet.errors import AblationError

#: The ``fruitnet`` command as this interpreter runs it (a dry run's lines work without tools/).
CLI = (sys.executable, "-m", "fruitnet")


def dry_run_commands(
    spec: Mapping[str, Any], out: Path, seeds: Sequence[int], overrides: Sequence[str] = (),
    threads: int | None = None,
) -> list[str]:  # fmt: skip
    """One self-contained shell line per trial: train, then evaluate + benchmark into the json.

    ``threads``: pin each trial's torch threads (``train.threads``; default: the trainer's).
    """
    data = prepare_data(spec, out)
    sets = [x for o in overrides for x in ("--set", o)]
    lines = []
    for variant in expand(spec):
        experiment = write_trial_files(spec, variant, out, data)
        for seed in seeds:
            stamp_settings(spec, variant, seed, out)  # what the measuring step checks
            train = [*CLI, "train", str(experiment), *trial_overrides(spec, variant, seed, threads)]
            measure = [*CLI, "ablate", spec["source"], "--out", str(out),
                       "--trial", variant.name, "--seeds", str(seed), *sets,
                       *(["--cpus-per-trial", str(threads)] if threads else [])]  # fmt: skip
            lines.append(f"{shlex.join(train)} && {shlex.join(measure)}")
    return lines


def run_ablation(
    path: str | Path,
    out: str | Path | None = None,
    *,
    seeds: Sequence[int] | None = None,
    train: bool = True,
    jobs: int = 1,
    only: str | None = None,
    overrides: Sequence[str] = (),
    fraction: float | None = None,
    rebench: bool = False,
    backend: str | Backend = "local",
    address: str | None = None,
    cpus_per_trial: int | None = None,
    gpus_per_trial: float = 0,
    log: Callable[[str], None] = print,
) -> list[dict[str, Any]]:
    """Run (or continue) an ablation; returns the trial results (finished and failed).

    Args:
        path: Ablation YAML.
        out: Output folder (default ``runs/ablations/<name>``).
        seeds: Seeds (default: the YAML's ``seeds``); every variant runs once per seed.
        train: False: complexity columns only (params, GFLOPs, weight MB), no training.
        jobs: Trials run at a time on this machine (processes, or Ray tasks on a local Ray).
        only: Run just this variant (name or slug).
        overrides: ``dotted.key=value`` changes of the YAML (``train.epochs=3``).
        fraction: Train on this fraction of the training images (``fraction=F`` override;
            :mod:`fruitnet.ablation.subset`).
        rebench: Re-measure the speed of every finished trial now, all side by side in one run
            (inference timed in alternating blocks, ``benchmark.repeats`` rounds), and update
            their json.
        backend: ``local`` (this process, or a pool of ``jobs`` processes), ``ray``, or a
            :class:`~fruitnet.ablation.backends.Backend`.
        address: Ray cluster to run on (default: a local Ray instance).
        cpus_per_trial: Torch threads of each trial, and the CPUs a Ray task asks for (default:
            this machine's cores // ``jobs``); the same in every backend, so a seed gives the
            same numbers wherever its trial runs.
        gpus_per_trial: GPUs a Ray task asks for.
        log: Progress messages.
    """
    if fraction is not None:
        overrides = [*overrides, f"fraction={fraction}"]
    spec = load_ablation(path, overrides)
    out = Path(out or Path("runs") / "ablations" / spec["name"])
    out.mkdir(parents=True, exist_ok=True)
    (out / "ablation.yaml").write_text(
        yaml.safe_dump({k: v for k, v in spec.items()}, sort_keys=False)
    )
    seeds = list(seeds if seeds is not None else spec["seeds"])
    variants = expand(spec)
    if only is not None:
        variants = [v for v in variants if only in (v.name, v.slug)]
        if not variants:
            raise AblationError(f"{spec['source']}: no variant named {only!r}")
    cpus = cpus_per_trial or max(1, available_cores() // max(jobs, 1))
    if isinstance(backend, str):
        backend = make_backend(backend, jobs=jobs, address=address, cpus=cpus, gpus=gpus_per_trial)
    data = prepare_data(spec, out) if train else None
    todo, results = [], []
    for seed in seeds if train else [None]:  # seed-major: every variant has a row early
        for variant in variants:
            done = result_path(out, variant, seed)
            if done.is_file():
                result = json.loads(done.read_text())
                check_settings(result.get("settings"), trial_settings(spec, variant, seed), done,
                               spec["source"])  # fmt: skip
                results.append(result)
                log(f"skip {variant.name} seed {seed}: {done} exists")
            else:
                todo.append((variant, seed))
    if todo:
        log(
            f"{len(todo)} trial{'s' * (len(todo) != 1)} on {backend.name}"
            + (f" ({cpus} threads each)" if train else "")
        )
    threads = cpus if train else None  # complexity columns do not depend on the threads
    tasks = [(spec, variant, seed, out, data, threads) for variant, seed in todo]
    for outcome in backend.run(run_trial, tasks, log):
        variant, seed = todo[outcome.index]
        done = result_path(out, variant, seed)
        if outcome.ok:
            result = outcome.result
            status = result.get("status", "done")
            log(f"{status} {variant.name} seed {seed}: {result.get('error') or done}")
        else:
            result = {"variant": variant.name, "seed": seed, "levels": variant.levels,
                      "status": "failed", "error": outcome.error,
                      "attempts": outcome.attempts}  # fmt: skip
            log(f"failed {variant.name} seed {seed} ({outcome.attempts} tries): {outcome.error}")
        results.append(result)
        write_tables(spec, variants, results, out)
    if rebench:
        done = [(r, result_path(out, _by_name(variants, r["variant"]), r["seed"]))
                for r in results if r.get("status") == "done"]  # fmt: skip
        rebenchmark(spec, done)
        for result, _ in done:
            log(f"re-benchmarked {result['variant']} seed {result['seed']}: {result['speed']}")
    write_tables(spec, variants, results, out)
    return results


def _by_name(variants: list[Variant], name: str) -> Variant:
    return next(v for v in variants if v.name == name)
