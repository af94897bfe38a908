"""Maze2D: planner, collector, Minari round trip, D4RL HDF5, fixed-goal relabelling, CLI train+eval."""

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import make_spec
from qdffdt_bench.cli import app
from qdffdt_bench.data import minari_io
from qdffdt_bench.data.sources import dataset_status, load_dataset
from qdffdt_gridmaze.base import make_maze_env
from qdffdt_gridmaze.planner import GridPlanner
from qdffdt_maze.suite import fixed_goal_reward

pytestmark = pytest.mark.maze2d


@pytest.fixture(scope="module")
def maze(registry):
    return registry.suite("maze2d")


def test_grid_planner_shortest_paths():
    from gymnasium_robotics.envs.maze.maps import U_MAZE

    p = GridPlanner(U_MAZE)
    d = p.distances((1, 1))
    assert d[1, 1] == 0 and d[1, 3] == 2 and d[3, 1] == 6 and d[0, 0] == -1
    path, cell = [], (3, 1)
    while cell != (1, 1):
        cell = p.next_cell(cell, (1, 1))
        path.append(cell)
    assert path == [(3, 2), (3, 3), (2, 3), (1, 3), (1, 2), (1, 1)]


@pytest.mark.parametrize("task", ["umaze", "medium", "large"])
def test_collector_reaches_goals(maze, task):
    """The noisy behaviour controller reaches random goals from random starts (measured: 20/20 on each)."""
    spec = make_spec(maze, task=task)
    assert maze.reach_rate(spec, episodes=20) >= 0.9


def test_minari_round_trip_and_relabelled_rewards(maze, tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    spec = make_spec(maze, task="umaze", sets=['data.dataset_id="qdffdt/maze2d/test-v0"'])
    maze.collect(spec, steps=3000, seed=7)
    ref, goals = maze.generate(spec, steps=3000, seed=7)
    ds = load_dataset(spec, maze)
    assert ds.info.stand_in and ds.info.metadata["provenance"]["goals_reached"] == goals > 0
    assert len(ds.trajectories) == len(ref) and sum(len(t) for t in ds.trajectories) == 3000
    goal = maze.goal_xy(spec)
    for a, b in zip(ds.trajectories, ref, strict=True):
        assert np.array_equal(a.observations, b.observations["observation"].astype(np.float32))
        assert np.array_equal(a.actions, b.actions)
        # the stored and the loaded rewards both follow the fixed evaluation goal
        assert np.array_equal(a.rewards, b.rewards)
        assert np.array_equal(a.rewards, (np.linalg.norm(a.observations[1:, :2] - goal, axis=1) <= 0.5))
    import minari

    assert minari.load_dataset("qdffdt/maze2d/test-v0").storage.metadata["ref_max_score"] == 161.86
    # the direct HDF5 reader (dict observations, several chunks) gives what Minari's iterate_episodes gives
    from qdffdt_bench.data import minari_io

    assert minari_io._h5_readable(minari.load_dataset("qdffdt/maze2d/test-v0"))
    monkeypatch.setattr(minari_io, "READ_CHUNK", 7)
    fast = minari_io.read_minari("qdffdt/maze2d/test-v0", maze.obs_transform(spec))
    monkeypatch.setattr(minari_io, "_h5_readable", lambda ds: False)
    slow = minari_io.read_minari("qdffdt/maze2d/test-v0", maze.obs_transform(spec))
    assert len(fast.trajectories) == len(slow.trajectories) == len(ref)
    for a, b in zip(fast.trajectories, slow.trajectories, strict=True):
        assert np.array_equal(a.observations, b.observations) and np.array_equal(a.actions, b.actions)
        assert np.array_equal(a.rewards, b.rewards) and a.terminated == b.terminated


def test_eval_env_rewards_the_fixed_goal(maze):
    spec = make_spec(maze, task="medium")
    env = maze.make_env(spec)
    obs, _ = env.reset(seed=0, options={"reset_cell": np.array([6, 6]), "goal_cell": None})
    assert obs.shape == (4,) and obs.dtype == np.float32
    _, r, term, _, _ = env.step(np.zeros(2, np.float32))
    assert r == float(fixed_goal_reward(env.unwrapped.data.qpos[:2], maze.goal_xy(spec), 0.5)) == 1.0
    assert not term  # a continuing task: the ball may stay and keep collecting reward
    obs, _ = env.reset(seed=0, options={"reset_cell": np.array([1, 1]), "goal_cell": None})
    assert env.step(np.zeros(2, np.float32))[1] == 0.0


def test_d4rl_hdf5_source(maze, tmp_path, monkeypatch):
    import h5py

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "empty"))
    n = 50
    g = np.random.default_rng(0)
    obs = g.normal(size=(n, 4)).astype(np.float32)
    obs[5:10, :2] = [1.0, 1.0]  # D4RL frame: (row, col) = the goal cell of umaze
    with h5py.File(tmp_path / "maze2d-umaze-v1.hdf5", "w") as f:
        f["observations"] = obs
        f["actions"] = g.uniform(-1, 1, size=(n, 2)).astype(np.float32)
        f["rewards"] = np.full(n, 7.0, np.float32)  # wrong on purpose: relabelling replaces it
        f["terminals"] = np.zeros(n, bool)
        f["timeouts"] = np.arange(n) % 10 == 9
    spec = make_spec(maze, task="umaze", sets=[f'data.hdf5_path="{tmp_path / "maze2d-umaze-v1.hdf5"}"'])
    assert dataset_status(spec, maze) == "hdf5"
    ds = load_dataset(spec, maze)
    assert ds.info.source == "hdf5" and [len(t) for t in ds.trajectories] == [10] * 5
    assert np.allclose(ds.trajectories[0].observations[5, :2], maze.goal_xy(spec))  # converted frame
    assert list(ds.trajectories[0].rewards[4:9]) == [1.0] * 5  # r_t rewards arriving at s_{t+1}
    assert set(np.concatenate([t.rewards for t in ds.trajectories])) <= {0.0, 1.0}


def test_missing_dataset_without_collection(maze, tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    res = CliRunner().invoke(app, ["run", "--suite", "maze2d", "--task", "umaze", "--no-collect",
                                   "--out", str(tmp_path)])
    assert res.exit_code == 2 and "qdffdt-bench collect --suite maze2d --task umaze" in res.output
    assert not minari_io.exists_locally("qdffdt/maze2d/umaze-v0")


def test_train_and_eval_through_the_cli(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "store"))
    sets = ["data.collect_steps=5000", "train.steps=300", "train.eval_every=300", "value.v_steps=100",
            "value.alpha_steps=100", "eval.episodes=4", "eval.n_envs=4", "options.behavior_episodes=2"]
    res = CliRunner().invoke(app, ["run", "--suite", "maze2d", "--task", "umaze", "--variant", "qdffdt",
                                   "--preset", "smoke", "--seeds", "1", "--out", str(tmp_path / "runs"),
                                   *[x for s in sets for x in ("--set", s)]])
    assert res.exit_code == 0, res.output
    assert "normalized score" in res.output and "maze2d/umaze" in res.output
    import json

    summary = json.loads(next((tmp_path / "runs").rglob("summary.json")).read_text())
    assert summary["stand_in"] and summary["dataset_id"] == "qdffdt/maze2d/umaze-smoke-v0"
    assert set(summary["behavior"]) == {"behavior", "planner_to_goal"}


def test_a_goal_inside_a_wall_is_caught_without_running(tmp_path):
    """Suite.check: `spec validate` and `run` name the option and value in one line, exit 2."""
    from conftest import REPO

    bad = tmp_path / "maze2d.toml"
    spec = REPO / "plugins" / "qdffdt_maze" / "maze2d.toml"
    bad.write_text(spec.read_text().replace("goal_cell = [1, 1]", "goal_cell = [0, 0]"))
    res = CliRunner().invoke(app, ["spec", "validate", str(bad)])
    assert res.exit_code == 2
    assert res.output.strip().splitlines() == [
        f"{bad}: tasks.umaze (preset paper): options.goal_cell: [0, 0] is a wall of PointMaze_UMaze-v3",
        f"{bad}: tasks.umaze (preset smoke): options.goal_cell: [0, 0] is a wall of PointMaze_UMaze-v3",
        f"{bad}: tasks.umaze (preset cpu): options.goal_cell: [0, 0] is a wall of PointMaze_UMaze-v3"]
    res = CliRunner().invoke(app, ["run", "--suite", "maze2d", "--task", "umaze", "--out", str(tmp_path),
                                   "--set", "options.goal_cell=[0, 0]"])
    assert res.exit_code == 2 and "options.goal_cell: [0, 0] is a wall of PointMaze_UMaze-v3" in res.output
    assert [line for line in res.output.splitlines() if line.startswith("error:")] == res.output.strip().splitlines()
    assert CliRunner().invoke(app, ["spec", "validate", str(spec)]).exit_code == 0


@pytest.mark.parametrize("env_id", ["PointMaze_UMaze-v3", "PointMaze_Large-v3", "AntMaze_Medium-v4"])
def test_cell_centres_match_the_envs_own_maze(env_id):
    """planner.cell_centre (no env built) is gymnasium-robotics' Maze.cell_rowcol_to_xy for every free cell."""

    from qdffdt_gridmaze.planner import cell_centre

    env = make_maze_env(env_id)
    maze = env.unwrapped.maze
    for cell in GridPlanner(maze.maze_map).cells:
        assert np.allclose(cell_centre(maze.maze_map, cell, maze.maze_size_scaling),
                           maze.cell_rowcol_to_xy(np.array(cell)))
    env.close()


def test_a_stopped_collection_keeps_its_chunks_and_resumes_to_the_same_dataset(maze, tmp_path, monkeypatch):
    """A real SIGTERM mid-collection (sent once the first chunk is on disk): the collection stops with one line
    saying how much was kept and where, the store holds no dataset, and the same call resumes from the kept
    chunks to a dataset equal to an uninterrupted collection's; the kept chunks are then removed."""
    import os
    import signal
    import threading
    import time

    import minari

    from qdffdt_bench.data.sources import collect_dataset
    from qdffdt_bench.util.interrupt import Interrupted

    monkeypatch.setattr(type(maze), "collect_chunk_steps", 2000)
    spec = make_spec(maze, task="umaze", sets=['data.dataset_id="qdffdt/maze2d/chunks-v0"'])
    store = tmp_path / "stopped"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(store))
    partial = store / ".partial" / "qdffdt/maze2d/chunks-v0"

    def stop_after_first_chunk():
        deadline = time.time() + 60
        while not list(partial.glob("*/chunk_00000.npz")) and time.time() < deadline:
            time.sleep(0.005)
        os.kill(os.getpid(), signal.SIGTERM)

    watcher = threading.Thread(target=stop_after_first_chunk)
    watcher.start()
    with pytest.raises(Interrupted) as exc:
        collect_dataset(spec, maze, steps=10_000, seed=3)
    watcher.join()
    kept = sorted(p.name for p in partial.glob("*/chunk_*.npz"))
    assert kept and len(kept) < 5 and not minari_io.exists_locally("qdffdt/maze2d/chunks-v0")
    assert f"{len(kept)} of 5 chunks ({2000 * len(kept)} of 10000 steps) kept in {store}/.partial/" in str(exc.value)
    assert collect_dataset(spec, maze, steps=10_000, seed=3)
    assert not partial.exists()
    resumed = list(minari.load_dataset("qdffdt/maze2d/chunks-v0").iterate_episodes())
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "whole"))
    assert collect_dataset(spec, maze, steps=10_000, seed=3)
    whole = list(minari.load_dataset("qdffdt/maze2d/chunks-v0").iterate_episodes())
    assert len(resumed) == len(whole) > 5
    for a, b in zip(resumed, whole, strict=True):
        assert np.array_equal(a.actions, b.actions) and np.array_equal(a.rewards, b.rewards)
        assert all(np.array_equal(a.observations[k], b.observations[k]) for k in b.observations)


def test_minaris_pointmaze_layout_loads_and_a_goal_elsewhere_is_refused(maze, tmp_path, monkeypatch):
    """Minari's ``D4RL/pointmaze/umaze-v2`` layout (dict observations, random goals on the registered map)
    loads for the umaze task; data collected with a fixed goal in another cell are refused by what their map
    declares, with the ``--set`` that evaluates the data's own goal."""

    from conftest import write_minari_layout
    from qdffdt_bench.util.errors import DatasetError

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    write_minari_layout("D4RL/pointmaze/umaze-v2", make_maze_env("PointMaze_UMaze-v3", continuing_task=True), steps=10)
    sets = ['data.dataset_id="D4RL/pointmaze/umaze-v2"', "data.collect=false"]
    ds = load_dataset(make_spec(maze, task="umaze", sets=sets), maze)
    assert ds.info.metadata["task_check"]["passed"] and ds.trajectories[0].observations.shape == (11, 4)
    fixed = [[1, 1, 1, 1, 1], [1, 0, 0, 0, 1], [1, 1, 1, 0, 1], [1, "g", 0, 0, 1], [1, 1, 1, 1, 1]]
    write_minari_layout("D4RL/pointmaze/fixed-v2", make_maze_env("PointMaze_UMaze-v3", maze_map=fixed), steps=5)
    sets = ['data.dataset_id="D4RL/pointmaze/fixed-v2"', "data.collect=false"]
    with pytest.raises(DatasetError, match=r"declares env_spec.kwargs.maze_map \(goal cells\) = \[\[3, 1\]\], "
                                           r"but task maze2d/umaze evaluates \[\[1, 1\]\].* "
                                           r"`--set options.goal_cell=\[3,1\]`"):
        load_dataset(make_spec(maze, task="umaze", sets=sets), maze)


def test_maze2d_passes_the_conformance_checker(maze, registry):
    """qdffdt_bench.testing.check_suite on umaze: a 2000-step collection, 4 training steps, one 50-step
    episode, one behaviour episode."""
    from qdffdt_bench.testing import check_suite

    check_suite(maze, "umaze", registry=registry, collect_steps=2000, overrides={"options.behavior_episodes": 1})


def test_maze_envs_leave_no_file_in_the_temp_dir(registry):
    """gymnasium-robotics writes each maze's MJCF into the system temp dir and never deletes it; the suites make
    their envs through make_maze_env, which leaves nothing there (and the env still runs). Each env's own file is
    checked, not a listing of the temp dir, which other tests running beside this one write to."""
    import os
    import tempfile

    import gymnasium as gym

    suite = registry.suite("maze2d")  # registers gymnasium-robotics' envs
    bare = gym.make("PointMaze_UMaze-v3")  # the leak this guards against, so the check below can fail
    leaked = bare.unwrapped.tmp_xml_file_path
    bare.close()
    assert os.path.dirname(leaked) == tempfile.gettempdir() and os.path.isfile(leaked)
    os.remove(leaked)
    env = suite.raw_eval_env(make_spec(suite, "umaze", "dt", "smoke"))
    env.reset(seed=0)
    env.step(env.action_space.sample())
    env.close()
    made = env.unwrapped.tmp_xml_file_path
    assert not os.path.exists(made) and not os.path.exists(os.path.dirname(made))
    assert os.path.dirname(os.path.dirname(made)) == tempfile.gettempdir()  # it was in a private dir, now gone
