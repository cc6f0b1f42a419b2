"""Where ablation trials run: in this process / a local process pool, or as Ray tasks.

Every backend has one method, ``run(fn, tasks)``: it calls ``fn(*args)`` for each ``args`` of
``tasks`` and yields an :class:`Outcome` as each call finishes (completion order, so the table
is rewritten while the others still run). A call that raises is retried once (unless it is a
:class:`~fruitnet.errors.FruitnetError`: bad input fails again); if it raises again its outcome
carries the error and the other calls go on. The same ``fn`` with the same arguments runs in
every backend, so a trial's numbers do not depend on where it ran (the runner pins the torch
threads of each trial).

* :class:`LocalBackend` (default): ``jobs=1`` in this process, else a pool of ``jobs`` spawned
  processes. A crashed worker process (not an exception) breaks the pool: the trials still
  running or waiting are reported failed, the finished ones are kept and a re-run continues.
* :class:`RayBackend` (``--backend ray``): one Ray task per call with its CPU / GPU needs, on a
  local Ray instance or the cluster at ``address``. Ray re-runs a task whose worker died
  (``max_retries=1``); an exception is retried once here (a ``FruitnetError``, i.e. bad input,
  is not: it would fail the same way). Ray is imported only when this backend runs
  (``pip install fruitnet[ray]``).

Example:
    >>> outcomes = list(LocalBackend(jobs=1).run(pow, [(2, 3), (2, 5)]))
    >>> [o.result for o in outcomes]
    [8, 32]
"""

from __future__ import annotations

import sys
import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from fruitnet.errors import AblationError, FruitnetError

#: Tries per call: the first and one retry.
ATTEMPTS = 2


@dataclass
class Outcome:
    """What became of ``tasks[index]``: its ``result``, or the ``error`` of its last try."""

    index: int
    result: Any = None
    error: str | None = None
    attempts: int = 1

    @property
    def ok(self) -> bool:
        return self.error is None


class Backend(Protocol):
    """Runs calls and yields their outcomes as they finish (module docstring)."""

    name: str

    def run(
        self, fn: Callable[..., Any], tasks: Sequence[tuple[Any, ...]],
        log: Callable[[str], None] = print,
    ) -> Iterator[Outcome]: ...  # fmt: skip


def describe(err: BaseException) -> str:
    """``Type: first line of the message`` of an exception (Ray's wrapper unwrapped)."""
    cause = getattr(err, "cause", None)
    err = cause if isinstance(cause, BaseException) else err
    text = str(err).strip()
    return f"{type(err).__name__}: {text.splitlines()[0]}" if text else type(err).__name__


def _failed(
    index: int, err: BaseException, attempt: int, log: Callable[[str], None], final: bool = False
) -> Outcome | None:
    """``None`` (and a note) when the call gets another try, else its failed :class:`Outcome`
    (the traceback goes to stderr). A :class:`~fruitnet.errors.FruitnetError` (bad settings,
    data or config: the same again on a retry) is not retried."""
    cause = getattr(err, "cause", None)  # Ray wraps the exception
    bad_input = isinstance(cause if isinstance(cause, BaseException) else err, FruitnetError)
    if attempt < ATTEMPTS and not final and not bad_input:
        log(f"retry: task {index} failed ({describe(err)}); trying it once more")
        return None
    traceback.print_exception(err, file=sys.stderr)
    return Outcome(index, error=describe(err), attempts=attempt)


class LocalBackend:
    """Calls in this process (``jobs=1``) or in ``jobs`` spawned worker processes."""

    name = "local"

    def __init__(self, jobs: int = 1) -> None:
        if jobs < 1:
            raise AblationError(f"jobs must be >= 1, got {jobs}")
        self.jobs = jobs

    def run(
        self, fn: Callable[..., Any], tasks: Sequence[tuple[Any, ...]],
        log: Callable[[str], None] = print,
    ) -> Iterator[Outcome]:  # fmt: skip
        if self.jobs == 1 or len(tasks) <= 1:
            yield from self._inline(fn, tasks, log)
        else:
            yield from self._pool(fn, tasks, log)

    @staticmethod
    def _inline(fn, tasks, log) -> Iterator[Outcome]:
        for index, args in enumerate(tasks):
            for attempt in range(1, ATTEMPTS + 1):
                try:
                    outcome = Outcome(index, fn(*args), attempts=attempt)
                except Exception as err:  # a failed trial must not end the sweep
                    outcome = _failed(index, err, attempt, log)
                if outcome is not None:
                    yield outcome
                    break

    def _pool(self, fn, tasks, log) -> Iterator[Outcome]:
        import multiprocessing as mp
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

        # spawn: a fork after torch started its threads can hang
        with ProcessPoolExecutor(self.jobs, mp_context=mp.get_context("spawn")) as pool:
            pending = {pool.submit(fn, *args): (i, 1) for i, args in enumerate(tasks)}
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    index, attempt = pending.pop(future)
                    err = future.exception()
                    if err is None:
                        yield Outcome(index, future.result(), attempts=attempt)
                    elif (failed := _failed(index, err, attempt, log, _broken(err))) is None:
                        pending[pool.submit(fn, *tasks[index])] = (index, attempt + 1)
                    else:
                        yield failed


def _broken(err: BaseException) -> bool:
    from concurrent.futures.process import BrokenProcessPool

    return isinstance(err, BrokenProcessPool)


class RayBackend:
    """One Ray task per call, each asking for ``cpus`` CPUs and ``gpus`` GPUs.

    Args:
        address: A running cluster (``HOST:PORT`` or ``auto``); ``None`` starts a local Ray
            instance with ``num_cpus`` CPUs, stopped again when the run ends. An already
            initialised Ray (``ray.init`` in the calling process) is used as it is.
        num_cpus: CPUs of the local instance (default: Ray's, all cores).
        cpus: CPUs each task needs (its torch threads are set by the caller).
        gpus: GPUs each task needs (Ray sets ``CUDA_VISIBLE_DEVICES`` for it).
    """

    name = "ray"

    def __init__(
        self, address: str | None = None, *, num_cpus: int | None = None, cpus: float = 1,
        gpus: float = 0,
    ) -> None:  # fmt: skip
        self.address, self.num_cpus, self.cpus, self.gpus = address or None, num_cpus, cpus, gpus

    def run(
        self, fn: Callable[..., Any], tasks: Sequence[tuple[Any, ...]],
        log: Callable[[str], None] = print,
    ) -> Iterator[Outcome]:  # fmt: skip
        try:
            import ray
        except ImportError:
            raise AblationError(
                "--backend ray needs Ray: pip install 'fruitnet[ray]' (or use --jobs N)"
            ) from None
        started = not ray.is_initialized()
        if started:
            ray.init(address=self.address, num_cpus=None if self.address else self.num_cpus,
                     include_dashboard=False, log_to_driver=False)  # fmt: skip
        try:
            # max_retries: a task whose worker process died; exceptions are retried below
            remote = ray.remote(num_cpus=self.cpus, num_gpus=self.gpus, max_retries=1)(fn)
            pending = {remote.remote(*args): (i, 1) for i, args in enumerate(tasks)}
            while pending:
                (ref,), _ = ray.wait(list(pending), num_returns=1)
                index, attempt = pending.pop(ref)
                try:
                    yield Outcome(index, ray.get(ref), attempts=attempt)
                except ray.exceptions.RayTaskError as err:  # the call raised
                    if (failed := _failed(index, err, attempt, log)) is None:
                        pending[remote.remote(*tasks[index])] = (index, attempt + 1)
                    else:
                        yield failed
                except ray.exceptions.RayError as err:  # its worker died twice, or a lost node
                    yield _failed(index, err, ATTEMPTS, log, final=True)
        finally:
            if started:
                ray.shutdown()


def make_backend(
    name: str, *, jobs: int = 1, address: str | None = None, cpus: int = 1, gpus: float = 0
) -> Backend:
    """The backend ``--backend NAME`` means; ``jobs`` trials at a time on a local machine."""
    if name == "local":
        if address:
            raise AblationError("--address needs --backend ray")
        return LocalBackend(jobs)
    if name == "ray":
        return RayBackend(address, num_cpus=None if address else cpus * jobs, cpus=cpus, gpus=gpus)
    raise AblationError(f"unknown backend {name!r}; use local or ray")
