"""End to end: a 5-state chain MDP written as a domain plugin from docs/plugins.md alone.

The plugin (tests/chain_plugin/qdffdt_chain) is not installed: it is put on sys.path and registered
into a fresh registry, which is then handed to the Python API.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

PLUGIN_DIR = Path(__file__).parents[1] / "chain_plugin"
if str(PLUGIN_DIR) not in sys.path:
    sys.path.insert(0, str(PLUGIN_DIR))

from qdffdt_chain import register  # noqa: E402
from qdffdt_chain.suite import N_STATES, ChainEnv  # noqa: E402

from qdffdt_bench.contract.registry import Registry  # noqa: E402
from qdffdt_bench.specs import validate_file  # noqa: E402
from qdffdt_bench.specs.variants import VARIANTS, all_structures  # noqa: E402

RUN_FILES = ["spec.json", "provenance.json", "metrics.jsonl", "eval.jsonl", "alpha_hist.json",
             "alpha_hist.png", "checkpoint.pt", "summary.json"]


@pytest.fixture
def registry() -> Registry:
    reg = Registry()
    reg.register_plugin("chain", register)
    return reg


def test_env_follows_the_chain():
    env = ChainEnv()
    obs, _ = env.reset(seed=0)
    assert obs.tolist() == [1, 0, 0, 0, 0]
    obs, r, term, _, info = env.step(0)                  # left at s0 stays at s0
    assert obs.argmax() == 0 and r == 0.0 and not term and not info["success"]
    for _ in range(N_STATES - 2):
        obs, r, term, _, info = env.step(1)
        assert not term
    obs, r, term, trunc, info = env.step(1)
    assert obs.argmax() == N_STATES - 1 and r == 1.0 and term and not trunc and info["success"]


def test_spec_file_validates(registry, tmp_path):
    suite = registry.suite("chain")
    assert suite.tasks() == ["five"] and set(suite.presets()) == {"paper", "smoke"}
    assert validate_file(suite.spec_path, all_structures(), suite.options_model) == []
    for task in suite.tasks():
        for variant in VARIANTS:
            for preset in suite.presets():
                spec = suite.spec(task, variant, preset)
                assert spec.eval.score == "success" and spec.eval.horizon == 20
                assert spec.model.max_timestep >= spec.eval.horizon
    assert suite.spec("five", "ssdt", "smoke").model.context_len == 1
    # the smoke preset's small dataset has an id of its own
    assert suite.spec("five", "qdffdt", "smoke").data.dataset_id == "chain/five-smoke-v0"
    assert suite.spec("five", "qdffdt", "paper").data.dataset_id == "chain/five-v0"
    # the suite's options model is applied: a bad option is reported
    bad = tmp_path / "bad.toml"
    bad.write_text(Path(suite.spec_path).read_text().replace("p_right = 0.7", "p_right = 1.5"))
    errors = validate_file(bad, all_structures(), suite.options_model)
    assert errors and all("defaults.options.p_right" in e for e in errors)


def _data_success_rate(dataset_id: str) -> tuple[float, int]:
    import minari

    ds = minari.load_dataset(dataset_id)
    ends = []
    for ep in ds.iterate_episodes():
        reached = bool(ep.observations[-1][N_STATES - 1] > 0.5)
        assert reached == bool(ep.terminations[-1])      # terminal <=> success, by construction
        assert len(ep.actions) <= 20
        ends.append(reached)
    return 100.0 * float(np.mean(ends)), len(ends)


def test_train_qdffdt_and_dt_end_to_end(registry, tmp_path, monkeypatch):
    from qdffdt_bench import load, train

    store = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(store))
    out = tmp_path / "runs"

    summaries = train(suite="chain", task="five", variant="qdffdt", preset="smoke", out=out,
                      registry=registry)
    assert len(summaries) == 1                           # the smoke preset has one seed
    s = summaries[0]
    assert (s["suite"], s["task"], s["variant"], s["seed"]) == ("chain", "five", "qdffdt", 0)
    assert s["metric"] == "success" and s["steps"] == 300 and s["episodes"] == 10
    assert 0.0 <= s["final_score"] <= 100.0
    assert 0.0 <= s["best_score_during_training"] <= 100.0
    assert s["stand_in"] is True and s["dataset_id"] == "chain/five-smoke-v0"

    # the dataset was collected into the private store, and is a real Minari dataset
    assert (store / "chain" / "five-smoke-v0").is_dir()
    rate, n_episodes = _data_success_rate("chain/five-smoke-v0")
    assert 0.0 < rate < 100.0                            # the noisy policy sometimes fails
    assert s["data_score_mean"] == pytest.approx(rate)
    assert 0.0 <= s["behavior"]["behavior"] <= 100.0

    run_dir = out / "chain" / "five" / "qdffdt_preset=smoke" / "seed0"
    for name in RUN_FILES:
        assert (run_dir / name).is_file(), name
    assert json.loads((run_dir / "summary.json").read_text()) == s
    spec = json.loads((run_dir / "spec.json").read_text())
    assert spec["suite"] == "chain" and spec["eval"]["score"] == "success"
    prov = json.loads((run_dir / "provenance.json").read_text())
    assert prov["stand_in"] is True and prov["dataset_source"] == "collected"
    assert prov["dataset_episodes"] == n_episodes
    assert prov["dataset_provenance"]["behavior_policy"] == "right with probability 0.7"
    ds = prov["dataset"]  # what the collected Minari dataset declares, and that the chain suite checks nothing
    assert ds["kind"] == "stand-in (ours)" and ds["declared"]["env_spec"]["id"].startswith("qdffdt_chain/")
    assert ds["task_check"] == {"checked": False, "passed": None, "fields": {}, "mismatches": [],
                                "why": "suite 'chain' compares no declared field (Suite.declared_fields)"}
    assert ds["data_score_horizon"] == spec["eval"]["horizon"] and ds["ref_scores_used"] == [0.0, 1.0]
    evals = [json.loads(line) for line in (run_dir / "eval.jsonl").read_text().splitlines()]
    assert [e["step"] for e in evals] == [100, 200, 300]
    last = evals[-1]
    assert len(last["successes"]) == 10
    assert s["final_score"] == pytest.approx(100.0 * np.mean(last["successes"]))
    assert (run_dir / "metrics.jsonl").read_text().strip()

    # the trained policy loads and acts in the env one step at a time
    agent = load(run_dir, registry=registry)
    env = agent.make_env()
    obs, _ = env.reset(seed=0)
    agent.reset()
    reward, done, t = 0.0, False, 0
    while not done:
        obs, reward, term, trunc, _ = env.step(agent.predict(obs, reward))
        done, t = term or trunc, t + 1
    assert t <= 20

    # a second variant reuses the stored dataset
    (d,) = train(suite="chain", task="five", variant="dt", preset="smoke", out=out, registry=registry)
    assert d["variant"] == "dt" and 0.0 <= d["final_score"] <= 100.0
    assert d["data_score_mean"] == pytest.approx(rate)
    dt_dir = out / "chain" / "five" / "dt_preset=smoke" / "seed0"
    for name in ["spec.json", "provenance.json", "metrics.jsonl", "eval.jsonl", "checkpoint.pt",
                 "summary.json"]:
        assert (dt_dir / name).is_file(), name
    assert json.loads((dt_dir / "provenance.json").read_text())["dataset_source"] == "minari"


def test_the_chain_passes_the_conformance_checker(registry):
    """qdffdt_bench.testing.check_suite, the plugin's first test (docs/plugins.md): spec, env, data, a few
    training steps and one evaluation episode, through the registry the plugin was registered into."""
    from qdffdt_bench.testing import check_suite

    seconds = check_suite("chain", registry=registry)
    assert set(seconds) == {"spec", "env", "data", "train"}
