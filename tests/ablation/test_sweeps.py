"""Sweeps through the runner: failed trials reported and re-run, the same numbers everywhere."""

from __future__ import annotations

import csv
import hashlib
import json
from pathlib import Path

import pytest

from fruitnet.ablation import runner
from fruitnet.ablation.runner import run_ablation
from fruitnet.ablation.trial import run_trial

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def se_always_fails(spec, variant, seed, out, data, threads):
    if variant.name == "+SE":
        raise RuntimeError(f"boom {seed}")
    return run_trial(spec, variant, seed, out, data, threads)


def test_a_trial_that_always_fails_is_reported_and_the_others_finish(
    tmp_path, monkeypatch, load_tool, tiny_ablation
):
    spec, logs = tiny_ablation, []
    monkeypatch.setattr(runner, "run_trial", se_always_fails)
    results = run_ablation(spec, tmp_path / "out", cpus_per_trial=1, log=logs.append)
    assert sorted((r["variant"], r["seed"], r["status"]) for r in results) == [
        ("+SE", 0, "failed"), ("+SE", 1, "failed"), ("baseline", 0, "done"),
        ("baseline", 1, "done")]  # fmt: skip
    assert sum(m.startswith("retry") for m in logs) == 2
    assert "failed +SE seed 1 (2 tries): RuntimeError: boom 1" in logs
    table = (tmp_path / "out" / "results.md").read_text()
    assert "| +SE | ✓ | – | – |" in table
    assert "+SE seed 0 (RuntimeError: boom 0; 2 tries); +SE seed 1 (RuntimeError: boom 1" in table
    assert not (tmp_path / "out" / "trials" / "+SE" / "seed0.json").exists()
    assert load_tool("ablate").main([str(spec), "--out", str(tmp_path / "out")]) == 1
    # without the fault: the finished trials are skipped, the failed ones run
    monkeypatch.undo()
    logs.clear()
    again = run_ablation(spec, tmp_path / "out", cpus_per_trial=1, log=logs.append)
    assert sorted(m.split(":")[0] for m in logs if m.startswith(("skip", "done"))) == [
        "done +SE seed 0",
        "done +SE seed 1",
        "skip baseline seed 0",
        "skip baseline seed 1",
    ]
    assert all(r["status"] == "done" for r in again)
    saved = json.loads((tmp_path / "out" / "trials" / "+SE" / "seed1.json").read_text())
    assert saved["threads"] == 1 and saved["settings"]["seed"] == 1


def _numbers(out: Path) -> dict:
    """Every number of a sweep that does not depend on timing: results and trained weights."""
    import torch

    found = {}
    for path in sorted((out / "trials").glob("*/seed*.json")):
        if path.name.endswith(".settings.json"):
            continue
        r = json.loads(path.read_text())
        ckpt = torch.load(r["weights"], map_location="cpu", weights_only=False)
        model = ckpt.get("ema") or ckpt["model"]
        state = model.state_dict() if hasattr(model, "state_dict") else model
        weights = {k: hashlib.sha256(v.numpy().tobytes()).hexdigest() for k, v in state.items()}
        found[(r["variant"], r["seed"])] = (
            r["overall"],
            r["per_class"],
            r["params"],
            r["gflops"],
            r["settings"],
            weights,
        )
    return found


@pytest.mark.slow
def test_ray_and_the_process_pool_give_the_same_numbers(tmp_path, load_tool, tiny_ablation):
    ray = pytest.importorskip("ray")
    spec = tiny_ablation
    run_ablation(spec, tmp_path / "pool", jobs=2, cpus_per_trial=1, log=lambda m: None)
    run_ablation(spec, tmp_path / "inline", jobs=1, cpus_per_trial=1, log=lambda m: None)
    assert not ray.is_initialized()
    argv = [str(spec), "--out", str(tmp_path / "ray"), "--backend", "ray", "--jobs", "2",
            "--cpus-per-trial", "1"]  # fmt: skip
    assert load_tool("ablate").main(argv) == 0
    assert not ray.is_initialized()  # the local instance it started is stopped again
    pool, inline, on_ray = (_numbers(tmp_path / d) for d in ("pool", "inline", "ray"))
    assert len(pool) == 4 and pool == on_ray == inline
    assert pool[("baseline", 0)][-1] != pool[("baseline", 1)][-1]  # the seed does matter
    tables = []
    for folder in ("pool", "ray"):  # the same per-seed rows, but for the timing columns
        with (tmp_path / folder / "results.csv").open() as fh:
            rows = [{k: v for k, v in r.items() if "FPS" not in k} for r in csv.DictReader(fh)]
        tables.append(rows)
    assert len(tables[0]) == 4 and tables[0] == tables[1]
