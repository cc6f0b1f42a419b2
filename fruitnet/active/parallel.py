"""Run per-index work (samples, frames, episodes) in this process or in spawned workers.

Each process builds its own simulator once (``init``), keeps it in :data:`WORKER` and then runs
``work(i)`` for the indices it is given; pybullet clients cannot cross processes, and ``spawn``
keeps workers clear of the parent's torch threads.

Workers are replaced every :data:`TASKS_PER_WORKER` indices: pybullet does not give back the
memory of a scene's meshes on ``resetSimulation`` (about 9 MB per 320² orchard scene, measured;
reconnecting the client does not help, only the process's exit does), so a long-lived worker of a
6,000-sample collection would grow past 10 GB. The indices run in rounds of ``workers ×
TASKS_PER_WORKER``, each on a fresh pool (``ProcessPoolExecutor(max_tasks_per_child=...)``
deadlocks on Python 3.11 when the queue is longer than the limit, cpython gh-115634).
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from typing import Any

__all__ = ["TASKS_PER_WORKER", "WORKER", "run_indices"]

#: Indices a spawned worker runs before it is replaced by a fresh process (memory, see above).
TASKS_PER_WORKER = 150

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
    tasks_per_worker: int | None = None,
) -> list[Any]:
    """``work(i)`` for every index, in this process or in ``workers`` spawned processes.

    ``init(*initargs)`` runs once per process first (it builds the process's simulator into
    the module's worker state, closed at the end in this process). Returns the results in
    index order; a progress bar counts them (``done`` already finished before). Spawned
    workers are replaced after ``tasks_per_worker`` indices (default :data:`TASKS_PER_WORKER`;
    ``0``: never).
    """
    per = TASKS_PER_WORKER if tasks_per_worker is None else int(tasks_per_worker)
    if per < 0:
        raise ValueError(f"run_indices: tasks_per_worker must be >= 0, got {per}")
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
            size = workers * per if per else len(indices)
            for start in range(0, len(indices), size):
                chunk = indices[start : start + size]
                _run_pool(chunk, work, init, initargs, workers, results, bar)
    finally:
        bar.close()
    return [results[i] for i in indices]


def _run_pool(indices, work, init, initargs, workers: int, results: dict, bar: Any) -> None:
    """One round of :func:`run_indices` on a fresh pool of spawned workers."""
    pool = ProcessPoolExecutor(
        min(workers, len(indices)), mp_context=get_context("spawn"), initializer=init,
        initargs=initargs,
    )  # fmt: skip
    try:
        futures = {pool.submit(work, i): i for i in indices}
        for future in as_completed(futures):
            results[futures[future]] = future.result()
            bar.update(1)
    except BaseException:
        pool.shutdown(cancel_futures=True)  # a failure stops the queue, not just one item
        raise
    pool.shutdown()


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
