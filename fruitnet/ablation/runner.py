"""Running an ablation: every variant × seed trained, measured and tabulated, or one command
per trial for a scheduler (``--dry-run``).

Trials run one after another or in a process pool (``jobs``); finished trials are skipped on a
re-run unless the settings they depend on changed (an error, not a silent reuse). The tables
(``results.md``, ``results.csv``, :mod:`fruitnet.ablation.table`) are rewritten as each trial
finishes. The YAML format is described in :mod:`fruitnet.ablation.spec`.
"""

from __future__ import annotations

import json
import os
import shlex
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from fruitnet.ablation.spec import Variant, expand, load_ablation
from fruitnet.ablation.table import write_tables
from fruitnet.ablation.trial import (
    check_settings,
    prepare_data,
    rebenchmark,
    result_path,
    run_trial,
    trial_overrides,
    trial_settings,
    write_trial_files,
)
from fruitnet.errors import AblationError

#: The ``fruitnet`` command as this interpreter runs it (a dry run's lines work without tools/).
CLI = (sys.executable, "-m", "fruitnet")


def dry_run_commands(
    spec: Mapping[str, Any], out: Path, seeds: Sequence[int], overrides: Sequence[str] = ()
) -> list[str]:
    """One self-contained shell line per trial: train, then evaluate + benchmark into the json."""
    data = prepare_data(spec, out)
    sets = [x for o in overrides for x in ("--set", o)]
    lines = []
    for variant in expand(spec):
        experiment = write_trial_files(spec, variant, out, data)
        for seed in seeds:
            train = [*CLI, "train", str(experiment), *trial_overrides(variant, seed)]
            measure = [*CLI, "ablate", spec["source"], "--out", str(out),
                       "--trial", variant.name, "--seeds", str(seed), *sets]  # fmt: skip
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
    rebench: bool = False,
    log: Callable[[str], None] = print,
) -> list[dict[str, Any]]:
    """Run (or continue) an ablation; returns the finished trial results.

    Args:
        path: Ablation YAML.
        out: Output folder (default ``runs/ablations/<name>``).
        seeds: Seeds (default: the YAML's ``seeds``).
        train: False: complexity columns only (params, GFLOPs, weight MB), no training.
        jobs: Trials run in parallel (separate processes; threads split between them).
        only: Run just this variant (name or slug).
        overrides: ``dotted.key=value`` changes of the YAML (``train.epochs=3``).
        rebench: Re-measure the speed of every finished trial now, all side by side in one run
            (inference timed in alternating blocks), and update their json.
        log: Progress messages.
    """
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
    data = prepare_data(spec, out) if train else None
    todo, results = [], []
    for variant in variants:
        for seed in seeds if train else [None]:
            done = result_path(out, variant, seed)
            if done.is_file():
                result = json.loads(done.read_text())
                check_settings(result.get("settings"), trial_settings(spec, variant, seed), done,
                               spec["source"])  # fmt: skip
                results.append(result)
                log(f"skip {variant.name} seed {seed}: {done} exists")
            else:
                todo.append((variant, seed))
    threads = max(1, (os.cpu_count() or 1) // max(jobs, 1)) if jobs > 1 else None
    for result in _run_all(spec, todo, out, data, threads, jobs, run_trial):
        results.append(result)
        write_tables(spec, variants, results, out)
        done = result_path(out, _by_name(variants, result["variant"]), result["seed"])
        log(f"{result.get('status', 'done')} {result['variant']} seed {result['seed']}: {done}")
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


def _run_all(spec, todo, out, data, threads, jobs, run_trial):
    if jobs <= 1 or len(todo) <= 1:
        for variant, seed in todo:
            yield run_trial(spec, variant, seed, out, data, threads)
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    with ProcessPoolExecutor(jobs, mp_context=mp.get_context("spawn")) as pool:
        futures = [pool.submit(run_trial, spec, v, s, out, data, threads) for v, s in todo]
        for future in as_completed(futures):
            yield future.result()
