"""Trajectories, RTG, windows and masks, normalisers, Minari and D4RL-HDF5 I/O."""

import numpy as np
import pytest

from qdffdt_bench.data import minari_io
from qdffdt_bench.data.hdf5_io import read_d4rl_hdf5
from qdffdt_bench.data.normalizers import StandardNormalizer
from qdffdt_bench.data.trajectories import Dataset, DatasetInfo, FlatData, Trajectory, WindowSampler, returns_to_go
from qdffdt_bench.util.errors import DatasetError


def test_returns_to_go():
    assert np.allclose(returns_to_go(np.array([1.0, 2.0, 3.0])), [6.0, 5.0, 3.0])


def small_dataset():
    t1 = Trajectory(np.arange(3 * 2, dtype=np.float32).reshape(3, 2), np.array([[0.1], [0.2]], np.float32),
                    np.array([1.0, 2.0], np.float32), terminated=True)
    t2 = Trajectory(np.ones((6, 2), np.float32), np.zeros((5, 1), np.float32), np.ones(5, np.float32), False)
    return Dataset([t1, t2], discrete=False, action_dim=1, info=DatasetInfo("x", "test", False))


def test_flat_layout_rtg_terminal_and_scales():
    f = FlatData(small_dataset(), StandardNormalizer(np.zeros(2, np.float32), np.ones(2, np.float32)),
                 rtg_scale=2.0, reward_scale=10.0)
    assert list(f.starts) == [0, 3] and list(f.lengths) == [2, 5]
    assert np.allclose(f.rtg[:3], [1.5, 1.0, 0.0])  # (3, 2, 0) / 2
    assert np.allclose(f.rew[:3], [10.0, 20.0, 0.0])
    assert list(f.term[:3]) == [0, 1, 0] and f.term[3:].sum() == 0  # t2 timed out: no terminal
    assert list(f.step_index) == [0, 1, 3, 4, 5, 6, 7]


def test_window_padding_and_masks():
    f = FlatData(small_dataset(), StandardNormalizer(np.zeros(2, np.float32), np.ones(2, np.float32)), 1.0, 1.0)
    s = WindowSampler(f, context_len=4)
    rng = np.random.default_rng(0)
    seen = set()
    for _ in range(50):
        b = s.sample(32, rng)
        for i in range(32):
            n_steps = int(b.step_mask[i].sum())
            assert b.step_mask[i, :n_steps].all() and not b.step_mask[i, n_steps:].any()  # a prefix
            n_obs = min(n_steps + 1, 5)  # the trajectory ends inside the window: its final observation follows
            assert (b.rew[i, n_steps:] == 0).all() and (b.rtg[i, n_obs:] == 0).all()
            assert (b.timestep[i, n_obs:] == 0).all() and (b.term[i, n_steps:] == 0).all()
            seen.add(n_steps)
    # t1 (2 steps) only ever gives windows of 1-2 valid steps; t2 gives full ones
    assert {1, 2, 5} <= seen
    # the final observation of t1 sits right after its last step
    b = s.sample(256, rng)
    rows = np.flatnonzero((b.step_mask.sum(1) == 2) & (b.timestep[:, 0] == 0) & (b.obs[:, 0, 0] == 0))
    assert len(rows) and np.allclose(b.obs[rows[0], 2], [4.0, 5.0])


def test_full_window_starts_hold_k_real_steps():
    """train.window_start = "full": t0 ∈ [0, n − K], so every window of t2 (5 steps, K = 4) has 4 real steps
    and starts at step 0 or 1; t1 (2 steps < K) starts at 0. "anywhere" also gives shorter windows."""
    f = FlatData(small_dataset(), StandardNormalizer(np.zeros(2, np.float32), np.ones(2, np.float32)), 1.0, 1.0)
    rng = np.random.default_rng(0)
    full = WindowSampler(f, context_len=4, window_start="full").sample(4096, rng)
    real = full.step_mask[:, :4].sum(1)
    assert set(real.tolist()) == {2.0, 4.0}  # t1 → its 2 steps from t = 0; t2 → always 4
    assert set(full.timestep[real == 4, 0].tolist()) == {0, 1} and set(full.timestep[real == 2, 0].tolist()) == {0}
    anywhere = WindowSampler(f, context_len=4).sample(4096, rng).step_mask[:, :4].sum(1)
    assert {1.0, 3.0} <= set(anywhere.tolist())
    with pytest.raises(ValueError, match="window_start"):
        WindowSampler(f, 4, window_start="tail")


def test_frame_stacking_at_sample_time():
    """Frames t-3..t of the same trajectory; before its start the first frame repeats (as
    gymnasium's FrameStackObservation pads at reset). Frame value = its flat index."""
    from qdffdt_bench.data.normalizers import ImageNormalizer

    frames = [np.full((3, 2, 2), 0, np.uint8), np.full((5, 2, 2), 0, np.uint8)]
    frames[0][:, :, :] = np.arange(3)[:, None, None]
    frames[1][:, :, :] = 10 + np.arange(5)[:, None, None]
    ds = Dataset([Trajectory(frames[0], np.zeros(2, np.int64), np.zeros(2, np.float32), True),
                  Trajectory(frames[1], np.zeros(4, np.int64), np.zeros(4, np.float32), False)],
                 discrete=True, action_dim=2, info=DatasetInfo("x", "test", False))
    f = FlatData(ds, ImageNormalizer(), 1.0, 1.0, frame_stack=4)
    assert f.obs_shape == (4, 2, 2) and f.obs.dtype == np.uint8
    stacked = f.observations(np.array([0, 2, 3, 5, 7]))[:, :, 0, 0]
    assert stacked.tolist() == [[0, 0, 0, 0], [0, 0, 1, 2], [10, 10, 10, 10], [10, 10, 11, 12], [11, 12, 13, 14]]
    b = WindowSampler(f, 2).sample(64, np.random.default_rng(0))
    assert b.obs.shape == (64, 3, 4, 2, 2)
    newest = b.obs[:, :, -1, 0, 0]
    assert (np.diff(b.obs[:, :, :, 0, 0], axis=2) >= 0).all()  # stacks run forward in time
    assert ((newest < 10) | (b.obs[:, :, 0, 0, 0] >= 10)).all()  # never across trajectories


def test_trajectory_sampling_proportional_to_length():
    f = FlatData(small_dataset(), StandardNormalizer().fit(np.zeros((1, 2))), 1.0, 1.0)
    b = WindowSampler(f, 1).sample(20000, np.random.default_rng(1))
    share = np.isin(b.timestep[:, 0], [2, 3, 4]).mean()  # steps 2-4 exist only in t2 (5 of 7 steps)
    assert share == pytest.approx(3 / 7, abs=0.02)


def test_flatdata_fits_normalizer_on_the_dataset():
    ds = small_dataset()
    n = StandardNormalizer()
    f = FlatData(ds, n, 1.0, 1.0, fit_normalizer=True)
    raw = np.concatenate([t.observations for t in ds.trajectories])
    assert np.allclose(n.mean, raw.mean(0)) and np.allclose(n.std, raw.std(0))
    assert np.allclose(f.obs, (raw - raw.mean(0)) / (raw.std(0) + 1e-6), atol=1e-5)


def test_standard_normalizer():
    x = np.array([[0.0, 10.0], [2.0, 10.0]])
    n = StandardNormalizer().fit(x)
    assert np.allclose(n.apply(x)[:, 0], [-1, 1], atol=1e-5) and np.allclose(n.apply(x)[:, 1], 0)
    # statistics over many chunks (3 rows of float64 temporaries each) equal the whole array's
    y = np.random.default_rng(0).normal(3.0, 2.0, size=(1001, 3)).astype(np.float32)
    m = StandardNormalizer().fit(y, chunk_bytes=72)
    assert np.allclose(m.mean, y.mean(0, dtype=np.float64), atol=1e-6) and np.allclose(m.std, y.std(0), atol=1e-5)


def test_minari_round_trip(fake, tmp_path, monkeypatch):
    """Collect → a real Minari dataset on disk → load → identical arrays, with our provenance."""
    from conftest import make_spec
    from fake import fork_trajectories

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    spec = make_spec(fake)
    fake.collect(spec, steps=1, seed=3)
    assert minari_io.exists_locally(spec.data.dataset_id)
    import minari

    raw = minari.load_dataset(spec.data.dataset_id)  # Minari itself can read it
    assert raw.total_episodes == 2 * spec.options["copies"]
    ds = minari_io.read_minari(spec.data.dataset_id)
    ref = fork_trajectories(fake.options(spec), np.random.default_rng(3))
    assert len(ds.trajectories) == len(ref)
    for a, b in zip(ds.trajectories, ref, strict=True):
        assert np.array_equal(a.observations, b.observations) and np.array_equal(a.actions, b.actions)
        assert np.array_equal(a.rewards, b.rewards) and a.terminated == b.terminated
    assert ds.info.stand_in and ds.info.metadata["provenance"]["seed"] == 3
    assert ds.discrete and ds.action_dim == 2


def test_flatdata_shares_a_packed_dataset_and_matches_the_concatenated_one(fake, tmp_path, monkeypatch):
    """read_minari's trajectories are views into buffers laid out as FlatData indexes: FlatData uses them as
    they are (consume=True: normalising the observations in place), with the arrays copying gives."""
    from conftest import make_spec

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    spec = make_spec(fake)
    fake.collect(spec, steps=1, seed=3)
    ds = minari_io.read_minari(spec.data.dataset_id)
    copies = Dataset([Trajectory(t.observations.copy(), t.actions.copy(), t.rewards.copy(), t.terminated)
                      for t in ds.trajectories], ds.discrete, ds.action_dim, ds.info)
    shared = FlatData(ds, StandardNormalizer(), 2.0, 1.0, fit_normalizer=True)
    copied = FlatData(copies, StandardNormalizer(), 2.0, 1.0, fit_normalizer=True)
    first = ds.trajectories[0]
    assert np.shares_memory(shared.act, first.actions) and np.shares_memory(shared.rew, first.rewards)
    assert not np.shares_memory(copied.act, copies.trajectories[0].actions)
    assert not np.shares_memory(shared.obs, first.observations)  # normalised into a copy: the dataset is kept
    names = ("obs", "act", "rew", "rtg", "term", "starts", "lengths", "step_index")
    for name in names:
        assert np.array_equal(getattr(shared, name), getattr(copied, name)), name
    scaled = FlatData(ds, StandardNormalizer(), 2.0, 10.0, fit_normalizer=True)
    assert not np.shares_memory(scaled.rew, first.rewards) and np.allclose(scaled.rew, 10 * copied.rew)
    # trajectories out of their buffer's order are copied, in the list's order
    rev = Dataset(ds.trajectories[::-1], ds.discrete, ds.action_dim, ds.info)
    rev_copies = Dataset(copies.trajectories[::-1], ds.discrete, ds.action_dim, ds.info)
    a, b = (FlatData(d, StandardNormalizer(), 2.0, 1.0, fit_normalizer=True) for d in (rev, rev_copies))
    assert not np.shares_memory(a.act, first.actions) and np.array_equal(a.act, b.act)
    assert np.array_equal(a.obs, b.obs)
    # consume: the dataset's own buffer is normalised in place and the list is emptied
    buffer = first.observations.base
    consumed = FlatData(ds, StandardNormalizer(), 2.0, 1.0, fit_normalizer=True, consume=True)
    assert consumed.obs is buffer and ds.trajectories == []
    for name in names:
        assert np.array_equal(getattr(consumed, name), getattr(copied, name)), name


def test_packed_reader_refuses_episodes_that_do_not_fit_the_dataset_totals():
    packer = minari_io._Packer(total_steps=3, total_episodes=1, discrete=False)
    obs, act = np.zeros((4, 2), np.float32), np.zeros((3, 1), np.float32)
    packer.add(obs, act, np.zeros(3), True, "store/x: episode 0")
    with pytest.raises(DatasetError, match=r"store/x: episode 1: 4 observations .* 8 rows|do not fit"):
        packer.add(obs, act, np.zeros(3), True, "store/x: episode 1")


def test_read_missing_minari_id_fails_clearly(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    with pytest.raises(DatasetError, match="not in the local store"):
        minari_io.read_minari("qdffdt/none/missing-v0")


def test_d4rl_hdf5_reader(tmp_path):
    import h5py

    n = 7
    obs = np.arange(n * 3, dtype=np.float32).reshape(n, 3)
    with h5py.File(tmp_path / "d.hdf5", "w") as f:
        f["observations"] = obs
        f["next_observations"] = obs + 100
        f["actions"] = np.ones((n, 2), np.float32)
        f["rewards"] = np.arange(n, dtype=np.float32)
        f["terminals"] = np.array([0, 0, 1, 0, 0, 0, 0], bool)
        f["timeouts"] = np.array([0, 0, 0, 0, 1, 0, 0], bool)
    ds = read_d4rl_hdf5(tmp_path / "d.hdf5")
    assert [len(t) for t in ds.trajectories] == [3, 2, 2]  # a trailing partial episode is kept
    t0 = ds.trajectories[0]
    assert t0.terminated and np.array_equal(t0.observations[-1], obs[2] + 100)
    assert not ds.trajectories[1].terminated and np.array_equal(ds.trajectories[1].rewards, [3.0, 4.0])


def test_d4rl_hdf5_missing_field(tmp_path):
    import h5py

    with h5py.File(tmp_path / "bad.hdf5", "w") as f:
        f["observations"] = np.zeros((2, 1))
    with pytest.raises(DatasetError, match=r"bad\.hdf5: missing D4RL field\(s\) actions"):
        read_d4rl_hdf5(tmp_path / "bad.hdf5")


def test_a_failed_collection_leaves_no_partial_dataset(fake, tmp_path, monkeypatch):
    """A collector that dies after writing part of its dataset does not block the next attempt."""
    from conftest import make_spec
    from qdffdt_bench.data.sources import load_dataset

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    spec = make_spec(fake)
    real = type(fake).collect

    def dies_after_writing(self, spec, steps, seed, progress=None):
        real(self, spec, steps, seed, progress)
        raise RuntimeError("killed mid-collection")

    monkeypatch.setattr(type(fake), "collect", dies_after_writing)
    with pytest.raises(RuntimeError, match="killed mid-collection"):
        load_dataset(spec, fake)
    assert not minari_io.local_path(spec.data.dataset_id).exists()
    monkeypatch.setattr(type(fake), "collect", real)
    assert load_dataset(spec, fake).info.source == "collected"


def test_reward_units_apply_to_training_data_but_not_to_the_data_score(fake):
    """Suite.reward_units (Atari's clipping) changes the rewards the agent trains on; the data's score is
    computed from the env's own returns, as an agent's episodes are."""
    from conftest import make_spec
    from qdffdt_bench.data.sources import load_dataset
    from qdffdt_bench.run.api import data_score

    class Doubled(type(fake)):
        def reward_units(self, spec, reward):
            return 2.0 * np.asarray(reward)

    suite = Doubled()
    spec = make_spec(suite, sets=['eval.score="normalized"'])
    ds = load_dataset(spec, suite)
    assert sorted(set(ds.returns())) == [0.0, 2.0] and sorted(set(ds.score_returns())) == [0.0, 1.0]
    assert data_score(spec, suite, ds) == (50.0, 100.0)  # half the episodes reach the goal (return 1 of 1)


def test_what_a_minari_dataset_declares_is_read_from_its_metadata():
    """``metadata_claims`` reads Minari's metadata as Minari stores it (env specs as JSON strings, the author as a set)
    into plain values; ``env_name`` drops namespace and version."""
    import json

    from qdffdt_bench.data.task_check import env_name, metadata_claims

    spec = {"id": "AntMaze_UMaze-v4", "entry_point": "x:Y", "max_episode_steps": 700,
            "kwargs": {"maze_map": [[1, "g", 0], [1, "r", 1]], "continuing_task": True}}
    d = metadata_claims({"env_spec": json.dumps(spec), "eval_env_spec": None, "ref_min_score": np.float64(0.0),
                  "ref_max_score": 1.0, "author": {"b", "a"}, "total_steps": 10, "unrelated": "x"})
    assert d["env_spec"] == {"id": "AntMaze_UMaze-v4", "max_episode_steps": 700, "kwargs": spec["kwargs"]}
    assert d["eval_env_spec"] is None and d["author"] == ["a", "b"] and d["total_steps"] == 10
    assert d["ref_min_score"] == 0.0 and type(d["ref_min_score"]) is float and "unrelated" not in d
    json.dumps(d)  # plain: it goes to provenance.json as it is
    assert [env_name(x) for x in ("ALE/Breakout-v5", "Hopper-v5", "AntMaze_Medium_Diverse_GR-v4", "x", None)] == \
        ["Breakout", "Hopper", "AntMaze_Medium_Diverse_GR", "x", None]
