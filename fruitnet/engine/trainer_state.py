"""What a training run keeps on disk besides its logs: run folders, seeds, RNG and resume state."""

from __future__ import annotations

import os
import random
import re
from pathlib import Path
from typing import Any

import numpy as np
import torch

from fruitnet.device import available_cores


def increment_run_dir(project: str | Path, name: str | None, exist_ok: bool = False) -> Path:
    """``project/name`` (default ``exp``), or the next free ``name2``, ``name3``, ... (created)."""
    project = Path(project)
    base = name or "exp"
    path = project / base
    if path.exists() and not exist_ok:
        pattern = re.compile(rf"^{re.escape(base)}(\d+)$")
        taken = [int(m.group(1)) for p in project.iterdir() if (m := pattern.match(p.name))]
        n = max([1, *taken]) + 1
        path = project / f"{base}{n}"
        while path.exists():
            n += 1
            path = project / f"{base}{n}"
    path.mkdir(parents=True, exist_ok=True)
    return path


def init_seeds(seed: int) -> None:
    """Seed ``random``, ``numpy`` and ``torch`` (all devices)."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def rng_state() -> dict[str, Any]:
    """RNG states as weights-only-loadable values (tensors, lists, ints)."""
    np_state = np.random.get_state()
    state = {
        "torch": torch.get_rng_state(),
        "numpy": [np_state[0], torch.from_numpy(np_state[1].astype(np.int64)), *np_state[2:]],
        "python": _to_lists(random.getstate()),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore what :func:`rng_state` saved."""
    torch.set_rng_state(state["torch"])
    kind, keys, *rest = state["numpy"]
    np.random.set_state((kind, keys.numpy().astype(np.uint32), *rest))
    random.setstate(_to_tuples(state["python"]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _to_lists(value: Any) -> Any:
    return [_to_lists(v) for v in value] if isinstance(value, (tuple, list)) else value


def _to_tuples(value: Any) -> Any:
    return tuple(_to_tuples(v) for v in value) if isinstance(value, list) else value


def find_last_checkpoint(target: str | Path | None, project: str | Path = "runs/train") -> Path:
    """The ``last.pt`` to resume: a given file, a run folder's, or the newest under ``project``.

    Raises:
        FileNotFoundError: Nothing to resume.
    """
    if target:
        path = Path(target)
        if path.is_dir():
            path = path / "weights" / "last.pt"
        if not path.is_file():
            raise FileNotFoundError(f"--resume: no checkpoint at {path}")
        return path
    found = sorted(Path(project).glob("*/weights/last.pt"), key=os.path.getmtime)
    if not found:
        raise FileNotFoundError(f"--resume: no run with weights/last.pt under {project}")
    return found[-1]


def auto_workers(value: int | str, world_size: int = 1) -> int:
    """Loader workers: an int as given; ``"auto"`` = ``min(8, cores per process // 2)``.

    On 2 cores that is 1 worker beside 2 compute threads (measurements: ``docs/cpu.md``).
    """
    if value != "auto":
        return int(value)
    per_process = available_cores() // max(world_size, 1)
    return min(8, per_process // 2)
