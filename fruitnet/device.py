"""Where computation runs: device names, CPU cores and threads, and the opt-in CPU settings.

Nothing here runs at import. :func:`configure_cpu` is what the ``fruitnet`` command applies before
torch loads; library users call it themselves (measurements behind each setting: ``docs/cpu.md``).
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
from collections.abc import Iterator
from typing import Any

from fruitnet.errors import ConfigError

WAIT_POLICY = "OMP_WAIT_POLICY"
_CUDA = re.compile(r"cuda(?::(\d+))?")


def resolve_device(device: str | int | Any | None) -> Any:
    """``cpu`` / ``cuda`` / ``0`` / ``cuda:1`` / ``mps`` → a ``torch.device``, checked against this
    machine.

    Raises:
        ConfigError: A name that is not a device (``banana``, ``0,1``), or a CUDA/MPS device this
            machine does not have; the message says what to pass instead.
    """
    import torch

    if isinstance(device, torch.device):
        return device
    text = str(device if device is not None else "cpu").strip().lower()
    if text in ("", "cpu"):
        return torch.device("cpu")
    if text.isdigit():
        text = f"cuda:{text}"
    if "," in text:
        raise ConfigError(
            f"device {device!r}: one device per process; for several GPUs run "
            "torchrun --nproc_per_node N (each process takes cuda:LOCAL_RANK), or use 0 or cpu"
        )
    if text == "mps":
        if not torch.backends.mps.is_available():
            raise ConfigError(f"device {device!r} requested but MPS is not available; use cpu")
        return torch.device("mps")
    match = _CUDA.fullmatch(text)
    if match is None:
        raise ConfigError(f"device {device!r} is not a device; use cpu, cuda, 0, cuda:1 or mps")
    if not torch.cuda.is_available():
        raise ConfigError(f"device {device!r} requested but CUDA is not available; use cpu")
    if match.group(1) is not None:
        index, count = int(match.group(1)), torch.cuda.device_count()
        if index >= count:
            raise ConfigError(
                f"device {device!r} out of range: this machine has {count} CUDA device(s), "
                f"cuda:0 to cuda:{count - 1}"
            )
    return torch.device(text)


def available_cores() -> int:
    """Cores this process may run on (container CPU limits respected)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def cpu_threads(workers: int, requested: int = 0, world_size: int = 1) -> int:
    """Torch compute threads for training: ``requested``, else the cores this process may use.

    Loader workers get cores of their own only when there are more than two per process: on a
    small machine starving the compute threads costs more than a late batch. When OpenMP waits
    actively (:data:`WAIT_POLICY` not ``PASSIVE``) and the load average exceeds the cores, one
    thread is used: spinning threads on an oversubscribed machine collapse (``docs/cpu.md``).
    """
    if requested > 0:
        return int(requested)
    cores = available_cores()
    per_process = max(cores // max(world_size, 1), 1)
    spare = per_process - workers if per_process > 2 else per_process
    passive = os.environ.get(WAIT_POLICY, "").upper() == "PASSIVE"
    if not passive and hasattr(os, "getloadavg") and os.getloadavg()[0] > cores:
        return 1
    return max(spare, 1)


@contextlib.contextmanager
def torch_threads(threads: int | None) -> Iterator[None]:
    """Run a block with ``threads`` torch compute threads, restoring the previous count after
    (``None``: leave it alone)."""
    import torch

    previous = torch.get_num_threads()
    if threads:
        torch.set_num_threads(int(threads))
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def configure_cpu(threads: int | None = None) -> dict[str, Any]:
    """Apply the CPU settings the ``fruitnet`` command uses; call it before importing torch.

    * ``OMP_WAIT_POLICY=PASSIVE`` (unless the variable is already set): idle OpenMP threads
      sleep instead of spinning, which keeps training fast when other processes share the cores.
      OpenMP reads it once, when torch loads; after that it cannot change and is reported as not
      applied.
    * ``threads``: torch's intra-op thread count, process-wide (default: torch's own choice).

    Returns:
        What is in effect: ``{"wait_policy": str | None, "wait_policy_applied": bool,
        "threads": int | None}``.
    """
    torch_loaded = "torch" in sys.modules
    applied = False
    if WAIT_POLICY not in os.environ and not torch_loaded:
        os.environ[WAIT_POLICY] = "PASSIVE"
        applied = True
    if threads:
        import torch

        torch.set_num_threads(int(threads))
    return {"wait_policy": os.environ.get(WAIT_POLICY), "wait_policy_applied": applied,
            "threads": threads}  # fmt: skip
