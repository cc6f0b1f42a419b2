"""Backends of the ablation runner: a retry after a failure, reported failures, a real local Ray.

This module imports no torch (``fruitnet.ablation.backends`` alone), so the pool's spawned
workers and Ray's workers that import it to run :func:`call` start quickly.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from fruitnet.ablation.backends import LocalBackend, RayBackend, make_backend
from fruitnet.errors import AblationError


def flaky(marker: str, value: int) -> int:
    """Fails the first time it is called for ``marker`` (a file), then returns ``value``."""
    path = Path(marker)
    if not path.exists():
        path.write_text("tried")
        raise RuntimeError("first try fails")
    return value


def broken(value: int) -> int:
    raise ValueError(f"always fails ({value})")


def bad_input(value: int) -> int:
    raise AblationError(f"bad setting {value}")


def call(fn_name: str, *args):
    return {"flaky": flaky, "broken": broken, "bad_input": bad_input}[fn_name](*args)


TASKS = [("flaky", "a", 1), ("broken", 2), ("flaky", "b", 3), ("bad_input", 4)]
EXPECTED = [(1, 2, None), (None, 2, "ValueError: always fails (2)"), (3, 2, None),
            (None, 1, "AblationError: bad setting 4")]  # fmt: skip


def _tasks(folder: Path) -> list[tuple]:
    """:data:`TASKS` with the flaky tasks' marker files in ``folder``."""
    return [(t[0], str(folder / t[1]), t[2]) if t[0] == "flaky" else t for t in TASKS]


@pytest.mark.parametrize("jobs", [1, 2])
def test_local_backend_retries_once_and_reports_what_still_fails(tmp_path, jobs):
    """A task that fails once succeeds on its retry; one that always fails is reported after
    two tries and the others finish; bad input (a FruitnetError) is not retried."""
    logs = []
    outcomes = sorted(LocalBackend(jobs).run(call, _tasks(tmp_path), logs.append),
                      key=lambda o: o.index)  # fmt: skip
    assert [(o.result, o.attempts, o.error) for o in outcomes] == EXPECTED
    assert sum(m.startswith("retry") for m in logs) == 3


@pytest.fixture(scope="module")
def local_ray():
    """A real local Ray instance with 2 CPUs, shared by this module's tests."""
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def test_ray_backend_retries_once_and_reports_what_still_fails(tmp_path, local_ray):
    logs = []
    outcomes = sorted(RayBackend(cpus=1).run(call, _tasks(tmp_path), logs.append),
                      key=lambda o: o.index)  # fmt: skip
    assert [(o.result, o.attempts, o.error) for o in outcomes] == EXPECTED
    assert sum(m.startswith("retry") for m in logs) == 3
    assert local_ray.is_initialized()  # an instance it did not start is left running


def test_make_backend_names_and_refusals():
    assert make_backend("local", jobs=3).jobs == 3
    ray = make_backend("ray", jobs=2, cpus=4, gpus=0.5)
    assert (ray.address, ray.num_cpus, ray.cpus, ray.gpus) == (None, 8, 4, 0.5)
    assert make_backend("ray", address="10.0.0.5:6379", cpus=4).num_cpus is None
    with pytest.raises(AblationError, match="--address needs --backend ray"):
        make_backend("local", address="auto")
    with pytest.raises(AblationError, match="unknown backend 'slurm'"):
        make_backend("slurm")
    with pytest.raises(AblationError, match="jobs must be >= 1"):
        LocalBackend(0)


def test_ray_runs_a_tiny_sweep_into_the_table(tmp_path, local_ray, tiny_ablation):
    """The runner on Ray (complexity columns only: no training in the default test run)."""
    from fruitnet.ablation.runner import run_ablation  # imports torch: here, not in the workers

    logs = []
    results = run_ablation(tiny_ablation, tmp_path / "out", train=False, backend="ray",
                           log=logs.append)  # fmt: skip
    assert sorted((r["variant"], r["params"]) for r in results) == [
        ("+SE", 116_622), ("baseline", 116_474)]  # fmt: skip
    assert "2 trials on ray" in logs
    table = (tmp_path / "out" / "results.md").read_text()
    assert "| baseline | × | 0.26 | 0.01 | 116,474 |" in table
    again = run_ablation(tiny_ablation, tmp_path / "out", train=False, backend="ray",
                         log=logs.append)  # fmt: skip
    assert len(again) == 2 and sum(m.startswith("skip") for m in logs) == 2
