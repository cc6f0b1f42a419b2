"""Ablation sweeps: model variants from declarative patches, trained and measured alike.

An ablation YAML names the base model, the experiment settings shared by every variant and the
variants, as a grid of ``factors`` or an explicit list of ``groups``::

    name: faster_se
    model: {cfg: yolov8.yaml, scale: n}
    data: {synthetic: {kind: apple, train: 200, val: 50, imgsz: 320, seed: 0}}  # or a data YAML
    train: {epochs: 5, imgsz: 320, batch: 16}     # experiment train section (same for all)
    augment: {mosaic: 1.0}                        # experiment augment section (same for all)
    seeds: [0]
    benchmark: {imgsz: 640, runtime: torch, runs: 30}
    patches:                                      # named lists of ablation_patch ops
      faster: [{replace: {layers: every C2f, module: C2fFaster}}]
      se: [{insert: {after: 9, row: [-1, 1, SE, [16]]}}]
    factors: {C2f-FasterBlock: {off: [], on: [faster]}, SE: {off: [], on: [se]}}
    # or: groups: [{name: baseline, patches: []}, {name: +SE, patches: [se]}, ...]
    per_class: true                               # per-class P, R, mAP50 columns

Every trial (variant × seed) writes ``trials/<variant>/model.yaml`` + ``experiment.yaml``, trains
through :func:`fruitnet.engine.trainer.train`, is validated (overall and per class P, R, mAP50,
mAP50-95, Ultralytics definitions) and benchmarked (params, GFLOPs, fp16 weight MB, FPS), and
stores ``trials/<variant>/seed<k>.json``; finished trials are skipped on re-run, unless the
settings they depend on (model, data, train, augment, seed) changed, which is an error, not a
silent reuse. The table is rewritten (``results.md``, ``results.csv``) as each trial finishes;
the Markdown renderer is :mod:`fruitnet.engine.ablation_table`.
"""

from __future__ import annotations

import copy
import itertools
import json
import os
import re
import shlex
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from fruitnet.config import ConfigError, find_config, load_yaml
from fruitnet.engine.ablation_patch import apply_patches

SPEC_KEYS = {"name", "description", "model", "data", "train", "augment", "seeds", "benchmark",
             "patches", "factors", "groups", "per_class", "reference"}  # fmt: skip
LEVEL_MARKS = {"off": "×", "on": "✓"}
TOOLS = Path(__file__).resolve().parents[2] / "tools"


class AblationError(ConfigError):
    """An ablation YAML that cannot be run (the message names the file and the key)."""


@dataclass
class Variant:
    """One model variant: its name, its factor levels (table columns) and its patches."""

    name: str
    levels: dict[str, str]
    patches: list[dict[str, Any]] = field(default_factory=list)

    @property
    def slug(self) -> str:
        return re.sub(r"[^A-Za-z0-9_.+-]+", "_", self.name).strip("_") or "variant"


def _override(spec: dict[str, Any], text: str, where: str) -> None:
    """Apply one ``dotted.key=value`` (value parsed as YAML) to the spec."""
    key, sep, value = text.partition("=")
    parts = key.strip().split(".")
    if not sep or not all(parts):
        raise AblationError(f"{where}: override {text!r} must be dotted.key=value")
    node = spec
    for part in parts[:-1]:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise AblationError(f"{where}: override {text!r}: {part!r} is not a mapping")
    node[parts[-1]] = yaml.safe_load(value)


def load_ablation(path: str | Path, overrides: Sequence[str] = ()) -> dict[str, Any]:
    """Read and check an ablation YAML (``yaml.safe_load``); ``source`` records its path.

    Args:
        path: The YAML (or its name in ``configs/ablations/``).
        overrides: ``dotted.key=value`` changes, e.g. ``train.epochs=3``.
    """
    path = find_config(path, "ablations")
    if not path.is_file():
        raise AblationError(
            f"{path}: ablation config not found (also looked in configs/ablations/)"
        )
    spec = load_yaml(path)
    where = str(path)
    for text in overrides:
        _override(spec, text, where)
    unknown = set(spec) - SPEC_KEYS
    if unknown:
        raise AblationError(
            f"{where}: unknown keys {sorted(unknown)}; expected {sorted(SPEC_KEYS)}"
        )
    if ("factors" in spec) == ("groups" in spec):
        raise AblationError(f"{where}: give exactly one of 'factors' (a grid) or 'groups' (a list)")
    model = spec.get("model")
    if isinstance(model, str):
        spec["model"] = {"cfg": model}
    if not isinstance(spec.get("model"), dict) or "cfg" not in spec["model"]:
        raise AblationError(
            f"{where}: 'model' must name the base config, e.g. {{cfg: yolov8.yaml}}"
        )
    spec.setdefault("name", path.stem)
    spec.setdefault("seeds", [0])
    spec["source"] = where
    names = {v.name for v in expand(spec)}  # validates factor levels, groups and patch names
    unknown_refs = set(spec.get("reference") or {}) - names
    if unknown_refs:
        raise AblationError(f"{where}: reference names unknown variants {sorted(unknown_refs)}; "
                            f"variants: {sorted(names)}")  # fmt: skip
    return spec


def _resolve_patches(spec: Mapping[str, Any], items: Any, where: str) -> list[dict[str, Any]]:
    library = spec.get("patches") or {}
    out = []
    for item in items or []:
        if isinstance(item, str):
            if item not in library:
                raise AblationError(f"{spec['source']}: {where}: unknown patch {item!r}; "
                                    f"defined: {', '.join(library) or 'none'}")  # fmt: skip
            out.extend(copy.deepcopy(library[item]))
        elif isinstance(item, Mapping):
            out.append(copy.deepcopy(dict(item)))
        else:
            raise AblationError(f"{spec['source']}: {where}: a patch is a name or a mapping")
    return out


def _variant_name(levels: list[tuple[str, str]]) -> str:
    """``baseline``, ``+SE``, ``+C2f-FasterBlock+SE``; other levels as ``factor=level``."""
    parts = [f"+{f}" if lv == "on" else f"{f}={lv}" for f, lv in levels if lv != "off"]
    return "".join(p if p.startswith("+") else f" {p}" for p in parts).strip() or "baseline"


def expand(spec: Mapping[str, Any]) -> list[Variant]:
    """The variants of an ablation: the grid of ``factors`` or the ``groups`` in order."""
    if "factors" in spec:
        factors = spec["factors"]
        if not isinstance(factors, Mapping) or not factors:
            raise AblationError(f"{spec['source']}: 'factors' maps a factor to its levels")
        grids = []
        for factor, levels in factors.items():
            if not isinstance(levels, Mapping) or not levels:
                raise AblationError(
                    f"{spec['source']}: factor {factor!r} needs levels {{off: [], on: [...]}}"
                )
            # YAML 1.1 reads unquoted on/off as booleans
            grids.append([(factor, ("on" if level else "off") if isinstance(level, bool) else level,
                           patches) for level, patches in levels.items()])  # fmt: skip
        variants = []
        for combo in itertools.product(*grids):
            name = _variant_name([(f, str(lv)) for f, lv, _ in combo])
            patches = [
                p for f, lv, items in combo for p in _resolve_patches(spec, items, f"{f}.{lv}")
            ]
            levels = {f: LEVEL_MARKS.get(str(lv), str(lv)) for f, lv, _ in combo}
            variants.append(Variant(name, levels, patches))
        return variants
    groups, library = spec["groups"], list(spec.get("patches") or {})
    if not isinstance(groups, list) or not groups:
        raise AblationError(f"{spec['source']}: 'groups' is a list of {{name, patches}}")
    variants = []
    for i, group in enumerate(groups):
        if not isinstance(group, Mapping) or "name" not in group:
            raise AblationError(f"{spec['source']}: groups[{i}] needs a 'name'")
        items = group.get("patches") or []
        used = {p for p in items if isinstance(p, str)}
        levels = {p: ("✓" if p in used else "×") for p in library}
        variants.append(
            Variant(str(group["name"]), levels, _resolve_patches(spec, items, group["name"]))
        )
    if len({v.slug for v in variants}) != len(variants):
        raise AblationError(f"{spec['source']}: group names must be distinct")
    return variants


def base_model_yaml(spec: Mapping[str, Any]) -> dict[str, Any]:
    from fruitnet.builder import load_model_yaml

    data, _, name_scale = load_model_yaml(spec["model"]["cfg"])
    data.pop("yaml_file", None)
    scale = spec["model"].get("scale") or name_scale
    if scale:
        data["scale"] = scale
    return data


def variant_model_yaml(spec: Mapping[str, Any], variant: Variant) -> dict[str, Any]:
    """The base model YAML with the variant's patches applied."""
    return apply_patches(base_model_yaml(spec), variant.patches)


def class_names(spec: Mapping[str, Any]) -> list[str]:
    """Class names of the ablation's data (without generating synthetic data)."""
    data = spec.get("data")
    if isinstance(data, Mapping) and "synthetic" in data:
        from fruitnet.data.synthetic import CLASSES

        return list(CLASSES[data["synthetic"].get("kind", "apple")])
    if data is None:
        return ["apple"]
    names = load_yaml(Path(str(data))).get("names") or {}
    return list(names.values()) if isinstance(names, Mapping) else list(names)


def prepare_data(spec: Mapping[str, Any], out: Path) -> str:
    """The data YAML every variant uses; synthetic data is generated once under ``out/data``."""
    data = spec.get("data")
    if data is None:
        from fruitnet.data import ensure_default_dataset

        return str(ensure_default_dataset())
    if isinstance(data, Mapping) and "synthetic" in data:
        from fruitnet.data.synthetic import generate_dataset

        # workers 1: in this process (a fork pool after torch's threads started can hang)
        s = {"kind": "apple", "train": 200, "val": 50, "imgsz": 320, "seed": 0, "workers": 1,
             **data["synthetic"]}  # fmt: skip
        folder = out / "data" / f"{s['kind']}-s{s['seed']}-{s['train']}x{s['val']}-{s['imgsz']}"
        if not (folder / "data.yaml").is_file():
            generate_dataset(folder, train=s["train"], val=s["val"], imgsz=s["imgsz"],
                             seed=s["seed"], kind=s["kind"], workers=s["workers"])  # fmt: skip
        return str((folder / "data.yaml").resolve())
    return str(Path(str(data)).resolve())


def write_trial_files(spec: Mapping[str, Any], variant: Variant, out: Path, data: str) -> Path:
    """``trials/<slug>/model.yaml`` and ``experiment.yaml``; returns the experiment path."""
    folder = out / "trials" / variant.slug
    folder.mkdir(parents=True, exist_ok=True)
    model_path = folder / "model.yaml"
    model_path.write_text(yaml.safe_dump(variant_model_yaml(spec, variant), sort_keys=False))
    experiment = {
        "model": {"cfg": str(model_path.resolve()), **({"scale": spec["model"]["scale"]}
                                                       if spec["model"].get("scale") else {})},
        "data": data,
        "train": {**(spec.get("train") or {}), "project": str((out / "runs").resolve()),
                  "exist_ok": True},
        "augment": dict(spec.get("augment") or {}),
    }  # fmt: skip
    path = folder / "experiment.yaml"
    path.write_text(yaml.safe_dump(experiment, sort_keys=False))
    return path


def trial_overrides(variant: Variant, seed: int, threads: int | None = None) -> list[str]:
    """The per-trial ``key=value`` overrides (seed and run name)."""
    out = [f"train.seed={seed}", f"train.name={variant.slug}-s{seed}"]
    return out + ([f"train.threads={threads}"] if threads else [])


def result_path(out: Path, variant: Variant, seed: int | None) -> Path:
    name = "complexity.json" if seed is None else f"seed{seed}.json"
    return out / "trials" / variant.slug / name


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
            train = ["python", str(TOOLS / "train.py"), str(experiment)]
            train += trial_overrides(variant, seed)
            measure = ["python", str(TOOLS / "ablate.py"), spec["source"], "--out", str(out),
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
    from fruitnet.engine.ablation_table import write_tables
    from fruitnet.engine.ablation_trial import check_settings, run_trial, trial_settings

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
        from fruitnet.engine.ablation_trial import rebenchmark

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
