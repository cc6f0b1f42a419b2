"""run_indices: results in index order, spawned workers replaced every tasks_per_worker."""

from __future__ import annotations

import os

import pytest

from fruitnet.active.parallel import WORKER, run_indices


def _init(tag: str) -> None:
    WORKER["tag"] = tag


def _pid(i: int) -> tuple[int, int, str]:
    return i, os.getpid(), WORKER["tag"]


def _run(n: int, workers: int, per: int | None) -> list[tuple[int, int, str]]:
    return run_indices(list(range(n)), _pid, _init, ("t",), workers, False, "test",
                       tasks_per_worker=per)  # fmt: skip


def test_workers_are_replaced_after_their_share_of_indices():
    out = _run(8, 2, 2)  # rounds of 2 workers x 2 indices
    assert [i for i, _, _ in out] == list(range(8))
    assert {t for _, _, t in out} == {"t"}  # every replacement ran the initializer
    rounds = [{pid for i, pid, _ in out if i // 4 == r} for r in range(2)]
    assert os.getpid() not in rounds[0] | rounds[1]
    assert not rounds[0] & rounds[1]  # the second round ran in fresh processes
    assert all(1 <= len(r) <= 2 for r in rounds)


def test_no_replacement_keeps_one_pool():
    out = _run(6, 2, 0)
    assert [i for i, _, _ in out] == list(range(6))
    assert 1 <= len({pid for _, pid, _ in out}) <= 2


def test_in_process_and_bad_limit():
    assert {pid for _, pid, _ in _run(3, 1, 1)} == {os.getpid()}
    with pytest.raises(ValueError, match="tasks_per_worker"):
        _run(3, 2, -1)
