"""Declarative patches of Ultralytics-style model YAMLs, for ablation variants.

A patch is a one-key mapping; ``layers`` selects rows of the *base* YAML by index (``9``,
``[0, 1, 3]``), by current module name (``"every C2f"`` / ``"C2f"``) or both with a section
(``{module: Conv, section: backbone}``):

* ``replace: {layers: "every C2f", module: C2fFaster}`` — change the module type (args kept);
* ``insert: {after: [11, 14], row: [-1, 1, CBAM, [16, 7]]}`` — add a row after each selected
  layer. The new module is spliced into that layer's output: every later row that read the layer
  (``-1`` of the next row, absolute indices, Detect's list) now reads the inserted module, and all
  later ``from`` indices are shifted;
* ``set: {layers: [2], arg: 1, value: false}`` — change one argument (list position or keyword),
  or ``repeats`` with ``arg: repeats``.

Patches compose: indices always refer to the base YAML, so ``ECA`` then ``CA`` inserts in the
same places as ``CA`` then ``ECA``. :func:`apply_patches` returns a new YAML mapping; the input is
not modified.

Example:
    >>> base = load_model_yaml("yolov8.yaml")[0]
    >>> se = apply_patches(base, [{"insert": {"after": 9, "row": [-1, 1, "SE", [16]]}}])
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from typing import Any

from fruitnet.errors import PatchError

OPS = ("replace", "insert", "set")
SECTIONS = ("backbone", "head")


class _Graph:
    """Rows of a model YAML with, for each, its base index (None for inserted rows)."""

    def __init__(self, data: Mapping[str, Any]) -> None:
        self.backbone_len = len(data.get("backbone") or [])
        self.rows = [list(r) for r in (data.get("backbone") or []) + (data.get("head") or [])]
        self.origin: list[int | None] = list(range(len(self.rows)))
        self.section = [SECTIONS[i >= self.backbone_len] for i in range(len(self.rows))]

    def position(self, base_index: int) -> int:
        try:
            return self.origin.index(base_index)
        except ValueError:
            raise PatchError(f"layer {base_index} is not in the base model") from None

    def select(self, spec: Any, what: str) -> list[int]:
        """Current positions of the selected rows (see module docstring)."""
        module, section, indices = None, None, None
        if isinstance(spec, bool):
            raise PatchError(f"{what}: a layer selector cannot be a bool")
        if isinstance(spec, int):
            indices = [spec]
        elif isinstance(spec, str):
            module = spec.removeprefix("every ").strip()
        elif isinstance(spec, Sequence) and all(isinstance(i, int) for i in spec):
            indices = list(spec)
        elif isinstance(spec, Mapping):
            module, section = spec.get("module"), spec.get("section")
            indices = [spec["index"]] if isinstance(spec.get("index"), int) else spec.get("index")
        else:
            raise PatchError(f"{what}: cannot select layers with {spec!r}")
        if section is not None and section not in SECTIONS:
            raise PatchError(f"{what}: section must be one of {SECTIONS}, got {section!r}")
        if indices is not None:
            n = self.origin.count(None)
            n_base = len(self.rows) - n
            bad = [i for i in indices if not 0 <= i < n_base]
            if bad:
                raise PatchError(f"{what}: layer {bad[0]} out of range (base has {n_base} layers)")
            picked = [self.position(i) for i in indices]
        else:
            picked = list(range(len(self.rows)))
        out = [
            p
            for p in picked
            if (module is None or self.rows[p][2] == module)
            and (section is None or self.section[p] == section)
        ]
        if not out:
            raise PatchError(f"{what}: no layer matches {spec!r}")
        return sorted(set(out))

    def insert_after(self, position: int, row: list) -> None:
        """Insert ``row`` at ``position + 1``; re-point and shift every later ``from``."""
        new = position + 1

        def remap(target: int) -> int:
            return target + 1 if target >= position else target  # readers of `position` → new

        for j in range(new, len(self.rows)):
            f = self.rows[j][0]
            targets = f if isinstance(f, list) else [f]
            mapped = []
            for t in targets:
                absolute = j + t if t < 0 else t
                moved = remap(absolute)
                mapped.append(
                    -1 if t == -1 and moved == j else (moved - (j + 1) if t < 0 else moved)
                )
            self.rows[j][0] = mapped if isinstance(f, list) else mapped[0]
        self.rows.insert(new, copy.deepcopy(list(row)))
        self.origin.insert(new, None)
        self.section.insert(new, self.section[position])
        if self.section[position] == "backbone":
            self.backbone_len += 1

    def to_yaml(self, data: Mapping[str, Any]) -> dict[str, Any]:
        out = copy.deepcopy(dict(data))
        out["backbone"] = [list(r) for r in self.rows[: self.backbone_len]]
        out["head"] = [list(r) for r in self.rows[self.backbone_len :]]
        return out


def _one_key(patch: Any) -> tuple[str, Mapping[str, Any]]:
    if not isinstance(patch, Mapping) or len(patch) != 1:
        raise PatchError(f"a patch is a one-key mapping ({', '.join(OPS)}: ...), got {patch!r}")
    ((op, body),) = patch.items()
    if op not in OPS:
        raise PatchError(f"unknown patch {op!r}; use one of {', '.join(OPS)}")
    if not isinstance(body, Mapping):
        raise PatchError(f"{op}: expected a mapping of options, got {body!r}")
    return op, body


def _require(body: Mapping[str, Any], op: str, *keys: str) -> None:
    missing = [k for k in keys if k not in body]
    if missing:
        raise PatchError(f"{op}: missing {', '.join(missing)} (have {', '.join(body) or 'none'})")


def apply_patch(graph: _Graph, patch: Mapping[str, Any]) -> None:
    """Apply one patch to ``graph`` in place."""
    op, body = _one_key(patch)
    if op == "replace":
        _require(body, op, "layers", "module")
        for p in graph.select(body["layers"], op):
            graph.rows[p][2] = str(body["module"])
    elif op == "insert":
        _require(body, op, "after", "row")
        row = body["row"]
        if not isinstance(row, list) or len(row) not in (3, 4) or row[0] != -1:
            raise PatchError(f"insert: row must be [-1, repeats, module, args], got {row!r}")
        for p in sorted(graph.select(body["after"], op), reverse=True):
            graph.insert_after(p, row)
    else:
        _require(body, op, "layers", "arg", "value")
        for p in graph.select(body["layers"], op):
            row = graph.rows[p]
            if body["arg"] == "repeats":
                row[1] = body["value"]
                continue
            if len(row) == 3:
                row.append([])
            args, key = row[3], body["arg"]
            if isinstance(args, list) and isinstance(key, int) and 0 <= key < len(args):
                args[key] = body["value"]
            elif isinstance(args, Mapping) and isinstance(key, str):
                args[key] = body["value"]
            else:
                raise PatchError(f"set: layer {p} ({row[2]}) has no argument {key!r} in {args!r}")


def apply_patches(data: Mapping[str, Any], patches: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """A copy of model YAML ``data`` with ``patches`` applied in order (module docstring)."""
    graph = _Graph(data)
    for patch in patches:
        apply_patch(graph, patch)
    return graph.to_yaml(data)
