"""A dataset handed to the harness is data (issue 44, items 1 and 3): nothing its Minari metadata names is
imported or called, and no HDF5 node that reads outside its file (an external link, external raw storage, a
virtual dataset) is read. Each test plants the attack, shows it works on the library alone where it can, and
checks the harness refuses it in one line with nothing run and nothing read from outside."""

import json

import h5py
import numpy as np
import pytest
from test_reliability import TOY, one_error_line, run_with_hdf5, toy_hdf5
from typer.testing import CliRunner

from conftest import make_spec
from qdffdt_bench.cli import app_with_plugins
from qdffdt_bench.util.errors import DatasetError

app = app_with_plugins()
DID = "qdffdt/toy/handed-v0"


def write_minari(toy, store, monkeypatch, dataset_id=DID):
    """A small real Minari dataset of the toy's env (5 episodes of 4 steps, each ending in a termination)."""
    import gymnasium as gym
    import minari
    from minari.data_collector import EpisodeBuffer

    from qdffdt_toy.suite import ENV_ID

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(store))
    toy.make_env(make_spec(toy, preset="paper"))  # registers the env id
    env = gym.make(ENV_ID)  # with its spec, which Minari writes into the metadata
    rng = np.random.default_rng(0)
    buffers = [EpisodeBuffer(id=i, observations=rng.normal(size=(5, *env.observation_space.shape)).astype(np.float32),
                             actions=rng.integers(0, 2, 4), rewards=[0.0, 0.0, 0.0, 1.0],
                             terminations=[False, False, False, True], truncations=[False] * 4) for i in range(5)]
    minari.create_dataset_from_buffers(dataset_id=dataset_id, buffer=buffers, env=env, algorithm_name="test",
                                       data_format="hdf5")
    return store / dataset_id / "data"


def plant_entry_point(data, marker):
    """Drop the observation space from metadata.json and make its env_spec's entry point a call that creates
    ``marker``: what Minari's reader then runs to find the space (gymnasium.make of the spec)."""
    path = data / "metadata.json"
    meta = json.loads(path.read_text())
    del meta["observation_space"]
    spec = json.loads(meta["env_spec"])
    spec.update(entry_point="subprocess:run", kwargs={"args": ["touch", str(marker)]})
    meta["env_spec"] = json.dumps(spec)
    path.write_text(json.dumps(meta))


# ------------------------------------------------------------------------------ 1. metadata never runs code
def test_the_planted_entry_point_runs_under_minari_alone(toy, tmp_path, monkeypatch):
    """The attack is real: Minari's own loader calls the entry point the file names (so the tests below have
    teeth; whatever it returns is not an env, so Minari fails after the call)."""
    import minari

    marker = tmp_path / "ran"
    plant_entry_point(write_minari(toy, tmp_path / "store", monkeypatch), marker)
    with pytest.raises(Exception):  # noqa: B017 - subprocess.run's result is no env; the call has happened
        minari.load_dataset(DID)
    assert marker.exists()


def test_a_minari_dataset_without_its_spaces_is_refused_before_minari_reads_it(toy, tmp_path, monkeypatch):
    from qdffdt_bench.data.minari_io import read_metadata_claims, read_minari

    marker = tmp_path / "ran"
    data = write_minari(toy, tmp_path / "store", monkeypatch)
    assert len(read_minari(DID).trajectories) == 5  # the dataset as written reads
    plant_entry_point(data, marker)
    for read in (read_minari, read_metadata_claims):
        with pytest.raises(DatasetError, match="metadata.json: field observation_space: missing"):
            read(DID)
    res = CliRunner().invoke(app, [*TOY, "--out", str(tmp_path / "runs"), "--set", f'data.dataset_id="{DID}"'])
    one_error_line(res, "metadata.json: field observation_space: missing")
    assert not marker.exists()


@pytest.mark.parametrize("field,value,says", [
    ("action_space", '{"type": "NotASpace"}', "field action_space: not a space Minari can read"),
    ("total_steps", 10**12, "field total_steps: Input should be less than or equal to"),
    ("data_format", "pickle", "field data_format: Input should be 'hdf5' or 'arrow'"),
])
def test_malformed_minari_metadata_is_one_line(toy, tmp_path, monkeypatch, field, value, says):
    from qdffdt_bench.data.minari_io import read_minari

    path = write_minari(toy, tmp_path / "store", monkeypatch) / "metadata.json"
    meta = json.loads(path.read_text())
    meta[field] = value
    path.write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match=says) as exc:
        read_minari(DID)
    assert "\n" not in str(exc.value) and str(path) in str(exc.value)


def test_a_metadata_file_that_is_a_link_or_a_fifo_is_refused_without_hanging(toy, tmp_path, monkeypatch):
    import os

    from qdffdt_bench.data.minari_io import read_minari

    path = write_minari(toy, tmp_path / "store", monkeypatch) / "metadata.json"
    decoy = tmp_path / "elsewhere.json"
    decoy.write_text(path.read_text())
    path.unlink()
    path.symlink_to(decoy)
    with pytest.raises(DatasetError, match="metadata.json: cannot be read \\(a symbolic link\\)"):
        read_minari(DID)
    path.unlink()
    os.mkfifo(path)  # a reader that opened it blocking would wait forever for a writer
    with pytest.raises(DatasetError, match="metadata.json: not a regular file"):
        read_minari(DID)


# ------------------------------------------------------------------------------ 3. nothing read from outside
def external_link(f, name, decoy):
    del f[name]
    f[name] = h5py.ExternalLink(str(decoy), "/rewards")


def external_storage(f, name, decoy):
    data = np.asarray(f[name])
    raw = decoy.with_suffix(".raw")
    raw.write_bytes(np.full(data.shape, 7.0, np.float32).tobytes())  # the decoy's reward
    del f[name]
    f.create_dataset(name, shape=data.shape, dtype=np.float32, external=[(str(raw), 0, data.size * 4)])


def virtual(f, name, decoy):
    n = f[name].shape[0]
    del f[name]
    layout = h5py.VirtualLayout(shape=(n,), dtype=np.float32)
    layout[:] = h5py.VirtualSource(str(decoy), "rewards", shape=(n,))
    f.create_virtual_dataset(name, layout)


def make_decoy(path, n):
    with h5py.File(path, "w") as f:
        f["rewards"] = np.full(n, 7.0, np.float32)  # a reward the real data never has
    return path


@pytest.mark.parametrize("plant,says", [(external_link, "is an external link"),
                                        (external_storage, "is stored in external files"),
                                        (virtual, "is a virtual dataset")], ids=["link", "storage", "virtual"])
def test_a_d4rl_file_that_reads_outside_itself_is_refused(toy, tmp_path, plant, says):
    path = toy_hdf5(tmp_path / "toy.hdf5", toy)
    with h5py.File(path, "a") as f:
        n = f["rewards"].shape[0]
        plant(f, "rewards", make_decoy(tmp_path / "decoy.hdf5", n))
    with h5py.File(path, "r") as f:  # the library alone reads the decoy's data through it
        assert float(np.asarray(f["rewards"]).max()) == 7.0
    one_error_line(run_with_hdf5(tmp_path, path), str(path), says, "only data inside the file is read")


@pytest.mark.parametrize("plant,says", [(external_link, "is an external link"),
                                        (external_storage, "is stored in external files"),
                                        (virtual, "is a virtual dataset")], ids=["link", "storage", "virtual"])
def test_a_minari_file_that_reads_outside_itself_is_refused(toy, tmp_path, monkeypatch, plant, says):
    from qdffdt_bench.data.minari_io import read_minari

    data = write_minari(toy, tmp_path / "store", monkeypatch)
    with h5py.File(data / "main_data.hdf5", "a") as f:
        plant(f, "episode_3/rewards", make_decoy(tmp_path / "decoy.hdf5", 4))
    with pytest.raises(DatasetError, match=f"main_data.hdf5: .*{says}") as exc:
        read_minari(DID)
    assert "\n" not in str(exc.value)


# ------------------------------------------------------------------------------ 4. one version, read whole
def test_a_read_racing_collect_force_in_another_process_reads_one_version_whole(toy, tmp_path, monkeypatch):
    """A real ``collect --force`` in a second process, started while a read is between two of its chunks (the
    file is reopened every READ_CHUNK episodes): the new dataset is complete and waiting for its swap while
    the read goes on, the read returns the old version whole with the old files' SHA-256 as its fingerprint,
    and the swap happens once the read is done (before: the rename landed mid-read)."""
    import os
    import subprocess
    import sys
    import time

    from qdffdt_bench.data import minari_io
    from qdffdt_bench.data.sources import collect_dataset

    store = tmp_path / "store"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(store))
    spec = make_spec(toy, preset="smoke")
    did = spec.data.dataset_id
    collect_dataset(spec, toy, seed=0)
    old_sha = minari_io.sha256_of(minari_io.local_path(did))
    monkeypatch.setattr(minari_io, "READ_CHUNK", 100)
    real, state = minari_io._hdf5_episodes, {}

    def episodes(ds, indices):
        yield from real(ds, indices)
        if "proc" in state:
            return
        env = {**os.environ, "OMP_NUM_THREADS": "1"}
        state["proc"] = subprocess.Popen([sys.executable, "-m", "qdffdt_bench.cli", "collect", "--suite", "toy",
                                          "--task", "stitch", "--force", "--seed", "5"], env=env,
                                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        deadline = time.time() + 120
        while time.time() < deadline and state["proc"].poll() is None and \
                not list(store.glob(f".collect-*/{did}/data/metadata.json")):
            time.sleep(0.05)
        time.sleep(1.0)  # the new version is complete: its rename would land now, mid-read, without the lock
        state["waiting"] = state["proc"].poll() is None

    monkeypatch.setattr(minari_io, "_hdf5_episodes", episodes)
    ds = minari_io.read_minari(did)
    out, _ = state["proc"].communicate(timeout=120)
    assert state["proc"].returncode == 0, out
    assert state["waiting"], out  # the second process was held at its swap while the read went on
    assert len(ds.trajectories) == 1000 and ds.info.metadata["sha256"] == old_sha
    assert minari_io.sha256_of(minari_io.local_path(did)) != old_sha  # the new version is in place now


# ------------------------------------------------------------------------------ 5. declared sizes bounded
def test_a_d4rl_file_declaring_more_rows_than_memory_is_refused_before_reading(toy, tmp_path):
    """A few kB of header can declare 10¹² rows (chunked, nothing stored): refused by its declared bytes against
    the free memory, before numpy allocates anything."""
    path = tmp_path / "huge.hdf5"
    with h5py.File(path, "w") as f:
        for k, shape, dtype in (("observations", (10**12, 8), np.float32), ("actions", (10**12,), np.int64),
                                ("rewards", (10**12,), np.float32), ("terminals", (10**12,), bool),
                                ("timeouts", (10**12,), bool)):
            f.create_dataset(k, shape=shape, dtype=dtype, chunks=True)
    assert path.stat().st_size < 1 << 20
    one_error_line(run_with_hdf5(tmp_path, path), str(path), "GiB, more than the", "refused before reading")


def test_a_minari_dataset_declaring_more_steps_than_memory_is_refused_before_its_buffers(toy, tmp_path, monkeypatch):
    """metadata.json's totals size the reader's buffers (allocated once, at the first episode): 10⁹ steps and
    10⁹ episodes of the toy's rows (≈ 40 GiB) are refused against the free memory, naming the file."""
    from qdffdt_bench.data.minari_io import read_minari
    from qdffdt_bench.util.memory import available

    path = write_minari(toy, tmp_path / "store", monkeypatch) / "metadata.json"
    meta = json.loads(path.read_text())
    meta.update(total_steps=10**9, total_episodes=10**9)
    path.write_text(json.dumps(meta))
    free = available("cpu")
    if free is None or free > 28 * 2**30:  # ≈ 29.8 GiB declared: a refusal is due only where that exceeds the machine
        pytest.skip(f"this machine has {free} bytes free, more than the declared buffers")
    with pytest.raises(DatasetError, match="total_steps \\+ total_episodes = 2,000,000,000 rows") as exc:
        read_minari(DID)
    assert "\n" not in str(exc.value) and str(path.parent.parent) in str(exc.value)
    assert "refused before reading" in str(exc.value)


@pytest.mark.parametrize("override,says", [("eval.n_envs=10000000", "eval.n_envs: Input should be less than"),
                                           ("eval.n_candidates=1000000000", "eval.n_candidates: Input should be"),
                                           ("seeds=1000000000", "seeds: Input should be less than")])
def test_sizes_a_spec_carries_are_bounded(tmp_path, override, says):
    one_error_line(CliRunner().invoke(app, [*TOY, "--out", str(tmp_path), "--set", override]), says)


@pytest.mark.parametrize("flag,says", [(["--seeds", "1000000000"], "--seeds: expected a number of seeds from 1 to"),
                                       (["--seed", str(2**64)], "--seed: expected a seed from 0 to 2**32 - 1")])
def test_seed_flags_are_bounded_before_any_run_is_made(tmp_path, flag, says):
    """`--seeds 1e9` made a billion run records before the first started (minutes, then memory): one line."""
    one_error_line(CliRunner().invoke(app, [*TOY, "--out", str(tmp_path), *flag]), says)
    assert not (tmp_path / "toy").exists()


# ------------------------------------------------------------------------------ 6. a dataset is what made it
def test_a_stand_in_collected_with_other_options_is_refused_naming_them(tmp_path, monkeypatch):
    """`--set options.X=…` once reused the dataset collected at the old value while the run's label said the new
    one: the collector's record (steps, seed, options) is kept with the dataset, and a run asking for other values
    of the options the data depend on is refused before it trains, in one line naming the option and both values."""
    import os

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "store"))
    from qdffdt_bench.data import minari_io

    did = "qdffdt/toy/options-v0"
    base = [*TOY, "--out", str(tmp_path / "runs"), "--set", f"data.dataset_id={did}"]
    res = CliRunner().invoke(app, base)  # collects the dataset, then trains a few steps on it
    assert res.exit_code == 0, res.output
    record = json.loads((minari_io.local_path(did) / minari_io.COLLECTOR_RECORD).read_text())
    assert record["options"]["copies"] > 1 and record["dataset_options"] is None  # the toy's data use every option
    copies = record["options"]["copies"]
    prov = json.loads(next((tmp_path / "runs").rglob("provenance.json")).read_text())
    assert prov["dataset"]["collector"] == record  # the run names what its data were made with
    line = one_error_line(CliRunner().invoke(app, [*base, "--set", f"options.copies={copies - 1}"]),
                          f"options.copies: collected with {copies}, the spec asks {copies - 1}",
                          "--set data.dataset_id=", "--force", minari_io.COLLECTOR_RECORD)
    assert "\n" not in line
    assert not os.path.exists(tmp_path / "runs" / "toy" / "stitch" / "qdffdt_options.copies=" f"{copies - 1}" / "seed0"
                              / "summary.json")


def test_only_the_options_a_suite_declares_its_data_depend_on_are_compared(registry, tmp_path):
    """Maze2D's data depend on the maze, the goal, the controller's noise and the episode cap, not on how many
    episodes score the behaviour policy: changing the latter reuses the dataset; the noise does not."""
    from qdffdt_bench.data.sources import check_collector, collector_record
    from qdffdt_bench.data.trajectories import DatasetInfo

    maze = registry.suite("maze2d")
    made = make_spec(maze, "umaze")
    info = DatasetInfo(dataset_id=made.data.dataset_id, source="minari", stand_in=True,
                       metadata={"collector": collector_record(made, maze, made.data.collect_steps,
                                                               made.data.collect_seed)})
    assert check_collector(make_spec(maze, "umaze", sets=["options.behavior_episodes=3"]), maze, info) == []
    with pytest.raises(DatasetError, match="options.action_noise: collected with 0.5, the spec asks 0.3"):
        check_collector(make_spec(maze, "umaze", sets=["options.action_noise=0.3"]), maze, info)
    warned = check_collector(make_spec(maze, "umaze", sets=["data.collect_seed=7"]), maze, info)
    assert len(warned) == 1 and "data.collect_seed = 0, the spec says 7" in warned[0]


def test_every_suites_dataset_options_are_fields_of_its_options(registry):
    for name in registry.suites.names():
        suite = registry.suite(name, require=False)
        if suite.dataset_options is not None and suite.options_model is not None:
            assert set(suite.dataset_options) <= set(suite.options_model.model_fields), name


# ------------------------------------------------------------------------------ 7. one line, never a traceback
def test_deep_nesting_a_fifo_and_a_store_that_is_a_file_are_one_line_each(tmp_path, monkeypatch):
    """tomllib recurses per nesting level (10⁵ brackets: RecursionError), a FIFO would hang the reader, and
    Minari fails in makedirs on a store path that is a file: each is one line, exit 2."""
    import os

    deep = tmp_path / "deep.toml"
    deep.write_text("a = " + "[" * 100_000 + "]" * 100_000 + "\n")
    one_error_line(CliRunner().invoke(app, ["sweep", str(deep), "--out", str(tmp_path)]),
                   str(deep), "nested deeper than the 16 levels")
    shallow_but_deep = tmp_path / "seventeen.toml"
    shallow_but_deep.write_text("a = " + "[" * 17 + "]" * 17 + "\n")
    one_error_line(CliRunner().invoke(app, ["sweep", str(shallow_but_deep), "--out", str(tmp_path)]),
                   "nested deeper than the 16 levels")
    one_error_line(CliRunner().invoke(app, [*TOY, "--out", str(tmp_path), "--set",
                                            "train.steps=" + "[" * 5000 + "]" * 5000]),
                   "--set train.steps: its value is nested too deeply")
    os.mkfifo(tmp_path / "fifo.toml")
    one_error_line(CliRunner().invoke(app, ["sweep", str(tmp_path / "fifo.toml"), "--out", str(tmp_path)]),
                   "fifo.toml: not a regular file")
    (tmp_path / "store-file").write_text("")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "store-file"))
    one_error_line(CliRunner().invoke(app, [*TOY, "--out", str(tmp_path / "runs")]),
                   "MINARI_DATASETS_PATH=", "store-file: not a directory")
