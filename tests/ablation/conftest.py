"""Fixtures of the ablation tests: a tiny ablation that trains in seconds."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

TINY_MODEL = {
    "nc": 1,
    "backbone": [[-1, 1, "Conv", [8, 3, 2]], [-1, 1, "Conv", [16, 3, 2]],
                 [-1, 1, "Conv", [16, 3, 2]], [-1, 1, "Conv", [16, 3, 2]]],
    "head": [[[2, 3], 1, "Detect", ["nc"]]],
}  # fmt: skip


@pytest.fixture
def tiny_ablation(tmp_path: Path) -> Path:
    """A 2-variant (± SE) × 2-seed ablation of a 4-layer model: about a second per trial at 64²
    (``tmp_path/tiny_ablation.yaml``)."""
    (tmp_path / "tiny.yaml").write_text(yaml.safe_dump(TINY_MODEL))
    spec = {
        "name": "tiny",
        "model": {"cfg": str(tmp_path / "tiny.yaml")},
        "data": {"synthetic": {"kind": "apple", "train": 4, "val": 2, "imgsz": 64, "seed": 0}},
        "train": {"epochs": 1, "imgsz": 64, "batch": 2, "workers": 0, "plots": False,
                  "warmup_epochs": 0.0},
        "augment": {"mosaic": 0.0, "close_mosaic": 0},
        "seeds": [0, 1],
        "benchmark": {"imgsz": 64, "runtime": "torch", "runs": 2, "warmup": 0, "repeats": 2},
        "patches": {"se": [{"insert": {"after": 3, "row": [-1, 1, "SE", [4]]}}]},
        "factors": {"SE": {"off": [], "on": ["se"]}},
    }  # fmt: skip
    path = tmp_path / "tiny_ablation.yaml"
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return path
