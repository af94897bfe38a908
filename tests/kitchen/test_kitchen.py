"""Kitchen: the scripted subtask controllers, D4RL's evaluation rule, collection and Minari round trips
(ours and D4RL's layout), the partial / mixed definitions, and train + eval through the CLI."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import make_spec, write_d4rl_hdf5, write_minari_layout
from qdffdt_bench.cli import app
from qdffdt_bench.data.sources import load_dataset
from qdffdt_bench.data.trajectories import Trajectory
from qdffdt_bench.util.errors import DatasetError
from qdffdt_kitchen.control import PLANS, SUBTASKS
from qdffdt_kitchen.suite import completion_steps, relabel, sequences

pytestmark = pytest.mark.kitchen

TARGETS = ["microwave", "kettle", "bottom burner", "light switch"]  # mixed's
PARTIAL = ["microwave", "kettle", "light switch", "slide cabinet"]  # partial's and complete's
# D4RL's registration (d4rl/kitchen/__init__.py): kitchen-complete-v0 and kitchen-partial-v0 use
# KitchenMicrowaveKettleLightSliderV0, kitchen-mixed-v0 KitchenMicrowaveKettleBottomBurnerLightV0
D4RL_TARGETS = {"complete": PARTIAL, "partial": PARTIAL, "mixed": TARGETS}


@pytest.fixture(scope="module")
def kitchen(registry):
    return registry.suite("kitchen")


@pytest.mark.parametrize("subtask", sorted(PLANS))
def test_each_subtask_controller_succeeds_from_its_start_state(kitchen, subtask):
    """Each plan, alone from ``env.reset()`` with the data's N(0, 0.1²) action noise, completes its subtask
    by the env's own rule (within 0.3 of the goal) in 2 of 2 episodes and in under 150 steps."""
    env = kitchen.raw_env([subtask], 150, terminate=True)
    rng = np.random.default_rng(0)
    for ep in range(2):
        _, acts, done = kitchen.demonstrate(env, [subtask], 0.1, rng, 150, seed=ep)
        assert done == [subtask], (subtask, ep, len(acts))
        assert len(acts) < 150
    env.close()


def test_eval_env_is_d4rls(kitchen):
    """59-d observations, the four targets, horizon 280, 25 points per target; a target counts once."""
    spec = make_spec(kitchen, task="mixed", preset="paper")
    assert spec.eval.horizon == 280 and (spec.eval.ref_min, spec.eval.ref_max) == (0.0, 4.0)
    assert spec.model.embed_dim == 512 and spec.model.context_len == 5 and spec.value.sigma == 0.7
    assert spec.train.lambda_bc == 20.0 and make_spec(kitchen, task="partial", preset="paper").train.lambda_bc == 50.0
    env = kitchen.make_env(spec)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (59,) and obs.dtype == np.float32
    u = env.unwrapped
    assert set(u.goal) == set(TARGETS)
    # put the microwave door at its goal: reward 1 once, then 0 while it stays there
    qpos, qvel = u.data.qpos.copy(), u.data.qvel.copy()
    qpos[22] = -0.75
    u.robot_env.set_state(qpos, qvel)
    _, r1, *_ = env.step(np.zeros(9, np.float32))
    _, r2, term, _, info = env.step(np.zeros(9, np.float32))
    assert (r1, r2, term, info["success"]) == (1.0, 0.0, False, False)
    env.close()


def test_completion_from_observations_matches_the_envs_own_reward(kitchen):
    """``completion_steps`` (read off the 59-d observation) finds the step at which the env itself pays the
    reward, on a real demonstrator episode per subtask kind (a door, the kettle's 7-d pose, a knob)."""
    from qdffdt_kitchen.control import Demonstrator

    for task in ("microwave", "kettle", "top burner"):
        env = kitchen.raw_env([task], 150, terminate=True)
        obs, _ = env.reset(seed=3)
        demo, states, rewards = Demonstrator(env, [task], 0.0, np.random.default_rng(0)), [obs["observation"]], []
        for _ in range(150):
            obs, r, term, trunc, _ = env.step(demo.act())
            demo.advance()
            states.append(obs["observation"])
            rewards.append(r)
            if term or trunc:
                break
        env.close()
        assert rewards.count(1.0) == 1, task
        assert completion_steps(np.stack(states), [task]) == {task: rewards.index(1.0)}, task


def test_relabel_counts_each_target_once_and_ends_when_all_are_done():
    """r_t = 1 at each target's first step within 0.3 of its goal (observation index = qpos index + 9); the
    episode is cut (terminal) after the last target, or kept whole when one is missing."""
    from gymnasium_robotics.envs.franka_kitchen.kitchen_env import OBS_ELEMENT_GOALS, OBS_ELEMENT_INDICES

    T = 10
    obs = np.zeros((T + 1, 59), np.float32)
    when = {"microwave": 2, "kettle": 4, "bottom burner": 5, "light switch": 7}
    for task, t in when.items():
        obs[t + 1:, OBS_ELEMENT_INDICES[task] + 9] = OBS_ELEMENT_GOALS[task]
    obs[9:, 22 + 9] = 0.0  # the microwave door swings shut later: still counted once
    traj = Trajectory(obs, np.zeros((T, 9), np.float32), np.zeros(T, np.float32), False)
    assert completion_steps(obs, TARGETS) == when
    out = relabel(traj, TARGETS)
    assert out.terminated and len(out) == 8 and list(np.flatnonzero(out.rewards)) == [2, 4, 5, 7]
    partial = relabel(traj, TARGETS + ["slide cabinet"])
    assert not partial.terminated and len(partial) == T and partial.rewards.sum() == 4


def test_every_tasks_targets_are_d4rls(kitchen):
    """Each task, at every preset, evaluates (and relabels for) the four subtasks D4RL registers for it."""
    assert set(kitchen.tasks()) == set(D4RL_TARGETS)
    for task, want in D4RL_TARGETS.items():
        for preset in kitchen.presets():
            assert kitchen.options(make_spec(kitchen, task=task, preset=preset)).targets == want, (task, preset)
        env = kitchen.make_env(make_spec(kitchen, task=task, preset="paper"))
        assert set(env.unwrapped.goal) == set(want)
        env.close()


def test_a_stand_in_collected_for_other_targets_is_refused(kitchen):
    """partial's stand-ins collected before its targets were D4RL's (mixed's then) are refused, not rescored."""
    from qdffdt_bench.data.trajectories import Dataset, DatasetInfo

    old = Dataset([], False, 9, DatasetInfo("qdffdt/kitchen/partial-cpu-v0", "minari", True,
                                            {"provenance": {"targets": TARGETS}}))
    with pytest.raises(DatasetError, match=r"collected for the targets .*bottom burner.* evaluates .*slide cabinet"):
        kitchen.postprocess(make_spec(kitchen, task="partial"), old)


def test_mixed_never_holds_all_four_targets_and_partial_does():
    """The definitions as sequences (with every subtask's plan the pools are C(7, 4) = 35 sets): mixed draws
    only from sets other than the targets; partial adds the targets' own sequence."""
    mixed, partial = sequences("mixed", TARGETS), sequences("partial", TARGETS)
    assert mixed and all(set(s) != set(TARGETS) for s in mixed)
    assert [s for s in SUBTASKS if s in TARGETS] in partial
    assert all(len(s) == 4 and s == sorted(s, key=SUBTASKS.index) for s in mixed + partial)
    assert sequences("complete", TARGETS) == [["microwave", "kettle", "bottom burner", "light switch"]]


def test_collection_round_trip(kitchen, tmp_path, monkeypatch):
    """A small partial dataset written as a real Minari dataset in D4RL's dict layout (all seven subtasks in
    the goal dicts) reads back flattened to 59-d, relabelled, with its provenance."""
    import minari

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    spec = make_spec(kitchen, task="mixed", sets=['data.dataset_id="qdffdt/kitchen/test-v0"',
                                                  'options.data_mode="partial"', "options.episode_steps=300",
                                                  "options.target_fraction=1.0"])
    kitchen.collect(spec, steps=600, seed=1)
    ref, stats = kitchen.generate(spec, steps=600, seed=1)
    stored = minari.load_dataset("qdffdt/kitchen/test-v0")
    lengths = [len(e) for e in stored]
    # an episode ends with its sequence (≈ 250-300 steps for the four targets) or at 300 steps
    assert lengths == [len(t) for t in ref] and sum(lengths) == 600 and len(lengths) == 3
    assert all(200 < n <= 300 for n in lengths[:2])
    assert stats["target_sequence_episodes"] == 3 and stats["episodes"] == 3
    for e, b in zip(stored, ref, strict=True):
        assert e.observations["observation"].shape[1] == 59 and set(e.observations["achieved_goal"]) == set(SUBTASKS)
        assert np.allclose(e.observations["observation"], b.observations["observation"])
        assert np.array_equal(e.rewards, b.rewards)
    ds = load_dataset(spec, kitchen)
    prov = ds.info.metadata["provenance"]
    assert ds.info.stand_in and prov["data_mode"] == "partial" and prov["targets"] == TARGETS
    for a, b in zip(ds.trajectories, ref, strict=True):
        want = relabel(Trajectory(b.observations["observation"], b.actions, b.rewards, False), TARGETS)
        assert a.observations.shape[1] == 59 and np.allclose(a.observations, want.observations)
        assert np.array_equal(a.rewards, want.rewards) and a.terminated == want.terminated
    # the demonstrator did its job in the full episodes: most targets completed, and partial data hold
    # episodes that complete all four (terminal after relabelling)
    assert sum(t.rewards.sum() for t in ds.trajectories[:2]) >= 6
    assert any(t.terminated and t.rewards.sum() == 4 for t in ds.trajectories)


def test_a_minari_dataset_in_d4rls_layout_loads_by_id(kitchen, tmp_path, monkeypatch):
    """A tiny ``D4RL/kitchen/mixed-v2`` written with Minari's own API from FrankaKitchen-v1 rollouts (dict
    observations with the four targets' goal dicts, no qdffdt provenance) loads by id as 59-d states."""
    import minari
    from minari.data_collector import EpisodeBuffer

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    env = kitchen.raw_env(TARGETS, 60, terminate=False)
    buffers = []
    for ep in range(2):
        obs, _ = env.reset(seed=ep)
        env.action_space.seed(ep)
        steps, acts, rews = [obs], [], []
        for _ in range(60):
            a = env.action_space.sample() * 0.1
            obs, r, *_ = env.step(a)
            steps.append(obs)
            acts.append(a)
            rews.append(r)
        observations = {"observation": np.stack([o["observation"] for o in steps]),
                        **{k: {t: np.stack([o[k][t] for o in steps]) for t in TARGETS}
                           for k in ("achieved_goal", "desired_goal")}}
        buffers.append(EpisodeBuffer(id=ep, observations=observations, actions=np.stack(acts), rewards=rews,
                                     terminations=[False] * 60, truncations=[False] * 59 + [True]))
    minari.create_dataset_from_buffers("D4RL/kitchen/mixed-v2", buffers, env=env, algorithm_name="random",
                                       author="test", author_email="t@e.st", code_permalink="https://example.org")
    spec = make_spec(kitchen, task="mixed", sets=['data.dataset_id="D4RL/kitchen/mixed-v2"', "data.collect=false"])
    ds = load_dataset(spec, kitchen)
    assert ds.info.source == "minari" and not ds.info.stand_in
    raw = minari.load_dataset("D4RL/kitchen/mixed-v2")[0]
    assert [len(t) for t in ds.trajectories] == [60, 60]
    assert np.allclose(ds.trajectories[0].observations, raw.observations["observation"])
    assert all(not t.rewards.any() and not t.terminated for t in ds.trajectories)


def test_d4rls_hdf5_layout_is_refused_naming_the_file(kitchen, tmp_path):
    from qdffdt_bench.util.errors import DatasetError

    path = write_d4rl_hdf5(tmp_path / "kitchen-mixed-v0.hdf5", 60, 9)
    spec = make_spec(kitchen, task="mixed", sets=[f'data.hdf5_path="{path}"'])
    with pytest.raises(DatasetError, match=r"kitchen-mixed-v0\.hdf5: observations: kitchen observations must be "
                                           r"FrankaKitchen-v1's 59-d state, got 60-d \(D4RL's HDF5 layout"):
        load_dataset(spec, kitchen)


def test_train_and_eval_through_the_cli_from_an_empty_store(kitchen, tmp_path, monkeypatch):
    """The issue's command at the smoke preset, from an empty store: collects, trains, evaluates."""
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "store"))
    res = CliRunner().invoke(app, ["run", "--suite", "kitchen", "--task", "mixed", "--variant", "qdffdt",
                                   "--preset", "smoke", "--out", str(tmp_path / "runs")])
    assert res.exit_code == 0, res.output
    assert "normalized score" in res.output and "kitchen/mixed" in res.output
    summary = json.loads(next((tmp_path / "runs").rglob("summary.json")).read_text())
    assert summary["stand_in"] and summary["dataset_id"] == "qdffdt/kitchen/mixed-smoke-v0"
    assert set(summary["behavior"]) == {"demonstrator_to_targets"}
    assert 0.0 <= summary["final_score"] <= 100.0 and summary["data_score_mean"] < 100.0
    # the collected mixed data: no episode completes all four targets (relabelled: none ends terminal)
    import minari

    stored = minari.load_dataset("qdffdt/kitchen/mixed-smoke-v0")
    assert stored.total_steps == 3000 and stored.total_episodes >= 9
    ds = load_dataset(make_spec(kitchen, task="mixed"), kitchen)
    assert ds.trajectories and not any(t.terminated for t in ds.trajectories)
    assert max(t.rewards.sum() for t in ds.trajectories) <= 3


def test_minaris_partial_layout_loads_for_partial_and_is_refused_for_mixed(kitchen, tmp_path, monkeypatch):
    """Minari's ``D4RL/kitchen/partial-v2`` declares its targets in the env spec's ``tasks_to_complete``
    (microwave, kettle, light switch, slide cabinet). They are partial's (and complete's): it loads there, with
    the check recorded; given to mixed (bottom burner instead of slide cabinet) it is refused in one line naming
    both target sets, nothing relabelled."""
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    partial = ["microwave", "kettle", "light switch", "slide cabinet"]
    write_minari_layout("D4RL/kitchen/partial-v2", kitchen.raw_env(partial, 20, terminate=False), steps=20,
                        algorithm_name="human")
    sets = ['data.dataset_id="D4RL/kitchen/partial-v2"', "data.collect=false"]
    ds = load_dataset(make_spec(kitchen, task="partial", sets=sets), kitchen)
    check = ds.info.metadata["task_check"]
    assert check["passed"] and check["fields"]["env_spec.kwargs.tasks_to_complete"]["dataset"] == sorted(partial)
    with pytest.raises(DatasetError) as exc:
        load_dataset(make_spec(kitchen, task="mixed", sets=sets), kitchen)
    msg = str(exc.value)
    assert "\n" not in msg and "partial-v2" in msg
    assert ("declares env_spec.kwargs.tasks_to_complete = [\"kettle\", \"light switch\", \"microwave\", \"slide "
            "cabinet\"], but task kitchen/mixed evaluates [\"bottom burner\", \"kettle\", \"light switch\", "
            "\"microwave\"]") in msg


def test_the_datasets_own_eval_env_scores_the_run_when_asked(kitchen, tmp_path, monkeypatch):
    """``eval.protocol = dataset``: the task takes the targets (and horizon) of the dataset's own eval env
    spec, so partial-v2 data given to the mixed task are scored on partial's four targets, and provenance says
    which protocol scored the run."""
    from qdffdt_bench.data.sources import dataset_record
    from qdffdt_bench.run.api import resolve

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    partial = ["microwave", "kettle", "light switch", "slide cabinet"]
    write_minari_layout("D4RL/kitchen/partial-v2", kitchen.raw_env(partial, 20, terminate=False),
                        eval_env=kitchen.raw_env(partial, 280).spec, algorithm_name="human")
    sets = ['data.dataset_id="D4RL/kitchen/partial-v2"', "data.collect=false", 'eval.protocol="dataset"']
    spec, label = resolve(kitchen, "mixed", "qdffdt", "smoke", sets)
    assert spec.suite_options.targets == partial and spec.eval.horizon == 280 and "eval.protocol=dataset" in label
    ds = load_dataset(spec, kitchen)
    rec = dataset_record(spec, ds.info)
    assert rec["eval_protocol"] == "dataset" and rec["task_check"]["why"].startswith("eval.protocol = dataset")


def test_kitchen_passes_the_conformance_checker(kitchen, registry):
    """qdffdt_bench.testing.check_suite on partial: a 500-step collection (two demonstrations), 4 training
    steps, one 50-step episode, one behaviour episode."""
    from qdffdt_bench.testing import check_suite

    check_suite(kitchen, "partial", registry=registry, collect_steps=500,
                overrides={"options.behavior_episodes": 1})
