"""Bad data never trains silently, a named source is never replaced, one run directory has one writer, and
every corrupt file a run reads is one line (exit code 2), not a traceback."""

import errno
import json
import os

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import make_spec
from qdffdt_bench.cli import app
from qdffdt_bench.run.api import train_one
from qdffdt_bench.store.runs import RunDir, run_label
from qdffdt_bench.util.errors import BenchError, DatasetError, PluginError

TOY = ["run", "--suite", "toy", "--task", "stitch", "--variant", "qdffdt", "--preset", "smoke",
       "--set", "train.steps=20", "--set", "train.eval_every=20", "--set", "value.v_steps=5",
       "--set", "value.alpha_steps=5", "--set", "eval.episodes=5"]


def one_error_line(res, *parts):
    assert res.exit_code == 2, res.output
    errors = [line for line in res.output.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, res.output
    for part in parts:
        assert part in errors[0], errors[0]
    return errors[0]


def toy_hdf5(path, toy, mutate=None):
    """The toy's own data as a D4RL-format file (one row per transition), after ``mutate(arrays)``."""
    from qdffdt_toy.suite import dataset_trajectories

    trajs = dataset_trajectories(toy.options(make_spec(toy)), np.random.default_rng(0))[:20]
    d = {"observations": np.concatenate([t.observations[:-1] for t in trajs]).astype(np.float32),
         "next_observations": np.concatenate([t.observations[1:] for t in trajs]).astype(np.float32),
         "actions": np.concatenate([t.actions for t in trajs]),
         "rewards": np.concatenate([t.rewards for t in trajs]),
         "terminals": np.concatenate([[False] * (len(t) - 1) + [True] for t in trajs]),
         "timeouts": np.zeros(sum(len(t) for t in trajs), bool)}
    if mutate:
        mutate(d)
    with h5py.File(path, "w") as f:
        for k, v in d.items():
            f[k] = v
    return path


def run_with_hdf5(tmp_path, path):
    return CliRunner().invoke(app, [*TOY, "--out", str(tmp_path / "runs"), "--set", f'data.hdf5_path="{path}"'])


@pytest.mark.parametrize("mutate,parts", [
    (lambda d: d["observations"].__setitem__((2, 3), np.inf), ["observations: not finite (inf) at episode 0, step 2"]),
    (lambda d: d["rewards"].__setitem__(5, np.nan), ["rewards: not finite (nan) at episode 1, step 1"]),
    (lambda d: d["actions"].__setitem__(1, 5), ["actions: 5 at episode 0, step 1 is not one of the env's 2 actions"]),
    (lambda d: d.update(observations=np.zeros((80, 9), np.float32), next_observations=np.zeros((80, 9), np.float32)),
     ["observations: shape (9,) per step, but the env's observation space is (8,)"]),
    (lambda d: d.update(terminals=np.zeros(80, bool)),
     ["terminals/timeouts: the data form one episode of 80 steps", "no episode ends are marked"]),
])
def test_bad_data_is_one_line_and_writes_no_run_directory(toy, tmp_path, mutate, parts):
    path = toy_hdf5(tmp_path / "toy.hdf5", toy, mutate)
    one_error_line(run_with_hdf5(tmp_path, path), str(path), *parts)
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").rglob("*.json"))


@pytest.mark.parametrize("kind", ["truncated", "not hdf5", "directory"])
def test_unreadable_hdf5_is_one_line(toy, tmp_path, kind):
    path = toy_hdf5(tmp_path / "toy.hdf5", toy)
    if kind == "truncated":
        path.write_bytes(path.read_bytes()[:1000])
    elif kind == "not hdf5":
        path.write_text("observations,actions\n1,2\n")
    else:
        path.unlink()
        path.mkdir()
    want = "a directory, not a D4RL HDF5 file" if kind == "directory" else "not a readable HDF5 file"
    one_error_line(run_with_hdf5(tmp_path, path), str(path), want)


def test_a_named_source_is_never_replaced_by_collection(tmp_path, monkeypatch):
    """A mistyped data.hdf5_path, or a Minari id outside our namespaces, is an error — not a stand-in."""
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "store"))
    res = run_with_hdf5(tmp_path, tmp_path / "typo.hdf5")
    one_error_line(res, f"data.hdf5_path: {tmp_path / 'typo.hdf5'}: no such file")
    res = CliRunner().invoke(app, [*TOY, "--out", str(tmp_path / "runs"), "--set",
                                   'data.dataset_id="D4RL/toy/stitch-v0"'])
    one_error_line(res, "data.dataset_id: Minari dataset 'D4RL/toy/stitch-v0' is not in the local store",
                   "only ids under qdffdt/ or toy/ are collected here")
    assert not (tmp_path / "store").exists() or not any((tmp_path / "store").rglob("metadata.json"))


def test_a_diverging_run_stops_naming_the_step_and_keeps_its_checkpoint(fake, fake_registry, tmp_path):
    spec = make_spec(fake, sets=["train.steps=50", "train.checkpoint_every=10", "value.v_steps=10",
                                 "value.alpha_steps=10", "data.reward_scale=1e38"])  # the critic overflows at once
    with pytest.raises(BenchError, match=r"training diverged at policy step 1: critic_loss = inf; the last good "
                                         r"checkpoint \(stage policy step 0\) is kept"):
        train_one(spec, fake, fake_registry, tmp_path, seed=0)
    ck = RunDir(tmp_path).load_checkpoint()
    assert ck["state"]["stage"] == "policy" and ck["state"]["step"] == 0
    assert not (tmp_path / "summary.json").exists() and not (tmp_path / "eval.jsonl").exists()
    with pytest.raises(ValueError, match="Out of range float values are not JSON compliant"):
        RunDir(tmp_path).write_summary({"suite": "fake", "task": "t", "variant": "qdffdt", "seed": 0,
                                        "final_score": float("nan")})  # never an invalid summary.json
    assert not (tmp_path / "summary.json").exists()


def test_one_writer_per_run_directory(fake, fake_registry, tmp_path):
    spec = make_spec(fake, sets=["train.steps=10"])
    with RunDir(tmp_path).writer():  # as if another process were training this run
        with pytest.raises(BenchError, match=rf"{tmp_path}: another process \(pid {os.getpid()}\) is writing this run"):
            train_one(spec, fake, fake_registry, tmp_path, seed=0)
    (tmp_path / ".stale.1234.tmp.json").write_text("{")  # left by a killed writer
    train_one(spec, fake, fake_registry, tmp_path, seed=0)  # the lock went with its holder
    assert RunDir(tmp_path).done and not list(tmp_path.glob(".*.tmp*"))


@pytest.fixture(scope="module")
def finished_toy_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    res = CliRunner().invoke(app, [*TOY, "--out", str(out)])
    assert res.exit_code == 0, res.output
    return next(out.glob("toy/stitch/*/seed0"))


@pytest.mark.parametrize("name,damage,want", [
    ("checkpoint.pt", lambda p: p.write_bytes(b""), "not a readable checkpoint (empty or truncated, 0 bytes)"),
    ("checkpoint.pt", lambda p: p.write_bytes(p.read_bytes()[: p.stat().st_size // 2]), "not a readable checkpoint"),
    ("provenance.json", lambda p: p.write_text('{"spec_hash": '), "not valid JSON"),
    ("eval.jsonl", lambda p: p.write_text(p.read_text().splitlines()[0] + '\n{"ste'), "line 2: not valid JSON"),
    ("eval.jsonl", lambda p: p.write_text('{"step": 20}\n'), "line 1: field score_mean: Field required"),
])
def test_a_corrupt_run_file_is_one_line(finished_toy_run, tmp_path, name, damage, want):
    import shutil

    d = tmp_path / "toy" / "stitch" / finished_toy_run.parent.name / "seed0"
    shutil.copytree(finished_toy_run, d)
    (d / "summary.json").unlink()  # so the re-run reads the rest
    damage(d / name)
    res = CliRunner().invoke(app, [*TOY, "--out", str(tmp_path)])
    one_error_line(res, str(d / name), want)


def test_corrupt_summary_and_spec_are_one_line(finished_toy_run, tmp_path):
    import shutil

    d = tmp_path / "toy" / "stitch" / finished_toy_run.parent.name / "seed0"
    shutil.copytree(finished_toy_run, d)
    (d / "summary.json").write_text("{")
    one_error_line(CliRunner().invoke(app, [*TOY, "--out", str(tmp_path)]), str(d / "summary.json"), "not valid JSON")
    (d / "spec.json").write_text(json.dumps({"suite": "toy"}))
    one_error_line(CliRunner().invoke(app, ["evaluate", str(d)]), str(d / "spec.json"),
                   "not a spec this version can read")


def test_a_full_disk_names_the_file_and_keeps_the_old_one(tmp_path):
    from qdffdt_bench.util.files import atomic_save

    path = tmp_path / "checkpoint.pt"
    path.write_bytes(b"old")

    def full(tmp):
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(BenchError, match=rf"{path}: disk full while writing it; the previous version .* is intact"):
        atomic_save(path, full)
    assert path.read_bytes() == b"old"


def test_long_labels_are_shortened_deterministically():
    a = run_label("qdffdt", {"eval.targets": "[" + ", ".join(["1000.0"] * 60) + "]"})
    b = run_label("qdffdt", {"eval.targets": "[" + ", ".join(["1000.0"] * 61) + "]"})
    assert len(a.encode()) <= 200 and a.startswith("qdffdt_eval.targets=[1000.0,") and "~" in a
    assert a != b and a == run_label("qdffdt", {"eval.targets": "[" + ", ".join(["1000.0"] * 60) + "]"})


@pytest.mark.parametrize("args,want", [
    (["--seeds", "-1"], "--seeds: expected a number of seeds from 1 to 10000 (got -1)"),
    (["--context", "0"], "model.context_len: Input should be greater than or equal to 1 (got 0)"),
])
def test_out_of_range_options_are_one_line(tmp_path, args, want):
    one_error_line(CliRunner().invoke(app, [*TOY, "--out", str(tmp_path), *args]), want)


def test_a_broken_plugin_does_not_take_the_others_down():
    import importlib.metadata as md

    from qdffdt_bench.contract.registry import Registry, load_plugins

    eps = [md.EntryPoint(name="ghost", value="no_such_module:register", group="qdffdt_bench.plugins"),
           md.EntryPoint(name="toy", value="qdffdt_toy:register", group="qdffdt_bench.plugins")]
    reg = load_plugins(Registry(), eps, skip_broken=True)
    assert reg.suite("toy").name == "toy" and "ghost" in reg.broken
    with pytest.raises(PluginError, match=r"plugin 'ghost' \(no_such_module:register\) failed to import"):
        reg.suite("ghost")  # asked for by name: its own error, in one line


def test_a_dataset_write_that_dies_leaves_nothing_that_looks_complete(fake, tmp_path, monkeypatch):
    """Minari's files and our provenance are written into a private store and moved into place whole: a write
    that fails half-way (here: while stamping the provenance) leaves no dataset, and the next run collects."""
    from qdffdt_bench.data import minari_io
    from qdffdt_bench.data.sources import load_dataset

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    spec = make_spec(fake)

    def dies(ds, provenance):
        raise OSError(errno.ENOSPC, "No space left on device")

    real = minari_io._stamp
    monkeypatch.setattr(minari_io, "_stamp", dies)
    with pytest.raises(DatasetError, match=r"fork-v0: disk full while collecting it .*nothing was replaced"):
        load_dataset(spec, fake)
    # nothing left but the store's lock files (kept: removing a lock another process may hold would race)
    assert not minari_io.exists_locally(spec.data.dataset_id)
    assert [p.name for p in tmp_path.iterdir()] == [".locks"]
    monkeypatch.setattr(minari_io, "_stamp", real)
    ds = load_dataset(spec, fake)
    assert ds.info.source == "collected" and ds.info.stand_in  # the provenance came with the data


def test_a_long_stage_prints_its_estimated_duration_up_front():
    """From its first timed steps (3..23), a stage that will take long says how long; a short one stays quiet."""
    import time

    from rich.console import Console

    from qdffdt_bench.run.trainer import StageClock

    for total, expect in ((1_000_000, True), (40, False)):
        console = Console(record=True, width=200)
        clock = StageClock(console, "antmaze/umaze qdffdt seed0", "train", total, 0)
        for step in range(1, 25):
            time.sleep(0.002)
            clock.tick(step)
        clock.evaluated(24, 30.0, 9)
        out = console.export_text()
        assert ("antmaze/umaze qdffdt seed0 train: about " in out and "steps/s, from its first steps" in out
                and "with 9 more evaluations at 0:00:30 each" in out) == expect, out


def test_summary_json_is_validated_on_every_write_and_read(tmp_path):
    """summary.json is one typed, versioned model (qdffdt_bench/summary.py): a version-1 file (α̂'s mean held
    twice) reads as version 2; a field of the wrong type is one line naming the file and the field, on read and
    on write; a field the model does not know is refused on write, and nothing is written."""
    import json

    from qdffdt_bench.store.runs import RunDir, read_summary
    from qdffdt_bench.util.errors import BenchError
    from qdffdt_bench.util.files import make_dir

    alpha = {"mean": 0.5, "std": 0.1, "min": 0.3, "max": 0.9, "quantiles": {"q50": 0.5}, "frac_below_0.9": 0.9}
    v1 = {"suite": "toy", "task": "stitch", "variant": "qdffdt", "seed": 0, "final_score": 50.0,
          "alpha_hat_mean": 0.5, "alpha_hat": alpha}
    p = tmp_path / "summary.json"
    p.write_text(json.dumps(v1))
    s = read_summary(p)
    assert s["version"] == 2 and "alpha_hat_mean" not in s and s["alpha_hat"]["frac_below_0.9"] == 0.9
    run = RunDir(make_dir(tmp_path / "run"))
    assert run.write_summary(dict(s)) == s == run.summary()
    p.write_text(json.dumps({**v1, "final_score": "high"}))
    with pytest.raises(BenchError, match=r"summary.json: field final_score: Input should be a valid number"):
        read_summary(p)
    other = RunDir(make_dir(tmp_path / "other"))
    with pytest.raises(BenchError, match=r"field seed: .*got 'zero'"):
        other.write_summary({**s, "seed": "zero"})
    with pytest.raises(BenchError, match=r"summary fields \['scroe'\] are not in RunSummary"):
        other.write_summary({**s, "scroe": 1.0})
    assert not (tmp_path / "other" / "summary.json").exists()


def test_an_env_that_raises_mid_evaluation_is_one_line_and_a_resume_evaluates_first(fake, fake_registry, tmp_path):
    """A plugin env that raised mid-evaluation printed a 147-line traceback and lost every step since the last
    checkpoint: the run now ends in one line naming the suite, the error and the step, checkpointed at that step
    with the evaluation still due, and a resume runs that evaluation first — its records equal an uninterrupted
    run's, step for step."""
    import gymnasium as gym

    import fake as fake_plugin

    sets = ["train.steps=40", "train.eval_every=20", "train.checkpoint_every=40", "value.v_steps=10",
            "value.alpha_steps=10", "eval.episodes=2", "eval.n_envs=1"]

    class Faulty(gym.Wrapper):
        left = [3]  # env steps until the fault, across envs: it fires once, in the first evaluation

        def step(self, action):
            Faulty.left[0] -= 1
            if Faulty.left[0] == 0:
                raise RuntimeError("simulator fault: bad contact\ndetails on a second line")
            return self.env.step(action)

    class FaultySuite(fake_plugin.FakeSuite):
        def make_env(self, spec, render_mode=None):
            return Faulty(super().make_env(spec, render_mode))

    faulty = FaultySuite()
    with pytest.raises(PluginError) as exc:
        train_one(make_spec(faulty, sets=sets), faulty, fake_registry, tmp_path / "cut", seed=0)
    text = str(exc.value)
    assert "\n" not in text
    for part in ("fake/", "the suite's evaluation env raised RuntimeError: simulator fault: bad contact",
                 "(evaluation at policy step 20)", "checkpointed at step 20"):
        assert part in text, text
    ck = RunDir(tmp_path / "cut").load_checkpoint()
    assert (ck["state"]["stage"], ck["state"]["step"], ck["state"]["eval_due"]) == ("policy", 20, 20)
    resumed = train_one(make_spec(fake, sets=sets), fake, fake_registry, tmp_path / "cut", seed=0)
    whole = train_one(make_spec(fake, sets=sets), fake, fake_registry, tmp_path / "whole", seed=0)
    rows = [RunDir(tmp_path / d).read(RunDir.EVAL) for d in ("cut", "whole")]
    assert [r["step"] for r in rows[0]] == [20, 40]
    assert [(r["step"], r["returns"]) for r in rows[0]] == [(r["step"], r["returns"]) for r in rows[1]]
    assert resumed["final_score"] == whole["final_score"]


@pytest.mark.parametrize("sets,says", [
    (["data.hdf5_path=/nonexistent/maze.hdf5"], "data.hdf5_path: /nonexistent/maze.hdf5: no such file"),
    (["data.dataset_id=D4RL/pointmaze/umaze-v9"], "`minari download D4RL/pointmaze/umaze-v9`"),
])
def test_data_that_cannot_be_had_is_refused_before_the_plan_and_writes_nothing(tmp_path, sets, says):
    """A missing named file or id was refused only after the plan and its probe (8-10 s), leaving an empty label
    directory: now before either, in one line that says how to get the data, with nothing under --out."""
    args = ["run", "--suite", "maze2d", "--task", "umaze", "--variant", "qdffdt", "--preset", "smoke",
            "--out", str(tmp_path / "runs")]
    res = CliRunner().invoke(app, [*args, *[x for s in sets for x in ("--set", s)]])
    one_error_line(res, says)
    assert "plan:" not in res.output and not (tmp_path / "runs").exists()
