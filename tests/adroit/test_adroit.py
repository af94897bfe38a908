"""Adroit pen: D4RL's evaluation rules, the model-predictive demonstrator against a random policy, the
committed BC policy against its recorded score, Minari round trips (ours and D4RL's layout), D4RL's HDF5
layout, and train + eval through the CLI from an empty store."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import make_spec, write_d4rl_hdf5, write_minari_layout
from qdffdt_adroit.env import DROP_HEIGHT, SUCCESS_STEPS, pen_height
from qdffdt_adroit.suite import AdroitSuite, demo_info
from qdffdt_bench.cli import app
from qdffdt_bench.data.sources import load_dataset

pytestmark = pytest.mark.adroit


@pytest.fixture(scope="module")
def adroit(registry):
    return registry.suite("adroit")


def test_eval_env_ends_when_the_pen_drops_and_scores_as_d4rl(adroit):
    spec = make_spec(adroit, task="pen-human", preset="paper")
    assert (spec.eval.horizon, spec.eval.ref_min, spec.eval.ref_max) == (100, 96.262883, 3076.8331)
    assert (spec.model.context_len, spec.model.embed_dim, spec.value.sigma, spec.train.gamma) == (5, 512, 0.7, 0.99)
    assert spec.train.lambda_bc == 8.0 and make_spec(adroit, "pen-cloned", preset="paper").train.lambda_bc == 9.0
    env = adroit.make_env(spec)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (45,) and env.action_space.shape == (24,)
    env.action_space.seed(0)
    steps, term, trunc = 0, False, False
    while not (term or trunc):  # random actions drop the pen well within the horizon
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        steps += 1
    assert term and info["dropped"] and pen_height(env) < DROP_HEIGHT and steps < 100
    assert not info["success"]  # D4RL's verdict: goal achieved in more than SUCCESS_STEPS steps
    assert SUCCESS_STEPS == 20
    env.close()


def test_the_demonstrator_beats_a_random_policy(adroit):
    """The planner (MuJoCo as its model) against uniform random actions over a few short episodes."""
    from qdffdt_adroit.mpc import PenMPC, run_episode

    spec = make_spec(adroit, task="pen-human", preset="paper")
    env = adroit.make_env(spec)
    planned, rand = [], []
    for seed in (1, 4):
        traj, _ = run_episode(env, PenMPC(env, seed=seed), seed, noise=0.0, max_steps=20)
        planned.append(traj.rewards.sum())
        env.action_space.seed(seed)
        env.reset(seed=seed)
        ret = 0.0
        for _ in range(20):
            _, r, term, trunc, _ = env.step(env.action_space.sample())
            ret += r
            if term or trunc:
                break
        rand.append(ret)
    env.close()
    # measured (20 steps, seeds 1 / 4): planner 757.9 / 6.8 (seed 1 at the goal within 20 steps, collecting
    # the bonuses), random 117.0 / 1.1 — deterministic for a given mujoco build
    assert all(p > r for p, r in zip(planned, rand, strict=True)) and np.mean(planned) > np.mean(rand) + 100, (
        planned, rand)


def test_committed_demonstrations_and_bc_policy_reproduce_their_records(adroit):
    """The committed demos are the recorded episodes; the committed BC policy scores what it recorded."""
    spec = make_spec(adroit, task="pen-cloned", preset="paper")
    demos = adroit.demos(spec)
    info = demo_info(AdroitSuite.asset(adroit.options(spec).demo_file))
    assert len(demos) == info["episodes"] == 25
    scores = [100 * (t.rewards.sum() - 96.262883) / (3076.8331 - 96.262883) for t in demos]
    assert np.isclose(np.mean(scores), info["score_mean"], atol=1e-3)
    pol = adroit.bc_policy(spec)
    rec = pol.info["scores"]["bc"]
    again = adroit.policy_scores(spec, pol, rec["episodes"], seed=rec["seed"])
    assert np.isclose(again["bc"]["score_mean"], rec["score_mean"], atol=1e-3)
    assert again["bc"]["success_rate"] == rec["success_rate"]


def test_cloned_collection_round_trip(adroit, tmp_path, monkeypatch):
    """pen-cloned written as a real Minari dataset: the demonstrations repeated and the noisy BC rollouts,
    50/50 in steps, with provenance; reads back as 45-d states with the env's rewards."""
    import minari

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    spec = make_spec(adroit, task="pen-cloned", sets=['data.dataset_id="qdffdt/adroit/test-v0"'])
    adroit.collect(spec, steps=6000, seed=3)
    stored = minari.load_dataset("qdffdt/adroit/test-v0")
    ds = load_dataset(spec, adroit)
    prov = ds.info.metadata["provenance"]
    assert ds.info.stand_in and prov["stand_in_for"] == "pen-cloned-v1" and prov["bc_rollout_steps"] == 3000
    demo_steps = prov["demo_steps"] * prov["demo_repeats"]
    assert 0.5 <= demo_steps / prov["bc_rollout_steps"] <= 2.0
    assert stored.total_steps == demo_steps + 3000 == sum(len(t) for t in ds.trajectories)
    assert all(t.observations.shape[1] == 45 and t.actions.shape[1] == 24 for t in ds.trajectories)
    demos = adroit.demos(spec)
    assert np.allclose(ds.trajectories[0].observations, demos[0].observations)
    assert np.array_equal(ds.trajectories[0].rewards, demos[0].rewards)


def test_a_minari_dataset_in_d4rls_pen_layout_loads_by_id(adroit, tmp_path, monkeypatch):
    """A tiny ``D4RL/pen/human-v2`` written with Minari's own API from AdroitHandPen-v1 rollouts (no qdffdt
    provenance) loads by id."""
    import gymnasium as gym
    import gymnasium_robotics
    import minari
    from minari.data_collector import EpisodeBuffer

    gym.register_envs(gymnasium_robotics)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    env = gym.make("AdroitHandPen-v1", max_episode_steps=100)
    buffers = []
    for ep in range(2):
        obs, _ = env.reset(seed=ep)
        env.action_space.seed(ep)
        steps, acts, rews = [obs], [], []
        for _ in range(40):
            a = env.action_space.sample() * 0.1
            obs, r, *_ = env.step(a)
            steps.append(obs)
            acts.append(a)
            rews.append(r)
        buffers.append(EpisodeBuffer(id=ep, observations=np.stack(steps), actions=np.stack(acts), rewards=rews,
                                     terminations=[False] * 40, truncations=[False] * 39 + [True]))
    minari.create_dataset_from_buffers("D4RL/pen/human-v2", buffers, env=env, algorithm_name="random",
                                       author="test", author_email="t@e.st", code_permalink="https://example.org")
    spec = make_spec(adroit, task="pen-human", sets=['data.dataset_id="D4RL/pen/human-v2"', "data.collect=false"])
    ds = load_dataset(spec, adroit)
    assert ds.info.source == "minari" and not ds.info.stand_in
    raw = minari.load_dataset("D4RL/pen/human-v2")[1]
    assert [len(t) for t in ds.trajectories] == [40, 40]
    assert np.allclose(ds.trajectories[1].observations, raw.observations)
    assert np.allclose(ds.trajectories[1].rewards, raw.rewards)


def test_d4rls_hdf5_pen_layout_loads_and_a_wrong_width_is_refused(adroit, tmp_path):
    from qdffdt_bench.util.errors import DatasetError

    path = write_d4rl_hdf5(tmp_path / "pen-human-v1.hdf5", 45, 24)
    ds = load_dataset(make_spec(adroit, task="pen-human", sets=[f'data.hdf5_path="{path}"']), adroit)
    assert [t.observations.shape[1] for t in ds.trajectories] == [45]
    bad = write_d4rl_hdf5(tmp_path / "door-human-v1.hdf5", 39, 28)
    with pytest.raises(DatasetError, match=r"door-human-v1\.hdf5: .*AdroitHandPen-v1's 45-d state, got 39-d"):
        load_dataset(make_spec(adroit, task="pen-human", sets=[f'data.hdf5_path="{bad}"']), adroit)


@pytest.mark.slow
def test_train_and_eval_through_the_cli_from_an_empty_store(adroit, tmp_path, monkeypatch):
    """The issue's command at the smoke preset, from an empty store: the committed demos are written as a
    Minari dataset, then trained on and evaluated."""
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "store"))
    res = CliRunner().invoke(app, ["run", "--suite", "adroit", "--task", "pen-human", "--variant", "qdffdt",
                                   "--preset", "smoke", "--out", str(tmp_path / "runs")])
    assert res.exit_code == 0, res.output
    assert "normalized score" in res.output and "adroit/pen-human" in res.output
    summary = json.loads(next((tmp_path / "runs").rglob("summary.json")).read_text())
    assert summary["stand_in"] and summary["dataset_id"] == "qdffdt/adroit/pen-human-smoke-v0"
    assert set(summary["behavior"]) == {"demonstrator", "bc", "bc_noisy", "behavior"}
    assert summary["behavior"]["behavior"] == summary["behavior"]["demonstrator"]  # the report's column
    assert np.isfinite(summary["final_score"]) and 0.0 <= summary["final_success_rate"] <= 1.0
    spec = make_spec(adroit, task="pen-human")
    demos = demo_info(AdroitSuite.asset(adroit.options(spec).demo_file))
    assert np.isclose(summary["data_score_mean"], demos["score_mean"], atol=1e-3)


def test_the_planners_model_of_the_reward_is_the_envs(adroit):
    """MuJoCo rollouts from a copied state, scored by ``rewards_from_qpos``, give the env's own returns."""
    import mujoco

    from qdffdt_adroit.mpc import MPCSettings, PenMPC

    env = adroit.make_env(make_spec(adroit, task="pen-human", preset="paper"))
    env.reset(seed=3)
    exact = MPCSettings(n_samples=1, horizon=12, w_sim=1.0, w_dist=0.0, w_far=0.0, w_z=0.0, w_term=0.0,
                        w_term_vel=0.0, w_act=0.0)  # no shaping: the env's reward alone
    planner = PenMPC(env, exact, seed=0)
    planner.reset(env)
    acts = np.random.default_rng(0).uniform(-0.3, 0.3, (1, 12, 24))
    d = env.unwrapped.data
    mujoco.mj_getState(planner.model, d, planner.state0, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    target_z = env.unwrapped.data.xmat[planner.target_id].reshape(3, 3)[:, 2]
    planned = planner._returns(acts, target_z, d.qacc_warmstart.copy()[None])[0]
    actual = sum(env.step(a.astype(np.float32))[1] for a in acts[0])
    assert abs(planned - actual) < 1e-4, (planned, actual)
    env.close()


def test_a_missing_demonstration_file_is_named_in_one_line(adroit, tmp_path):
    from qdffdt_bench.util.errors import DatasetError

    spec = make_spec(adroit, task="pen-human", sets=[f'options.demo_file="{tmp_path / "none.npz"}"'])
    with pytest.raises(DatasetError, match=r"^no demonstrations at .*none\.npz; make them with `qdffdt-bench adroit "
                                           r"demonstrate`$"):
        adroit.demos(spec)


def test_minaris_200_step_pen_episodes_are_scored_over_the_evaluations_100(adroit, tmp_path, monkeypatch):
    """Minari's ``D4RL/pen/*-v2`` episodes run 200 steps; D4RL v1's (the paper's, our evaluation's) 100, and
    the reference scores are for 100. The data's score counts each episode's first ``eval.horizon`` steps,
    as an agent's episode is cut, and the provenance says which horizon and what the dataset declares."""
    import gymnasium as gym
    import gymnasium_robotics
    import minari

    from qdffdt_bench.data.sources import dataset_record

    gym.register_envs(gymnasium_robotics)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    env = gym.make("AdroitHandPen-v1", max_episode_steps=200)  # as Minari's pen-v2 datasets declare it
    write_minari_layout("D4RL/pen/cloned-v2", env, episodes=2, steps=200, ref_min_score=96.3, ref_max_score=3024.3)
    spec = make_spec(adroit, task="pen-cloned", sets=['data.dataset_id="D4RL/pen/cloned-v2"', "data.collect=false"])
    assert spec.eval.horizon == 100
    ds = load_dataset(spec, adroit)
    raw = minari.load_dataset("D4RL/pen/cloned-v2")
    assert np.allclose(ds.score_returns(), [ep.rewards[:100].sum() for ep in raw.iterate_episodes()], rtol=1e-5)
    assert not np.allclose(ds.score_returns(), [ep.rewards.sum() for ep in raw.iterate_episodes()], rtol=1e-3)
    rec = dataset_record(spec, ds.info)
    assert rec["kind"] == "minari" and rec["data_score_horizon"] == 100 and rec["episode_steps_max"] == 200
    assert rec["declared"]["env_spec"]["max_episode_steps"] == 200
    assert rec["declared"]["env_spec"]["id"] == "AdroitHandPen-v1"
    assert [rec["declared"]["ref_min_score"], rec["declared"]["ref_max_score"]] == [96.3, 3024.3]
    assert rec["ref_scores_used"] == [spec.eval.ref_min, spec.eval.ref_max]
    assert rec["task_check"]["checked"] and rec["task_check"]["passed"]


def test_the_datasets_own_horizon_and_references_when_asked(adroit, tmp_path, monkeypatch):
    """``eval.protocol = dataset`` on a Minari pen-v2 layout: the eval env's 200 steps and the dataset's own
    reference scores score the run, where the task's protocol is D4RL v1's 100 steps and references."""
    import gymnasium as gym
    import gymnasium_robotics

    from qdffdt_bench.run.api import resolve

    gym.register_envs(gymnasium_robotics)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    write_minari_layout("D4RL/pen/human-v2", gym.make("AdroitHandPen-v1", max_episode_steps=200), steps=3,
                        ref_min_score=-50.0, ref_max_score=5000.0)
    base = ['data.dataset_id="D4RL/pen/human-v2"', "data.collect=false"]
    task, _ = resolve(adroit, "pen-human", "qdffdt", "smoke", base)
    own, _ = resolve(adroit, "pen-human", "qdffdt", "smoke", [*base, 'eval.protocol="dataset"'])
    assert (task.eval.horizon, task.eval.ref_min, task.eval.ref_max) != (200, -50.0, 5000.0)
    assert (own.eval.horizon, own.eval.ref_min, own.eval.ref_max) == (200, -50.0, 5000.0)


def test_adroit_passes_the_conformance_checker(adroit, registry):
    """qdffdt_bench.testing.check_suite on pen-human, written from the committed demonstrations (checked to be
    there first, with the BC policy the behaviour score runs): 4 training steps, one 50-step episode."""
    from qdffdt_bench.testing import check_suite

    o = adroit.options(make_spec(adroit, task="pen-human"))
    assert AdroitSuite.asset(o.demo_file).is_file() and AdroitSuite.asset(o.bc_policy_file).is_file()
    check_suite(adroit, "pen-human", registry=registry, overrides={"options.behavior_episodes": 1})
