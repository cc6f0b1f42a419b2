"""What a training run keeps on disk besides its logs: run folders, seeds, RNG and resume state.

Every write failure is reported as an ``OSError`` whose one-line message names the path, the
cause and the fix (:func:`write_error`); a run that fails before its first checkpoint leaves no
folder behind (:func:`remove_unfinished_run`).
"""

from __future__ import annotations

import errno
import os
import random
import re
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml

from fruitnet.config import Override
from fruitnet.device import available_cores
from fruitnet.engine.experiment import resume_experiment
from fruitnet.errors import CheckpointError, ConfigError
from fruitnet.models.checkpoint import load_checkpoint

#: What :func:`~fruitnet.models.checkpoint.save_checkpoint` writes before its atomic rename.
TEMP_PATTERN = ".*.tmp"
#: What :meth:`~fruitnet.engine.trainer.Trainer.open_run` writes into a new run folder.
RUN_FILES = ("config.yaml", "results.csv")


def increment_run_dir(project: str | Path, name: str | None, exist_ok: bool = False) -> Path:
    """``project/name`` (default ``exp``), or the next free ``name2``, ``name3``, ... (created).

    Raises:
        OSError: The folder cannot be created (message: the path, the cause and the fix).
    """
    return new_run_dir(project, name, exist_ok)[0]


def new_run_dir(project: str | Path, name: str | None, exist_ok: bool = False) -> tuple[Path, bool]:
    """:func:`increment_run_dir` and whether the folder is new (only a new one is removed when
    the run fails before its first checkpoint).

    Raises:
        OSError: The folder cannot be created (message: the path, the cause and the fix).
    """
    project = Path(project)
    base = name or "exp"
    path = project / base
    try:
        if path.exists() and not exist_ok:
            pattern = re.compile(rf"^{re.escape(base)}(\d+)$")
            taken = [int(m.group(1)) for p in project.iterdir() if (m := pattern.match(p.name))]
            n = max([1, *taken]) + 1
            path = project / f"{base}{n}"
            while path.exists():
                n += 1
                path = project / f"{base}{n}"
        created = not path.is_dir()
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise write_error(path, err, "create the run folder") from None
    return path, created


def check_project(project: str | Path) -> None:
    """Refuse a ``project`` folder that cannot be created or written, without creating it.

    Raises:
        OSError: The first existing folder above it is a file or is not writable.
    """
    path = Path(project)
    existing = next((p for p in (path, *path.parents) if p.exists()), None)
    if existing is None:
        return
    if not existing.is_dir():
        err = NotADirectoryError(errno.ENOTDIR, os.strerror(errno.ENOTDIR))
        raise write_error(path, err, "create the run folder under")
    if not os.access(existing, os.W_OK | os.X_OK):
        err = PermissionError(errno.EACCES, os.strerror(errno.EACCES))
        raise write_error(
            path if existing == path else existing, err, "create the run folder under"
        )


def prepare_run_dir(run_dir: Path, cfg: dict[str, Any]) -> None:
    """Create ``run_dir/weights`` without stale ``.*.tmp`` files of killed checkpoint writes
    (their count is printed) and write ``config.yaml`` (whole or not at all).

    Raises:
        OSError: From :func:`write_error`.
    """
    weights = run_dir / "weights"
    try:
        weights.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise write_error(weights, err, "create") from None
    removed = remove_stale_temp_files(weights)
    if removed:
        print(f"removed {removed} stale temporary file(s) of interrupted checkpoint writes "
              f"from {weights}", flush=True)  # fmt: skip
    write_text_atomic(run_dir / "config.yaml", yaml.safe_dump(cfg, sort_keys=False))


def write_error(path: str | Path, err: OSError, what: str = "write") -> OSError:
    """A one-line ``OSError`` for a failed write: the path, the cause, and what to do.

    A path under a regular file (``--project notes.txt/runs``) names that file.
    """
    path = Path(path)
    cause = err.strerror or str(err) or type(err).__name__
    blocker = next((p for p in path.parents if p.is_file()), None)
    if blocker is not None:
        cause += f" ({blocker} is a file)"
    return OSError(
        f"cannot {what} {path}: {cause}; make sure the folder is writable and the disk has "
        "space, or choose another --project"
    )


def write_text_atomic(path: Path, text: str) -> None:
    """Write a small text file whole or not at all (temporary file, then ``os.replace``).

    Raises:
        OSError: From :func:`write_error`.
    """
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "w", newline="") as fh:
            fh.write(text)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except OSError as err:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        raise write_error(path, err) from None


def remove_stale_temp_files(weights: Path) -> int:
    """Delete what killed checkpoint writes left in ``weights/`` (``.last.pt.*.tmp``, ...).

    Only the main process writes checkpoints and it calls this before its first one, so no
    write of this run can be in flight.

    Returns:
        How many files were removed.
    """
    stale = [p for p in weights.glob(TEMP_PATTERN) if p.is_file()]
    for p in stale:
        p.unlink(missing_ok=True)
    return len(stale)


def remove_unfinished_run(run_dir: Path) -> bool:
    """Remove a new run folder that holds no checkpoint yet (only what the trainer wrote).

    Files the trainer did not write (a callback's, say) are kept, and then so is the folder.

    Returns:
        True when the folder is gone.
    """
    weights = run_dir / "weights"
    if any(weights.glob("*.pt")):
        return False
    for name in RUN_FILES:
        (run_dir / name).unlink(missing_ok=True)
    if weights.is_dir():
        remove_stale_temp_files(weights)
    for folder in (weights, run_dir):
        try:
            folder.rmdir()
        except OSError:
            pass
    return not run_dir.exists()


def load_resume_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a checkpoint to continue training from, refusing one that cannot be continued.

    A ``best.pt`` (weights only) is refused rather than resumed with a fresh optimiser: without
    the optimiser's momentum, the AMP scaler and the RNG state the run could not continue as it
    would have, and resuming an older epoch would overwrite the run's later ``last.pt``.

    Raises:
        CheckpointError: Not a fruitnet checkpoint, or one without training state.
    """
    path = Path(path)
    ckpt = load_checkpoint(path)
    if path.resolve().parent.name != "weights":
        raise CheckpointError(
            f"{path}: --resume continues the run folder RUN/weights/ it lives in, and this file "
            "is not in one; resume from a run's weights/last.pt"
        )
    if not isinstance(ckpt.get("train_cfg"), dict):
        raise CheckpointError(
            f"{path}: no training config inside (not written by fruitnet train), so there is "
            "no run to resume; start a new run with fruitnet train"
        )
    if ckpt.get("optimizer") is None:
        last = path.parent / "last.pt"
        where = f"resume from {last}" if last.is_file() else "start a new run"
        raise CheckpointError(
            f"{path}: {path.name} holds no optimiser state (weights only), so training cannot "
            f"continue from it; {where}"
        )
    return ckpt


def resume_state(
    resume: str | Path, overrides: list[Override] | tuple = ()
) -> tuple[dict[str, Any], dict[str, Any], Path]:
    """The checkpoint, config and run folder of a run to continue, after every refusal.

    ``overrides`` may change :data:`~fruitnet.engine.experiment.RESUMABLE` keys only;
    ``train.epochs`` is the new total (printed when it changes).

    Raises:
        CheckpointError: From :func:`load_resume_checkpoint`.
        ConfigError: Another key changed, or the run already has its epochs.
    """
    ckpt = load_resume_checkpoint(resume)
    cfg = resume_experiment(ckpt["train_cfg"], overrides, str(resume))
    done, epochs = int(ckpt["epoch"]) + 1, int(cfg["train"]["epochs"])
    if done >= epochs:
        raise ConfigError(nothing_to_resume(str(resume), done, epochs))
    saved = int(ckpt["train_cfg"]["train"]["epochs"])
    change = f", epochs {saved} -> {epochs}" if epochs != saved else ""
    print(f"resume: {resume} after epoch {done}{change}", flush=True)
    return ckpt, cfg, Path(resume).resolve().parent.parent


def nothing_to_resume(what: str, done: int, epochs: int) -> str:
    """The message of a resume that has no epoch left to train."""
    return (
        f"nothing to resume: {what} already finished {done} of {epochs} epochs; pass "
        f"--epochs N (N > {done}) to train it further"
    )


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
