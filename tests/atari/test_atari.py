"""Atari suite: preprocessing, lossless frames through Minari, stacking parity with the eval env,
RAM players vs random, DQN-Replay logs, fused-α̂ specs, and short CLI runs of three variants."""

import gzip
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import make_spec
from qdffdt_atari.env import make_eval_env, make_frames_env, ram
from qdffdt_atari.players import EpsilonPlayer
from qdffdt_bench.cli import app
from qdffdt_bench.data.normalizers import ImageNormalizer
from qdffdt_bench.data.sources import dataset_status, load_dataset
from qdffdt_bench.data.trajectories import FlatData
from qdffdt_bench.util.errors import SpecError

pytestmark = pytest.mark.atari


@pytest.fixture(scope="module")
def atari(registry):
    return registry.suite("atari")


@pytest.mark.parametrize("game,n", [("pong", 6), ("breakout", 4), ("qbert", 6), ("seaquest", 18)])
def test_preprocessing_shapes_and_dtypes(game, n):
    env = make_frames_env(game, 0.25)
    frame, _ = env.reset(seed=0)
    assert frame.shape == (84, 84) and frame.dtype == np.uint8 and env.action_space.n == n
    assert ram(env).shape == (128,)
    ev = make_eval_env(game)
    obs, _ = ev.reset(seed=0)
    assert obs.shape == (4, 84, 84) and obs.dtype == np.uint8
    assert (obs == obs[0]).all()  # reset pads by repeating the first frame
    assert ev.unwrapped.ale.getFloat("repeat_action_probability") == 0.0


def test_frames_round_trip_losslessly_and_stack_like_the_eval_env(atari, tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    spec = make_spec(atari, task="pong", sets=["options.collect_sticky=0.0"])
    atari.collect(spec, steps=300, seed=5)
    ds = load_dataset(spec, atari)
    ref = atari.play(spec, 300, seed=5)
    assert sum(len(t) for t in ds.trajectories) == 300
    t, r = ds.trajectories[0], ref[0]
    assert t.observations.dtype == np.uint8 and np.array_equal(t.observations, r.observations)  # no JPEG loss
    assert np.array_equal(t.actions, r.actions)
    assert ds.info.stand_in and ds.info.metadata["provenance"]["behavior_policy"]["player"] == "PongIntercept"

    # The sampler's 4-stacks equal what the evaluation env shows for the same seed and actions.
    flat = FlatData(ds, ImageNormalizer(), 1.0, 1.0, frame_stack=4)
    ev = make_eval_env("pong", sticky=0.0)
    obs, _ = ev.reset(seed=5)
    for i, a in enumerate(t.actions[:40]):
        assert np.array_equal(flat.observations(np.array([i]))[0], obs), f"step {i}"
        obs, *_ = ev.step(int(a))


def _mean_return(game, epsilon, episodes, seed=0):
    env = make_frames_env(game, 0.25)
    player = EpsilonPlayer(game, int(env.action_space.n), np.random.default_rng(seed))
    rets = []
    for ep in range(episodes):
        env.reset(seed=seed + ep)
        player.reset()
        done, total = False, 0.0
        while not done:
            _, r, term, trunc, _ = env.step(player.act(ram(env), epsilon))
            total, done = total + r, term or trunc
        rets.append(total)
    return float(np.mean(rets))


@pytest.mark.parametrize("game,margin", [("pong", 8.0), ("breakout", 10.0)])
def test_ram_players_beat_random_by_a_margin(game, margin):
    """Stated margins (sticky actions on, as collected): Pong +8 points over random play,
    Breakout +10 (measured ~ -7 vs -21 and ~27 vs ~1.5, docs/suites/atari.md)."""
    assert _mean_return(game, 0.0, 1) >= _mean_return(game, 1.0, 1) + margin


def test_dqn_replay_logs_are_a_dataset_source(atari, tmp_path):
    """A small Dopamine-format log written here: terminals split episodes, the tail is dropped."""
    rng = np.random.default_rng(0)
    n = 50
    arrays = {"observation": rng.integers(0, 255, (n, 84, 84), dtype=np.uint8),
              "action": rng.integers(0, 6, n).astype(np.int32),
              "reward": np.sign(rng.normal(size=n)).astype(np.float32),
              "terminal": np.zeros(n, np.uint8)}
    arrays["terminal"][[9, 29]] = 1
    for name, arr in arrays.items():
        with gzip.open(tmp_path / f"$store$_{name}_ckpt.3.gz", "wb") as f:
            np.save(f, arr, allow_pickle=False)
    spec = make_spec(atari, task="pong", sets=[f'options.dqn_replay_dir="{tmp_path}"',
                                                "options.dqn_replay_checkpoints=[3]",
                                                'data.dataset_id="qdffdt/atari/not-there-v0"'])
    assert dataset_status(spec, atari) == "dqn-replay"
    ds = load_dataset(spec, atari)
    assert [len(t) for t in ds.trajectories] == [10, 20] and ds.action_dim == 6 and ds.discrete
    assert np.array_equal(ds.trajectories[1].observations[:-1], arrays["observation"][10:30])
    assert np.array_equal(ds.trajectories[0].actions, arrays["action"][:10])
    assert all(t.terminated for t in ds.trajectories) and not ds.info.stand_in


def test_table7_fixed_alpha_applies_to_fused_variants_only(atari):
    assert make_spec(atari, task="pong", variant="qdffdt", preset="paper").variant.alpha_fixed == 0.9
    assert make_spec(atari, task="breakout", variant="dffdt", preset="paper").variant.alpha == "fixed"
    assert make_spec(atari, task="pong", variant="qrc-mlp", preset="paper").variant.alpha_fixed == 0.0
    assert make_spec(atari, task="pong", variant="qdffdt", alpha_fixed=0.5).variant.alpha_fixed == 0.5  # CLI wins
    pong = make_spec(atari, task="pong", preset="paper")
    assert (pong.model.context_len, pong.train.batch_size, pong.train.lr_decay_steps) == (50, 128, 7813)
    with pytest.raises(SpecError, match=r"fused_alpha: only .* may be set"):
        make_spec(atari, task="pong", sets=["fused_alpha.sigma=1"])


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return tmp_path_factory.mktemp("atari-store")


# about a minute each on an AVX2 CPU: the two ablations run in the slow session, qdffdt in `nox -s tests`
@pytest.mark.parametrize("variant", [pytest.param("qrc-transformer", marks=pytest.mark.slow),
                                     pytest.param("qrc-mlp", marks=pytest.mark.slow), "qdffdt"])
def test_short_train_and_eval_through_the_cli(variant, store, tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(store))  # the first run collects, the others reuse it
    sets = ["data.collect_steps=2000", "model.context_len=4", "train.steps=200", "train.eval_every=200",
            "eval.horizon=300",
            "eval.episodes=1", "eval.n_envs=1"]
    res = CliRunner().invoke(app, ["run", "--suite", "atari", "--task", "pong", "--variant", variant,
                                   "--preset", "smoke", "--out", str(tmp_path), *sum([["--set", s] for s in sets], [])])
    assert res.exit_code == 0, res.output
    summary = json.loads(next(tmp_path.rglob("summary.json")).read_text())
    assert summary["steps"] == 200 and summary["stand_in"] and summary["metric"] == "normalized"
    assert np.isfinite(summary["final_score"])
    metrics = [json.loads(line) for line in next(tmp_path.rglob("metrics.jsonl")).read_text().splitlines()]
    assert metrics[-1]["bc_loss"] < metrics[0]["bc_loss"]  # it learned something from the frames


def test_a_named_dqn_replay_directory_that_is_missing_is_an_error(atari, tmp_path):
    """options.dqn_replay_dir names the user's source: without its logs the run stops, it is not collected."""
    from qdffdt_bench.util.errors import DatasetError

    spec = make_spec(atari, task="pong", sets=[f'options.dqn_replay_dir="{tmp_path}"',
                                                "options.dqn_replay_checkpoints=[3]"])
    assert dataset_status(spec, atari) == "missing"
    with pytest.raises(DatasetError, match=rf"options.dqn_replay_dir: {tmp_path} holds no DQN-Replay logs for "
                                           r"checkpoints \[3\]"):
        load_dataset(spec, atari)


def test_atari_passes_the_conformance_checker(atari, registry):
    """qdffdt_bench.testing.check_suite on pong: 2000 collected steps (more than one episode, as the data check
    asks of a 100-step horizon), 4 training steps of the CNN, one 100-step episode."""
    from qdffdt_bench.testing import check_suite

    check_suite(atari, "pong", registry=registry, collect_steps=2000, horizon=100)
