"""Ablation specs: the YAML that names a base model, shared settings and the variants.

An ablation YAML names the base model, the experiment settings shared by every variant and the
variants, as a grid of ``factors`` or an explicit list of ``groups``::

    name: faster_se
    model: {cfg: yolov8.yaml, scale: n}
    data: {synthetic: {kind: apple, train: 200, val: 50, imgsz: 320, seed: 0}}  # or a data YAML
    train: {epochs: 5, imgsz: 320, batch: 16}     # experiment train section (same for all)
    augment: {mosaic: 1.0}                        # experiment augment section (same for all)
    seeds: [0]                                    # or --seeds 0,1,2: mean ± std, CI, paired test
    fraction: 0.25                                # optional: a fixed subset of the train images
    benchmark: {imgsz: 640, runtime: torch, runs: 30, repeats: 3}  # repeats: --rebench rounds
    patches:                                      # named lists of ablation_patch ops
      faster: [{replace: {layers: every C2f, module: C2fFaster}}]
      se: [{insert: {after: 9, row: [-1, 1, SE, [16]]}}]
    factors: {C2f-FasterBlock: {off: [], on: [faster]}, SE: {off: [], on: [se]}}
    # or: groups: [{name: baseline, patches: []}, {name: +SE, patches: [se]}, ...]
    # a group may name its own model (a model-zoo comparison such as seed 001's Table 7):
    #     groups: [{name: yolov8n, model: {cfg: yolov8.yaml, scale: n}}, ...]
    per_class: true                               # per-class P, R, mAP50 columns

Every trial (variant × seed) writes ``trials/<variant>/model.yaml`` + ``experiment.yaml``, trains
through :func:`fruitnet.engine.trainer.train`, is validated (overall and per class P, R, mAP50,
mAP50-95, Ultralytics definitions) and benchmarked (params, GFLOPs, fp16 weight MB, FPS), and
stores ``trials/<variant>/seed<k>.json``; finished trials are skipped on re-run, unless the
settings they depend on (model, data, fraction, train, augment, seed) changed, which is an
error, not a silent reuse. The table is rewritten (``results.md``, ``results.csv``) as each
trial finishes; the Markdown renderer is :mod:`fruitnet.ablation.table`.
"""

from __future__ import annotations

import copy
import itertools
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fruitnet.ablation.patch import apply_patches
from fruitnet.ablation.subset import check_fraction
from fruitnet.config import apply_overrides, load_yaml, resolve_config
from fruitnet.data.config import data_names
from fruitnet.errors import AblationError, ConfigError
from fruitnet.models.builder import load_model_yaml

#: What a variant slug (its folder name) keeps of its name; other runs become ``_``.
_SLUG_UNSAFE = re.compile(r"[^A-Za-z0-9_.+-]+")
SPEC_KEYS = {"name", "description", "model", "data", "train", "augment", "seeds", "benchmark",
             "patches", "factors", "groups", "per_class", "reference", "fraction"}  # fmt: skip
LEVEL_MARKS = {"off": "×", "on": "✓"}


@dataclass
class Variant:
    """One model variant: its name, its factor levels (table columns) and its patches."""

    name: str
    levels: dict[str, str]
    patches: list[dict[str, Any]] = field(default_factory=list)
    #: The group's own base model ``{cfg, scale}``; ``None`` uses the spec's ``model``.
    model: dict[str, Any] | None = None

    @property
    def slug(self) -> str:
        """The variant's folder name: one path component, never ``.`` or ``..`` (those names
        are refused by :func:`expand`)."""
        slug = _SLUG_UNSAFE.sub("_", self.name).strip("_")
        return slug if slug.strip(".") else "variant"


def check_folder_name(value: Any, key: str, where: str) -> str:
    """``value`` as the name of one folder inside the output folder (the ablation's ``name``).

    Raises:
        AblationError: Naming ``where``, ``key`` and the value, for a value that is not a string
            (or number), is empty, is ``.`` or ``..``, or holds a path separator.
    """
    if isinstance(value, bool) or not isinstance(value, (str, int, float)):
        raise AblationError(f"{where}: {key} {value!r} must be a string (a folder name)")
    text = str(value)
    if not text.strip() or not text.strip(".") or any(c in text for c in "/\\\0"):
        raise AblationError(
            f"{where}: {key} {value!r} must be one folder name (not empty, '.' or '..', no '/' "
            "or '\\'); use --out to choose where the results go"
        )
    return text


def load_ablation(path: str | Path, overrides: Sequence[str] = ()) -> dict[str, Any]:
    """Read and check an ablation YAML (``yaml.safe_load``); ``source`` records its path.

    Args:
        path: The YAML (or its name in ``configs/ablations/``).
        overrides: ``dotted.key=value`` changes, e.g. ``train.epochs=3``.

    Raises:
        AblationError: An unusable file, key or reference; a ``name`` that is not one folder
            name (:func:`check_folder_name`) or a group name that cannot name a folder, so that
            nothing is ever written outside the output folder.
    """
    path, _ = resolve_config(path, "ablations")
    where = str(path)
    try:
        spec = apply_overrides(load_yaml(path), overrides)
    except ConfigError as err:
        raise AblationError(f"{where}: {err}") from None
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
    spec["name"] = check_folder_name(spec.get("name", path.stem), "name", where)
    spec.setdefault("seeds", [0])
    if spec.get("fraction") is not None:
        spec["fraction"] = check_fraction(spec["fraction"], where)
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
        if not _SLUG_UNSAFE.sub("_", str(group["name"])).strip("_").strip("."):  # "", ".", ".."
            raise AblationError(
                f"{spec['source']}: groups[{i}].name {group['name']!r} cannot name a folder; use "
                "letters, digits or - _ + . (not only dots)"
            )
        items = group.get("patches") or []
        used = {p for p in items if isinstance(p, str)}
        levels = {p: ("✓" if p in used else "×") for p in library}
        unknown = set(group) - {"name", "patches", "model"}
        if unknown:
            raise AblationError(f"{spec['source']}: groups[{i}]: unknown keys {sorted(unknown)}; "
                                "expected name, patches, model")  # fmt: skip
        variants.append(
            Variant(
                str(group["name"]),
                levels,
                _resolve_patches(spec, items, group["name"]),
                _group_model(spec, group.get("model"), i),
            )
        )
    if len({v.slug for v in variants}) != len(variants):
        raise AblationError(f"{spec['source']}: group names must be distinct")
    return variants


def _group_model(spec: Mapping[str, Any], model: Any, i: int) -> dict[str, Any] | None:
    if model is None:
        return None
    if isinstance(model, str):
        model = {"cfg": model}
    if not isinstance(model, Mapping) or "cfg" not in model or set(model) - {"cfg", "scale"}:
        raise AblationError(f"{spec['source']}: groups[{i}].model must be {{cfg: NAME.yaml"
                            f"[, scale: n]}}, got {model!r}")  # fmt: skip
    return dict(model)


def base_model_yaml(
    spec: Mapping[str, Any], model: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """The base model's YAML mapping (``model`` or the spec's), with its scale (or the one in
    its name) set."""
    model = model or spec["model"]
    source = spec.get("source")
    base_dir = Path(source).parent if source else None
    data, _, name_scale = load_model_yaml(model["cfg"], base_dir)
    data.pop("yaml_file", None)
    scale = model.get("scale") or name_scale
    if scale:
        data["scale"] = scale
    return data


def variant_model_yaml(spec: Mapping[str, Any], variant: Variant) -> dict[str, Any]:
    """The variant's base model YAML (its group's own model, else the spec's) with its
    patches applied."""
    return apply_patches(base_model_yaml(spec, variant.model), variant.patches)


def class_names(spec: Mapping[str, Any]) -> list[str]:
    """Class names of the ablation's data (without generating synthetic data)."""
    return data_names(spec.get("data"))
