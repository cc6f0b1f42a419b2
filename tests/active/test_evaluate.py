"""Closed-loop evaluation: same episodes for every policy, metrics that mean what they say."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fruitnet.active.env import EnvConfig
from fruitnet.active.evaluate import evaluate, format_table, summarize, wilson_interval

BASELINES = ["stay", "random", "scan", "greedy", "oracle"]
VOLATILE = ("seconds", "episodes_per_s")


class TowardClearPredictor:
    """A stand-in direction model: always 30 mm to the right (camera frame)."""

    def predict(self, rgb, box=None):
        return np.array([[30.0, 0, 0], [0, 0, 0], [0, 0, 0]])


def fake_predictor(weights, device="cpu", tta=False):
    return TowardClearPredictor()


def stable(results):
    return {p: {k: v for k, v in m.items() if k not in VOLATILE} for p, m in results.items()}


@pytest.fixture
def run(fake_sim_class, tmp_path):
    def go(policies=None, seed=0, episodes=12, weights=None, **kw):
        return evaluate(episodes, seed, policies=policies, weights=weights, progress=False,
                        sim_factory=lambda cfg: fake_sim_class(), predictor_factory=fake_predictor,
                        log=kw.pop("log", lambda m: None), **kw)  # fmt: skip

    return go


def test_metrics_per_policy_on_the_same_episodes(run, tmp_path):
    weights = tmp_path / "direction.pt"
    weights.write_bytes(b"stand-in")
    out = tmp_path / "eval" / "m.json"
    results = run(None, weights=weights, json_path=out)
    assert list(results) == ["learned", *BASELINES]
    stay, oracle = results["stay"], results["oracle"]
    assert stay["success_rate"] == 0 and stay["mean_moves"] == 0 and stay["mean_path_mm"] == 0
    assert stay["visibility_gain"] == 0 and stay["views_rendered"] == 1
    for name, m in results.items():
        assert m["episodes"] == 12 and 0 <= m["success_rate"] <= 1
        assert m["mean_moves"] <= 6 and oracle["success_rate"] >= m["success_rate"], name
        lo, hi = m["success_ci95"]
        assert lo <= m["success_rate"] <= hi
    assert oracle["success_rate"] > results["random"]["success_rate"]
    assert oracle["probe_views"] == 75 and oracle["mean_moves"] <= 3
    assert results["greedy"]["probe_views"] > 0 and results["scan"]["probe_views"] == 0
    assert results["learned"]["mean_moves"] > 0
    # the JSON maps each policy to its metrics; every episode's record sits beside it
    assert json.loads(out.read_text()) == json.loads(json.dumps(results))
    detail = json.loads((out.parent / "m.episodes.json").read_text())
    records = detail["records"]
    assert len(records) == 12 * 6 and detail["episodes"] == 12
    episodes = {p: [(r["index"], r["scene_seed"], r["target"], tuple(r["offsets_mm"][0]))
                    for r in records if r["policy"] == p] for p in results}  # fmt: skip
    assert all(e == episodes["stay"] for e in episodes.values())
    # summarize recomputes the same numbers from the records
    assert stable(summarize(records, list(results))) == stable(results)
    table = format_table(results)
    assert table.count("\n") == 7 and "| oracle |" in table


def test_same_seed_same_results_and_policy_randomness_is_per_episode(run):
    a, b = run(BASELINES, seed=4, episodes=6), run(BASELINES, seed=4, episodes=6)
    assert stable(a) == stable(b)
    alone = run(["random"], seed=4, episodes=6)
    assert stable(alone)["random"] == stable(a)["random"]  # other policies change nothing
    assert stable(run(["random"], seed=5, episodes=6)) != stable(alone)


def test_learned_is_skipped_without_weights_and_bad_input_is_refused(run):
    messages = []
    results = run(["learned", "stay"], episodes=2, log=messages.append)
    assert list(results) == ["stay"] and "learned policy skipped" in messages[0]
    with pytest.raises(ValueError, match="unknown policies"):
        run(["stay", "teleport"])
    with pytest.raises(ValueError, match="--episodes must be >= 1"):
        run(["stay"], episodes=0)
    with pytest.raises(ValueError, match="--weights .* not found"):
        run(["learned"], weights="missing.pt")
    with pytest.raises(ValueError, match="no policy"):
        run(["learned"])


def test_a_move_budget_of_zero_and_the_seeds_stop_rule(run):
    none = run(["greedy", "oracle"], episodes=4, env=EnvConfig(max_moves=0))
    assert all(m["mean_moves"] == 0 and m["success_rate"] == 0 for m in none.values())
    assert none["oracle"]["probe_views"] == 0  # the episode ends before any policy acts
    loose = EnvConfig(stop_needs_occlusion=False)
    assert run(["oracle"], episodes=4, env=loose)["oracle"]["success_rate"] >= 0


def test_wilson_interval():
    lo, hi = wilson_interval(50, 100)
    assert lo == pytest.approx(0.4038, abs=1e-4) and hi == pytest.approx(0.5962, abs=1e-4)
    assert wilson_interval(0, 10)[0] == 0 and wilson_interval(10, 10)[1] == 1
    assert wilson_interval(0, 0) == (0.0, 1.0)


@pytest.mark.slow
def test_real_simulator_two_workers_match_one_and_oracle_bounds_the_lattice_policies():
    one = evaluate(8, 3, policies=BASELINES, workers=1, progress=False)
    two = evaluate(8, 3, policies=BASELINES, workers=2, progress=False)
    assert stable(one) == stable(two)
    for name in ("stay", "random", "scan", "greedy"):
        assert one["oracle"]["success_rate"] >= one[name]["success_rate"], name


def test_tta_reaches_the_predictor_factory_and_the_episode_record(fake_sim_class, tmp_path):
    weights = tmp_path / "direction.pt"
    weights.write_bytes(b"stand-in")
    calls = []

    def factory(path, device="cpu", tta=False):
        calls.append((str(path), device, tta))
        return TowardClearPredictor()

    for tta in (False, True):
        out = tmp_path / f"tta{tta}.json"
        evaluate(2, 0, policies=["learned"], weights=weights, progress=False, json_path=out,
                 sim_factory=lambda cfg: fake_sim_class(), predictor_factory=factory,
                 log=lambda m: None, tta=tta)  # fmt: skip
        assert json.loads(out.with_name(f"tta{tta}.episodes.json").read_text())["tta"] is tta
    assert calls == [(str(weights), "cpu", False), (str(weights), "cpu", True)]
