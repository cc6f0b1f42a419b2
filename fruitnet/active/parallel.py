"""Run per-index work (samples, frames, episodes) in this process or in spawned workers.

Each process builds its own simulator once (``init``), keeps it in :data:`WORKER` and then runs
``work(i)`` for the indices it is given; pybullet clients cannot cross processes, and ``spawn``
keeps workers clear of the parent's torch threads.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from typing import Any

__all__ = ["WORKER", "run_indices"]

#: Per-process state of the workers of :func:`run_indices` (``"sim"`` is closed at the end in
#: this process).
WORKER: dict = {}


def run_indices(
    indices: list[int],
    work: Callable[[int], Any],
    init: Callable[..., None],
    initargs: tuple,
    workers: int,
    progress: bool,
    desc: str,
    done: int = 0,
) -> list[Any]:
    """``work(i)`` for every index, in this process or in ``workers`` spawned processes.

    ``init(*initargs)`` runs once per process first (it builds the process's simulator into
    the module's worker state, closed at the end in this process). Returns the results in
    index order; a progress bar counts them (``done`` already finished before).
    """
    bar = _bar(len(indices), progress, desc, done)
    results = {}
    try:
        if workers <= 1 or len(indices) <= 1:
            init(*initargs)
            try:
                for i in indices:
                    results[i] = work(i)
                    bar.update(1)
            finally:
                _close(WORKER.pop("sim", None))
        else:
            pool = ProcessPoolExecutor(
                workers, mp_context=get_context("spawn"), initializer=init, initargs=initargs
            )
            try:
                futures = {pool.submit(work, i): i for i in indices}
                for future in as_completed(futures):
                    results[futures[future]] = future.result()
                    bar.update(1)
            except BaseException:
                pool.shutdown(cancel_futures=True)  # a failure stops the queue, not just one item
                raise
            pool.shutdown()
    finally:
        bar.close()
    return [results[i] for i in indices]


def _close(sim: Any) -> None:
    if sim is not None and hasattr(sim, "close"):
        sim.close()


class _NoBar:
    def update(self, k: int) -> None:
        pass

    def close(self) -> None:
        pass


def _bar(total: int, enabled: bool, desc: str, initial: int = 0) -> Any:
    if not enabled:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total + initial, initial=initial, desc=desc, unit="it",
                bar_format="{l_bar}{bar:12}{r_bar}", dynamic_ncols=True)  # fmt: skip
