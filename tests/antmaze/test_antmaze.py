"""AntMaze: the committed goal-reaching ant, the planner driving it, collection, Minari round trips
(ours and D4RL's layout), the fixed-goal rule, and train + eval through the CLI."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import REPO, make_spec, write_d4rl_hdf5, write_minari_layout
from qdffdt_antmaze.ant import AntActor, features, is_flipped, quat_yaw
from qdffdt_antmaze.behavior import waypoint_eval
from qdffdt_antmaze.suite import fixed_goal_reward, flat_state, goal_segments
from qdffdt_bench.cli import app
from qdffdt_bench.data.sources import load_dataset
from qdffdt_bench.data.trajectories import Trajectory
from qdffdt_gridmaze.base import make_maze_env

pytestmark = pytest.mark.antmaze

COMMITTED = REPO / "plugins" / "qdffdt_antmaze" / "behavior" / "antmaze"


@pytest.fixture(scope="module")
def antmaze(registry):
    return registry.suite("antmaze")


def _yaw_quat(a):
    return np.array([np.cos(a / 2), 0.0, 0.0, np.sin(a / 2)])


def _qmul(p, q):
    w1, x1, y1, z1 = p
    w2, x2, y2, z2 = q
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def test_features_do_not_see_the_heading():
    """Rotating the whole world (torso, velocities, waypoint) about z leaves the controller's input unchanged,
    and a pure yaw quaternion's yaw is read back."""
    g = np.random.default_rng(0)
    q = np.concatenate([[0.6], _qmul(_yaw_quat(0.3), [0.99, 0.05, -0.08, 0.0]), g.normal(size=8)])
    q[1:5] /= np.linalg.norm(q[1:5])
    v, xy, wp = g.normal(size=14), np.array([1.0, -2.0]), np.array([3.0, 0.5])
    f1 = features(xy, q, v, wp)
    for a in (0.7, -2.5, np.pi):
        rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        q2, v2 = q.copy(), v.copy()
        q2[1:5] = _qmul(_yaw_quat(a), q[1:5])
        v2[:2] = rot @ v[:2]
        assert np.allclose(features(rot @ xy, q2, v2, rot @ wp), f1, atol=1e-5)
    assert np.isclose(quat_yaw(_yaw_quat(1.2)), 1.2)
    assert f1.shape == (28,) and np.isclose(np.linalg.norm(f1[-2:]), 2.0)  # 3 m away: clipped to 2 m


def test_committed_ant_reaches_waypoints_on_open_ground():
    """The committed actor, loaded without stable-baselines3, walks to waypoints in random directions (the
    manifest records the full measurement: see its ``selected`` entry)."""
    manifest = json.loads((COMMITTED / "manifest.json").read_text())
    actor = AntActor.load(COMMITTED / "actor.pt")
    m = waypoint_eval(lambda f: actor.act(f), episodes=3, legs=3)
    assert m["waypoint_rate"] >= 0.75 and m["speed"] > 0.5, m
    assert manifest["selected"]["waypoint_rate"] >= 0.8


def test_planner_and_ant_reach_the_umaze_goal(antmaze):
    """The gate's experiment on a few episodes: fixed start → fixed goal round the U, no noise."""
    spec = make_spec(antmaze, task="umaze")
    hits = antmaze.navigate(spec, episodes=4, seed=0, mode="goal")
    assert sum(hits) >= 3, hits
    gate = antmaze.manifest(spec)["gate"]
    assert gate["AntMaze_UMaze-v4"]["rate"] >= 0.8 and gate["AntMaze_Medium-v4"]["rate"] >= 0.6


def test_eval_env_is_d4rls(antmaze):
    spec = make_spec(antmaze, task="medium-play")
    env = antmaze.make_env(spec)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (29,) and obs.dtype == np.float32
    start = env.unwrapped.maze.cell_rowcol_to_xy(np.array([1, 1]))
    assert (np.abs(obs[:2] - start) <= 1.0 + 1e-6).all()  # the fixed start cell (±0.25 cell of noise per axis)
    assert np.allclose(antmaze.goal_xy(spec), env.unwrapped.maze.cell_rowcol_to_xy(np.array([6, 6])))
    # teleport the torso next to the goal: reward 1 and the episode ends (success)
    u = env.unwrapped
    qpos, qvel = u.data.qpos.copy(), u.data.qvel.copy()
    qpos[:2] = antmaze.goal_xy(spec) + [0.3, 0.0]
    u.ant_env.set_state(qpos, qvel)
    _, r, term, _, info = env.step(np.zeros(8, np.float32))
    assert r == 1.0 and term and info["success"]
    assert spec.eval.horizon == 1000 and make_spec(antmaze, task="umaze").eval.horizon == 700
    assert spec.train.gamma == 0.995 and spec.model.context_len == 5 and spec.train.lambda_bc == 0.3
    assert make_spec(antmaze, task="large-diverse").value.sigma == 0.9


def test_goal_segments_end_at_each_arrival():
    """Cut at every arrival at the goal (r = 1, terminal); steps that start inside the goal are dropped."""
    x = np.array([5.0, 4.0, 0.2, 0.1, 3.0, 2.0, 0.3, 4.0, 6.0])  # distance to the goal along x
    obs = np.zeros((9, 29), np.float32)
    obs[:, 0] = x
    t = Trajectory(obs, np.arange(8, dtype=np.float32)[:, None], np.full(8, 7.0, np.float32), False)
    segs = goal_segments(t, np.zeros(2), 0.5)
    assert [list(s.observations[:, 0]) for s in segs] == [[5, 4, 0.2], [3, 2, 0.3], [4, 6]]
    assert [list(s.actions[:, 0]) for s in segs] == [[0, 1], [4, 5], [7]]
    assert [list(s.rewards) for s in segs] == [[0, 1], [0, 1], [0]]
    assert [s.terminated for s in segs] == [True, True, False]


def test_collection_round_trip_with_relabelled_rewards(antmaze, tmp_path, monkeypatch):
    import minari

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    spec = make_spec(antmaze, task="umaze-diverse", sets=['data.dataset_id="qdffdt/antmaze/test-v0"',
                                                          "options.episode_steps=400"])
    antmaze.collect(spec, steps=1000, seed=3)
    ref, stats = antmaze.generate(spec, steps=1000, seed=3)
    goal = antmaze.goal_xy(spec)
    # stored as D4RL stores it: whole episodes (timeouts), rewards for the fixed goal
    stored = minari.load_dataset("qdffdt/antmaze/test-v0")
    lengths = [len(e) for e in stored]
    assert lengths == [len(t) for t in ref] and sum(lengths) == 1000 and max(lengths) == 400
    assert stats["episodes"] == len(lengths) and stats["flipped_episodes"] == sum(n < 400 for n in lengths[:-1])
    for e, b in zip(stored, ref, strict=True):
        assert np.array_equal(e.observations["achieved_goal"], b.observations["achieved_goal"])
        assert np.array_equal(e.rewards, fixed_goal_reward(b.observations["achieved_goal"][1:], goal, 0.5))
        assert not e.terminations.any() and e.truncations[-1]
    # loaded as goal segments of the same transitions
    ds = load_dataset(spec, antmaze)
    assert ds.info.stand_in and ds.info.metadata["provenance"]["data_mode"] == "diverse"
    want = [s for b in ref for s in goal_segments(Trajectory(flat_state(b.observations), b.actions, b.rewards, False),
                                                   goal, 0.5)]
    assert len(ds.trajectories) == len(want)
    for a, b in zip(ds.trajectories, want, strict=True):
        assert a.observations.shape[1] == 29 and np.array_equal(a.observations, b.observations)
        assert np.array_equal(a.rewards, fixed_goal_reward(a.observations[1:, :2], goal, 0.5))
        assert a.terminated == bool(a.rewards[-1]) and not a.rewards[:-1].any()
    # the ant walks: over 1000 steps the torso covers metres; an episode ends where (and only where) it flips
    xy = np.concatenate([t.observations["achieved_goal"] for t in ref])
    assert np.linalg.norm(np.diff(xy, axis=0), axis=1).sum() > 10
    for t in ref:
        flipped = [is_flipped(q) for q in t.observations["observation"]]
        assert not any(flipped[:-1]) and flipped[-1] == (len(t) < 400 and t is not ref[-1])


def test_collection_refuses_an_ungated_maze(antmaze, tmp_path, monkeypatch):
    """No gate measured for the maze, or one below ``options.gate``: collection refuses, saying what to do."""
    import shutil

    from qdffdt_bench.util.errors import DatasetError

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    shutil.copyfile(COMMITTED / "actor.pt", tmp_path / "actor.pt")
    spec = make_spec(antmaze, task="umaze", sets=[f'options.policy_file="{tmp_path / "actor.pt"}"'])
    (tmp_path / "manifest.json").write_text(json.dumps({"gate": {}}))
    with pytest.raises(DatasetError, match="no gate measured for AntMaze_UMaze-v4; run `qdffdt-bench antmaze behavior"):
        antmaze.collect(spec, steps=100, seed=0)
    (tmp_path / "manifest.json").write_text(json.dumps({"gate": {"AntMaze_UMaze-v4": {"rate": 0.5}}}))
    with pytest.raises(DatasetError, match="in 50% of episodes, below the required 80%; train the ant further"):
        antmaze.collect(spec, steps=100, seed=0)


def test_a_minari_dataset_in_d4rls_layout_loads_by_id(antmaze, tmp_path, monkeypatch):
    """A tiny ``D4RL/antmaze/umaze-v1`` written with Minari's own API from AntMaze_UMaze-v4 rollouts (the
    layout of Minari's D4RL datasets: dict observations, the env's own goal rewards, no qdffdt provenance)
    loads by id, flattened to 29-d and relabelled for the fixed goal."""
    import minari
    from minari.data_collector import EpisodeBuffer

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    env = make_maze_env("AntMaze_UMaze-v4", continuing_task=True, max_episode_steps=150)
    buffers = []
    for ep in range(2):
        obs, _ = env.reset(seed=ep, options={"reset_cell": np.array([1, 3])})  # far from the goal cell (3, 1)
        env.action_space.seed(ep)
        steps = [obs]
        acts, rews = [], []
        for _ in range(150):
            a = env.action_space.sample()
            obs, r, *_ = env.step(a)
            steps.append(obs)
            acts.append(a)
            rews.append(r)
        buffers.append(EpisodeBuffer(
            id=ep, observations={k: np.stack([o[k] for o in steps]) for k in obs}, actions=np.stack(acts),
            rewards=rews, terminations=[False] * 150, truncations=[False] * 149 + [True]))
    minari.create_dataset_from_buffers("D4RL/antmaze/umaze-v1", buffers, env=env, algorithm_name="random",
                                       author="test", author_email="t@e.st", code_permalink="https://example.org")
    spec = make_spec(antmaze, task="umaze", sets=['data.dataset_id="D4RL/antmaze/umaze-v1"', "data.collect=false"])
    ds = load_dataset(spec, antmaze)
    assert ds.info.source == "minari" and not ds.info.stand_in
    assert [len(t) for t in ds.trajectories] == [150, 150]  # random actions never reach the goal: uncut
    raw = minari.load_dataset("D4RL/antmaze/umaze-v1")[0]
    assert np.allclose(ds.trajectories[0].observations[:, :2], raw.observations["achieved_goal"])
    assert np.allclose(ds.trajectories[0].observations[:, 2:], raw.observations["observation"])
    goal = antmaze.goal_xy(spec)
    for t in ds.trajectories:
        assert np.array_equal(t.rewards, fixed_goal_reward(t.observations[1:, :2], goal, 0.5))


def test_train_and_eval_through_the_cli_from_an_empty_store(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "store"))
    sets = ["data.collect_steps=3000", "train.steps=100", "train.eval_every=100", "value.v_steps=50",
            "value.alpha_steps=50", "eval.episodes=2", "eval.n_envs=2", "eval.horizon=150",
            "options.behavior_episodes=2"]
    res = CliRunner().invoke(app, ["run", "--suite", "antmaze", "--task", "umaze", "--variant", "qdffdt",
                                   "--preset", "smoke", "--out", str(tmp_path / "runs"),
                                   *[x for s in sets for x in ("--set", s)]])
    assert res.exit_code == 0, res.output
    assert "normalized score" in res.output and "antmaze/umaze" in res.output
    summary = json.loads(next((tmp_path / "runs").rglob("summary.json")).read_text())
    assert summary["stand_in"] and summary["dataset_id"] == "qdffdt/antmaze/umaze-smoke-v0"
    assert set(summary["behavior"]) == {"behavior", "planner_to_goal"}
    assert 0.0 <= summary["final_score"] <= 100.0


def test_a_play_cell_inside_a_wall_is_caught(tmp_path):
    res = CliRunner().invoke(app, ["run", "--suite", "antmaze", "--task", "medium-play", "--out", str(tmp_path),
                                   "--set", "options.play_cells=[[1, 1], [0, 3]]"])
    assert res.exit_code == 2 and "options.play_cells: [0, 3] is a wall of AntMaze_Medium-v4" in res.output


@pytest.mark.slow
def test_the_mission_command_runs_all_six_at_the_smoke_preset(tmp_path, monkeypatch):
    """`qdffdt-bench run --suite antmaze --variant qdffdt --preset smoke`: collects, trains and evaluates all six."""
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "store"))
    res = CliRunner().invoke(app, ["run", "--suite", "antmaze", "--variant", "qdffdt", "--preset", "smoke",
                                   "--out", str(tmp_path / "runs")])
    assert res.exit_code == 0, res.output
    summaries = [json.loads(p.read_text()) for p in (tmp_path / "runs").rglob("summary.json")]
    assert sorted(s["task"] for s in summaries) == sorted(["umaze", "umaze-diverse", "medium-play",
                                                          "medium-diverse", "large-play", "large-diverse"])


def test_a_d4rl_file_of_the_wrong_width_is_named_in_the_error(antmaze, tmp_path):
    """AntMaze reads 29-d states; a 28-d HDF5 is refused in one line that names the file and the width."""
    from qdffdt_bench.util.errors import DatasetError

    path = write_d4rl_hdf5(tmp_path / "antmaze-umaze-v2.hdf5", 28, 8)
    spec = make_spec(antmaze, sets=[f'data.hdf5_path="{path}"'])
    with pytest.raises(DatasetError, match=r"antmaze-umaze-v2\.hdf5: observations: antmaze observations must be "
                                           r"29-d .* got 28"):
        load_dataset(spec, antmaze)


def _minari_umaze(tmp_path, monkeypatch, maze_map, steps=40):
    """A tiny ``D4RL/antmaze/umaze-v1`` in the layout of Minari's own: collected on AntMaze_UMaze-v4 with
    ``maze_map`` (Minari's: goal cell (1, 1), reset cell (3, 1)), its eval env spec on D4RL's eval map."""
    import copy

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    env = make_maze_env("AntMaze_UMaze-v4", maze_map=maze_map, continuing_task=True, reset_target=False,
                   max_episode_steps=1000)
    eval_spec = copy.deepcopy(env.spec)  # as Minari's generation script makes it: D4RL's eval map
    eval_spec.kwargs["maze_map"] = [[1, 1, 1, 1, 1], [1, 0, 0, "r", 1], [1, 0, 1, 1, 1], [1, 0, 0, "g", 1],
                                    [1, 1, 1, 1, 1]]
    write_minari_layout("D4RL/antmaze/umaze-v1", env, steps=steps, scale=1.0, eval_env=eval_spec)


def test_minaris_umaze_data_with_its_own_start_and_goal_are_refused_for_d4rls_task(antmaze, tmp_path, monkeypatch):
    """Minari's umaze-v1 data run from cell (3, 1) to (1, 1) on its own map; our umaze task evaluates D4RL's
    (1, 1) → (3, 1). Refused before anything is relabelled, in one line naming both and the two ways out; the
    ``--set`` it names makes the task the data's own, which then loads; ``data.check_task = false`` trains on it
    anyway and records the mismatch."""
    from qdffdt_bench.data.sources import dataset_record
    from qdffdt_bench.util.errors import DatasetError

    _minari_umaze(tmp_path, monkeypatch, [[1, 1, 1, 1, 1], [1, "g", 0, 0, 1], [1, 1, 1, 0, 1], [1, "r", 0, 0, 1],
                                          [1, 1, 1, 1, 1]])
    sets = ['data.dataset_id="D4RL/antmaze/umaze-v1"', "data.collect=false"]
    with pytest.raises(DatasetError) as exc:
        load_dataset(make_spec(antmaze, task="umaze", sets=sets), antmaze)
    msg = str(exc.value)
    assert "\n" not in msg and "umaze-v1" in msg
    assert "declares env_spec.kwargs.maze_map (start cells) = [[3, 1]], but task antmaze/umaze evaluates [[1, 1]]" \
        in msg
    assert "(and 1 more: env_spec.kwargs.maze_map (goal cells))" in msg
    assert "`--set options.start_cell=[3,1]`" in msg and "`--set data.check_task=false`" in msg
    own = make_spec(antmaze, task="umaze", sets=[*sets, "options.start_cell=[3,1]", "options.goal_cell=[1,1]"])
    assert load_dataset(own, antmaze).info.metadata["task_check"]["passed"]
    anyway = make_spec(antmaze, task="umaze", sets=[*sets, "data.check_task=false"])
    ds = load_dataset(anyway, antmaze)
    rec = dataset_record(anyway, ds.info)["task_check"]
    assert rec["checked"] is False and rec["passed"] is False and len(rec["mismatches"]) == 2
    assert rec["fields"]["env_spec.kwargs.maze_map (walls)"]["dataset"] == antmaze.base_map("AntMaze_UMaze-v4")


def test_data_on_another_maze_are_refused(antmaze, tmp_path, monkeypatch):
    """Data of the medium maze given to the umaze task: refused at the agent-independent check, the walls."""
    from qdffdt_bench.util.errors import DatasetError

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    write_minari_layout("D4RL/antmaze/medium-play-v1",
                        make_maze_env("AntMaze_Medium-v4", continuing_task=True, max_episode_steps=1000))
    sets = ['data.dataset_id="D4RL/antmaze/medium-play-v1"', "data.collect=false"]
    spec = make_spec(antmaze, task="umaze", sets=sets)
    with pytest.raises(DatasetError, match=r"declares env_spec.kwargs.maze_map \(walls\) = \[\[1, 1, 1, 1, 1, 1, 1,"):
        load_dataset(spec, antmaze)


def test_d4rls_antmaze_hdf5_is_read_in_d4rls_world(antmaze, tmp_path):
    """D4RL's AntMaze files: positions in D4RL's frame (start at the origin, y growing with the map's row),
    ``terminals`` set on every step inside the goal without ending the episode, ``timeouts`` ending it.
    Read as D4RL's users read them: episodes end at timeouts (2 here, not one per goal step), and the task is
    built in D4RL's world — gymnasium-robotics' maze with its rows reversed, where D4RL's frame is gymnasium's
    shifted — so D4RL's start is where the eval env resets, D4RL's goal (0, 8) is the goal, and a D4RL wall
    is a wall."""
    import h5py

    n = 60
    obs = np.zeros((n, 29), np.float32)
    obs[:, 1] = np.r_[np.linspace(0.0, 8.0, 30), np.linspace(8.0, 0.0, 30)]  # start → goal, then back
    obs[:, 2] = 0.55
    terminals = np.linalg.norm(obs[:, :2] - [0.0, 8.0], axis=1) <= 0.5
    path = tmp_path / "antmaze-umaze-v2.hdf5"
    with h5py.File(path, "w") as f:
        f["observations"], f["actions"] = obs, np.zeros((n, 8), np.float32)
        f["rewards"], f["terminals"] = terminals.astype(np.float32), terminals
        f["timeouts"] = np.isin(np.arange(n), [29, 59])
    assert terminals.sum() >= 2
    spec = make_spec(antmaze, task="umaze", sets=[f'data.hdf5_path="{path}"'])
    assert antmaze.d4rl_world(spec)
    from qdffdt_bench.data.hdf5_io import read_d4rl_hdf5

    assert [len(t) for t in read_d4rl_hdf5(path, antmaze.obs_transform(spec), False).trajectories] == [30, 30]
    ds = load_dataset(spec, antmaze)
    assert ds.info.metadata["task_check"]["checked"] is False  # an HDF5 file declares no env
    first = ds.trajectories[0]  # the first episode's goal segment: from D4RL's start into D4RL's goal
    assert first.terminated and first.rewards[-1] == 1 and first.rewards[:-1].sum() == 0
    goal = antmaze.goal_xy(spec)
    assert np.allclose(first.observations[-1, :2], goal, atol=0.5)
    env = antmaze.make_env(spec)
    state, _ = env.reset(seed=0)
    assert np.linalg.norm(state[:2] - first.observations[0, :2]) < 1.5  # resets at D4RL's start (± its noise)
    maze = env.unwrapped.maze
    m = maze.maze_map
    # D4RL's medium-free umaze wall between start and goal: D4RL cell (2, 1) at D4RL xy (0, 4)
    wall_xy = first.observations[0, :2] + np.array([0.0, 4.0])
    r, c = (int(v) for v in maze.cell_xy_to_rowcol(wall_xy))
    assert m[r][c] == 1
    env.close()


def test_d4rls_medium_maze_walls_land_on_walls(antmaze, tmp_path):
    """Every D4RL wall cell of the medium maze, placed as D4RL placed it (cell (i, j) at ((j − 1)·4, (i − 1)·4)),
    falls on a wall of the task's eval env in D4RL's world, and every free cell on a free one."""
    path = write_d4rl_hdf5(tmp_path / "antmaze-medium-play-v2.hdf5", 29, 8)
    spec = make_spec(antmaze, task="medium-play", sets=[f'data.hdf5_path="{path}"'])
    big_maze = antmaze.base_map("AntMaze_Medium-v4")  # D4RL's BIG_MAZE, the same rows
    shift = antmaze.obs_transform(spec)(np.zeros((1, 29), np.float32))[0, :2]
    env = antmaze.make_env(spec)
    maze = env.unwrapped.maze
    for i, row in enumerate(big_maze):
        for j, v in enumerate(row):
            r, c = (int(x) for x in maze.cell_xy_to_rowcol(shift + 4.0 * np.array([j - 1, i - 1])))
            assert maze.maze_map[r][c] == v or (v == 0 and maze.maze_map[r][c] in ("r", "g"))
    env.close()


def test_gymnasiums_v4_notice_is_silenced_knowingly():
    """gymnasium says "AntMaze_UMaze-v4 is out of date" on every make; we stay on v4 on purpose (Minari's
    D4RL/antmaze-v1 data were made with it), so the plugin silences that notice, for its envs only."""
    import subprocess
    import sys

    def stderr(code: str) -> str:
        res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
        assert res.returncode == 0, res.stderr
        return res.stderr

    bare = stderr("import gymnasium as gym, gymnasium_robotics\ngym.register_envs(gymnasium_robotics)\n"
                  "e = gym.make('AntMaze_UMaze-v4'); e.close()\n"
                  "import os; os.remove(e.unwrapped.tmp_xml_file_path)")  # the file gymnasium-robotics leaves
    assert "AntMaze_UMaze-v4 is out of date" in bare  # the notice exists, so the check below can fail
    ours = stderr("from qdffdt_bench.contract.registry import default_registry\n"
                  "from qdffdt_antmaze.ant import WaypointAntEnv\n"
                  "s = default_registry().suite('antmaze')\n"
                  "s.raw_eval_env(s.spec('umaze', preset='smoke')).close()\n"
                  "WaypointAntEnv().close()\n"
                  "import gymnasium.logger\n"
                  "gymnasium.logger.deprecation('The environment Hopper-v4 is out of date.')\n")
    assert "out of date" in ours and "Hopper-v4" in ours  # other envs' notices stay
    assert "AntMaze_UMaze-v4 is out of date" not in ours and "Ant-v4 is out of date" not in ours


def test_minaris_umaze_eval_map_of_other_walls_cannot_become_the_task(antmaze, tmp_path, monkeypatch):
    """``eval.protocol = dataset`` on Minari's umaze-v1 layout: its eval env spec puts the U on other walls
    (D4RL's eval map, the maze mirrored left to right), which the umaze task cannot become: one line says so."""
    from qdffdt_bench.run.api import resolve
    from qdffdt_bench.util.errors import DatasetError

    _minari_umaze(tmp_path, monkeypatch, [[1, 1, 1, 1, 1], [1, "g", 0, 0, 1], [1, 1, 1, 0, 1], [1, "r", 0, 0, 1],
                                          [1, 1, 1, 1, 1]], steps=5)
    sets = ['data.dataset_id="D4RL/antmaze/umaze-v1"', "data.collect=false", 'eval.protocol="dataset"']
    with pytest.raises(DatasetError, match=r"eval.protocol = dataset: 'D4RL/antmaze/umaze-v1' declares its "
                                           r"evaluation on a map with other walls .* than AntMaze_UMaze-v4's"):
        resolve(antmaze, "umaze", "qdffdt", "smoke", sets)


def test_a_reward_shift_moves_the_agents_units_not_the_score(antmaze, tmp_path):
    """``options.reward_shift = -1`` (IQL's AntMaze convention): the rewards the agent trains on are r − 1,
    its data score still counts the env's 0/1 rewards (the goal reached)."""
    import h5py

    n = 30
    obs = np.zeros((n, 29), np.float32)
    obs[:, 1] = np.linspace(0.0, 8.0, n)
    obs[:, 2] = 0.55
    path = tmp_path / "antmaze-umaze-v2.hdf5"
    with h5py.File(path, "w") as f:
        f["observations"], f["actions"] = obs, np.zeros((n, 8), np.float32)
        f["rewards"] = f["terminals"] = np.zeros(n, np.float32)
        f["timeouts"] = np.arange(n) == n - 1
    sets = [f'data.hdf5_path="{path}"']
    plain = load_dataset(make_spec(antmaze, task="umaze", sets=sets), antmaze)
    shifted = load_dataset(make_spec(antmaze, task="umaze", sets=[*sets, "options.reward_shift=-1.0"]), antmaze)
    assert np.array_equal(shifted.trajectories[0].rewards, plain.trajectories[0].rewards - 1)
    assert plain.trajectories[0].rewards[-1] == 1 and np.array_equal(shifted.score_returns(), plain.score_returns())


def test_antmaze_passes_the_conformance_checker(antmaze, registry):
    """qdffdt_bench.testing.check_suite on umaze, collected by the committed ant (checked to be there first):
    2000 steps, 4 training steps, one 50-step episode, one behaviour episode."""
    from qdffdt_bench.testing import check_suite

    assert antmaze.asset(antmaze.options(make_spec(antmaze, task="umaze")).policy_file).is_file()
    check_suite(antmaze, "umaze", registry=registry, collect_steps=2000, overrides={"options.behavior_episodes": 1})


@pytest.mark.slow
def test_behaviour_training_resumes_without_unpickling_and_writes_nothing_to_tmp(tmp_path, monkeypatch):
    """The ant's PPO training (2 envs, one 512-step checkpoint), resumed to 1024 steps from a checkpoint whose
    SB3 archive and a planted vecnormalize.pkl carry pickles that would write a marker file if unpickled (as
    SB3's own ``PPO.load`` / ``VecNormalize.load`` would): the resume continues the run from its arrays and
    weights-only tensors, the marker never appears, and SB3's logger makes no directory in the temp dir."""
    import base64
    import pickle
    import tempfile
    import zipfile

    pytest.importorskip("stable_baselines3")
    from qdffdt_antmaze.behavior import train

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    out, marker = tmp_path / "ppo", tmp_path / "pwned"
    train("ppo", 512, out, every=512, n_envs=2)
    assert sorted(p.name for p in out.iterdir()) == ["actor_512.pt", "last.zip", "manifest.json",
                                                     "vecnormalize.npz"]

    class Evil:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    (out / "vecnormalize.pkl").write_bytes(pickle.dumps(Evil()))
    with zipfile.ZipFile(out / "last.zip") as z:
        entries = {n: z.read(n) for n in z.namelist()}
    data = json.loads(entries["data"])
    data["observation_space"][":serialized:"] = base64.b64encode(pickle.dumps(Evil())).decode()
    entries["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(out / "last.zip", "w") as z:
        for n, b in entries.items():
            z.writestr(n, b)
    train("ppo", 1024, out, every=512, n_envs=2)
    assert not marker.exists()
    manifest = json.loads((out / "manifest.json").read_text())
    assert [c["steps"] for c in manifest["checkpoints"]] == [512, 1024]  # continued, not restarted
    assert [s["from_steps"] for s in manifest["sessions"]] == [0, 512]
    assert list((tmp_path / "tmp").glob("SB3-*")) == []  # no SB3-<date> log directory
    (out / "vecnormalize.npz").unlink()  # as a checkpoint of the versions that saved only vecnormalize.pkl
    from qdffdt_bench.util.errors import BenchError

    with pytest.raises(BenchError, match="last.zip has no vecnormalize.npz beside it .* never unpickled"):
        train("ppo", 1536, out, every=512, n_envs=2)
    assert not marker.exists()
