"""MuJoCo suite: collection from the committed actors, Minari round trip, missing policies, CLI runs."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import make_spec, write_minari_layout
from qdffdt_bench.cli import app
from qdffdt_bench.data.sources import load_dataset
from qdffdt_bench.util.errors import DatasetError

pytestmark = pytest.mark.mujoco


@pytest.fixture(scope="module")
def mujoco(registry):
    return registry.suite("mujoco")


def test_collect_round_trip_from_committed_actor(mujoco, tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    spec = make_spec(mujoco, task="hopper-medium", sets=["data.collect_steps=1500"])
    mujoco.collect(spec, steps=1500, seed=3)
    ref, info = mujoco.rollouts(spec, "medium", 1500, seed=3)
    ds = load_dataset(spec, mujoco)
    assert sum(len(t) for t in ds.trajectories) == 1500 and len(ds.trajectories) == len(ref)
    for a, b in zip(ds.trajectories, ref, strict=True):
        assert np.array_equal(a.observations, b.observations) and np.array_equal(a.actions, b.actions)
        assert np.array_equal(a.rewards, b.rewards) and a.terminated == b.terminated
    prov = ds.info.metadata["provenance"]
    assert ds.info.stand_in and prov["stand_in_for"] == "hopper-medium-v2"
    assert prov["behavior_policy"]["medium"]["checkpoint_steps"] == info["checkpoint_steps"]


def test_medium_expert_holds_both_parts(mujoco, tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    spec = make_spec(mujoco, task="hopper-medium-expert")
    mujoco.collect(spec, steps=500, seed=0)
    ds = load_dataset(spec, mujoco)
    assert sum(len(t) for t in ds.trajectories) == 1000
    assert set(ds.info.metadata["provenance"]["behavior_policy"]) == {"medium", "expert"}


def test_missing_behaviour_policy_says_how_to_train_it(mujoco, tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    spec = make_spec(mujoco, task="walker2d-medium", sets=['options.policy_dir="nowhere"'])
    want = r"no behaviour policy for walker2d: .*qdffdt-bench mujoco behavior train --env walker2d"
    with pytest.raises(DatasetError, match=want):
        mujoco.collect(spec, steps=10, seed=0)


@pytest.mark.parametrize("variant", ["qdffdt", "qrc-mlp", "dt"])
def test_smoke_train_and_eval_through_the_cli(variant, tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "store"))
    res = CliRunner().invoke(app, ["run", "--suite", "mujoco", "--task", "hopper-medium", "--variant", variant,
                                   "--preset", "smoke", "--out", str(tmp_path / "runs")])
    assert res.exit_code == 0, res.output
    summary = json.loads(next((tmp_path / "runs").rglob("summary.json")).read_text())
    # the smoke preset's 300 steps; dt keeps App. C.1's own budget at that scale (25k of 100k → 75)
    assert summary["steps"] == {"dt": 75}.get(variant, 300) and summary["episodes"] == 2 and summary["stand_in"]
    assert np.isfinite(summary["final_score"]) and np.isfinite(summary["data_score_mean"])


def test_motivation_study_baselines_use_the_official_dt_settings_and_equal_data_exposure(mujoco):
    """App. C.1: DT, DT without actions and SSDT with the official DT settings (batch 256; its ReLU) and 25,000
    iterations at K = 20 vs 500,000 at K = 1; the CPU presets keep those proportions."""
    for variant, K, steps in (("dt", 20, 25_000), ("dt-noact", 20, 25_000), ("ssdt", 1, 500_000)):
        s = make_spec(mujoco, task="walker2d-medium", variant=variant, preset="paper")
        assert (s.model.context_len, s.train.steps, s.train.batch_size) == (K, steps, 256)
        assert (s.model.embed_dim, s.model.dropout, s.model.activation, s.train.lr, s.train.warmup_steps,
                s.train.grad_clip, s.train.weight_decay) == (128, 0.1, "relu", 1e-4, 10_000, 0.25, 1e-4)
        assert s.variant.action_tokens == (variant != "dt-noact")
    paper = {v: make_spec(mujoco, task="walker2d-medium", variant=v, preset="paper").train.steps
             for v in ("qdffdt", "dt", "ssdt")}
    for preset in ("cpu", "smoke"):
        scaled = {v: make_spec(mujoco, task="walker2d-medium", variant=v, preset=preset).train.steps
                  for v in ("qdffdt", "dt", "ssdt")}
        assert scaled["dt"] / scaled["qdffdt"] == paper["dt"] / paper["qdffdt"]
        assert scaled["ssdt"] / scaled["qdffdt"] == paper["ssdt"] / paper["qdffdt"]
        assert make_spec(mujoco, task="walker2d-medium", variant="ssdt", preset=preset).model.context_len == 1


def test_a_minari_dataset_of_another_env_is_refused_by_what_it_declares(mujoco, tmp_path, monkeypatch):
    """``mujoco/walker2d/medium-v0``'s layout given to the hopper task (``--set data.dataset_id=...``): refused
    in one line by the env its metadata declares (Walker2d-v5 against Hopper), before any shape check."""
    import gymnasium as gym

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    write_minari_layout("mujoco/walker2d/medium-v0", gym.make("Walker2d-v5"), algorithm_name="SAC")
    spec = make_spec(mujoco, task="hopper-medium", sets=['data.dataset_id="mujoco/walker2d/medium-v0"',
                                                         "data.collect=false"])
    with pytest.raises(DatasetError, match=r"walker2d/medium-v0: the dataset declares env_spec.id = 'Walker2d', but "
                                           r"task mujoco/hopper-medium evaluates 'Hopper'; give the dataset made"):
        load_dataset(spec, mujoco)


def test_d4rls_locomotion_hdf5_loads_with_its_provenance(mujoco, tmp_path):
    """A D4RL locomotion HDF5 file (hopper: 11-d observations, 3-d actions, terminals and timeouts) loads on
    the hopper task; it declares nothing, so its sha256 and the unchecked task are what provenance records."""
    import h5py

    from qdffdt_bench.data.sources import dataset_record

    n = 12
    path = tmp_path / "hopper-medium-v2.hdf5"
    with h5py.File(path, "w") as f:
        f["observations"] = np.random.default_rng(0).normal(size=(n, 11)).astype(np.float32)
        f["actions"] = np.zeros((n, 3), np.float32)
        f["rewards"] = np.ones(n, np.float32)
        f["terminals"] = np.arange(n) == 4
        f["timeouts"] = np.arange(n) == n - 1
    spec = make_spec(mujoco, task="hopper-medium", sets=[f'data.hdf5_path="{path}"'])
    ds = load_dataset(spec, mujoco)
    assert [len(t) for t in ds.trajectories] == [5, 7] and ds.trajectories[0].terminated
    rec = dataset_record(spec, ds.info)
    assert rec["kind"] == "hdf5" and len(rec["sha256"]) == 64 and rec["task_check"]["checked"] is False


def test_mujoco_passes_the_conformance_checker(mujoco, registry):
    """qdffdt_bench.testing.check_suite on hopper-medium, collected by the committed actor (checked to be there
    first): 1000 steps, 4 training steps, one 50-step episode."""
    from qdffdt_bench.testing import check_suite

    spec = make_spec(mujoco, task="hopper-medium")
    assert (mujoco.actors_dir(mujoco.options(spec)) / "manifest.json").is_file()  # hopper-medium: hopper's
    check_suite(mujoco, "hopper-medium", registry=registry, collect_steps=1000)
