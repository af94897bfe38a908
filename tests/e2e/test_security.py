"""Files the harness reads never run code; nothing outside a run directory or the dataset store is written or
deleted; concurrent work never destroys data; a stop loses nothing; absurd specs and odd data are one line.
One test (at least) per class of issue 27, each failing on the code before it."""

import errno
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from test_reliability import TOY, finished_toy_run, one_error_line, run_with_hdf5, toy_hdf5  # noqa: F401
from typer.testing import CliRunner

from conftest import make_spec
from qdffdt_bench.cli import app_with_plugins
from qdffdt_bench.util.errors import BenchError, DatasetError

app = app_with_plugins()  # `toy probe` is a plugin command


class Evil:
    """Unpickling this creates ``marker``: a stand-in for any code a crafted file could run."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


@pytest.fixture(scope="module")
def toy_run(finished_toy_run):  # noqa: F811 - the fixture of test_reliability, shared
    """A finished smoke run of the toy (qdffdt: learned α̂, so fig7 reads it too)."""
    return finished_toy_run


def copy_run(run, root):
    d = root / "toy" / "stitch" / run.parent.name / "seed0"
    shutil.copytree(run, d)
    return d


def tree_digest(root: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(root)).encode() + p.read_bytes())
    return h.hexdigest()


# ------------------------------------------------------------------------------ 1. no file read runs code
def test_a_checkpoint_the_trainer_writes_is_plain_data(toy_run):
    ck = torch.load(toy_run / "checkpoint.pt", weights_only=True)  # the restricted unpickler reads all of it
    assert {"learner", "normalizer", "rng", "torch_rng", "state", "spec_hash"} <= set(ck)
    assert ck["spec_hash"] == json.loads((toy_run / "summary.json").read_text())["spec_hash"]


@pytest.mark.parametrize("door", ["evaluate", "resume", "load", "report fig7", "toy probe"])
def test_a_crafted_checkpoint_never_runs_code(toy_run, tmp_path, door):
    from qdffdt_bench import load

    d = copy_run(toy_run, tmp_path / "runs")
    marker = tmp_path / "pwned"
    ck = torch.load(d / "checkpoint.pt", weights_only=True)
    ck["learner"] = Evil(marker)
    torch.save(ck, d / "checkpoint.pt")
    want = "refused: it names io.open, which no qdffdt-bench checkpoint holds"  # no trust-checkpoint hint
    if door == "evaluate":
        line = one_error_line(CliRunner().invoke(app, ["evaluate", str(d)]), str(d / "checkpoint.pt"), want)
        assert "trust-checkpoint" not in line
    elif door == "resume":
        (d / "summary.json").unlink()
        one_error_line(CliRunner().invoke(app, [*TOY, "--out", str(tmp_path / "runs")]), want)
    elif door == "load":
        with pytest.raises(BenchError, match=want):
            load(d)
    elif door == "report fig7":
        one_error_line(CliRunner().invoke(app, ["report", str(tmp_path / "runs"), "--layout", "fig7", "--out",
                                                str(tmp_path / "rep")]), want)
    else:
        one_error_line(CliRunner().invoke(app, ["toy", "probe", str(tmp_path / "runs")]), want)
    assert not marker.exists()


def test_a_compressed_or_fifo_checkpoint_is_refused_before_it_is_unpacked(toy_run, tmp_path):
    """torch.save stores its members uncompressed: a deflated member (a decompression bomb's way in, issue 44
    item 5) is refused before torch reads it; a FIFO in its place is refused instead of hanging the reader."""
    import zipfile

    d = copy_run(toy_run, tmp_path / "runs")
    path = d / "checkpoint.pt"
    with zipfile.ZipFile(path) as z:
        members = [(i, z.read(i)) for i in z.infolist()]
    with zipfile.ZipFile(path, "w") as z:
        for i, data in members:
            z.writestr(i.filename, data, compress_type=zipfile.ZIP_DEFLATED)
    one_error_line(CliRunner().invoke(app, ["evaluate", str(d)]), str(path), "is compressed, which torch.save never")
    path.unlink()
    os.mkfifo(path)
    one_error_line(CliRunner().invoke(app, ["evaluate", str(d)]), str(path), "not a regular file")


def test_an_old_checkpoint_is_refused_until_trusted_explicitly(toy_run, tmp_path):
    """One a previous version wrote (numpy arrays inside: not plain data) is refused with the way out; the
    conversion asks for --yes, then the run loads."""
    d = copy_run(toy_run, tmp_path / "runs")
    ck = torch.load(d / "checkpoint.pt", weights_only=True)
    ck["state"]["evals"][-1]["score"] = np.float64(ck["state"]["evals"][-1]["score"])  # numpy inside
    del ck["spec_hash"]  # older checkpoints carried none
    torch.save(ck, d / "checkpoint.pt")
    line = one_error_line(CliRunner().invoke(app, ["evaluate", str(d), "--episodes", "2"]), "refused",
                          "(numpy._core.multiarray.scalar)")
    assert f"qdffdt-bench trust-checkpoint {d / 'checkpoint.pt'} --yes" in line
    one_error_line(CliRunner().invoke(app, ["trust-checkpoint", str(d)]), "re-run with --yes")
    res = CliRunner().invoke(app, ["trust-checkpoint", str(d), "--yes"])
    assert res.exit_code == 0, res.output
    res = CliRunner().invoke(app, ["evaluate", str(d), "--episodes", "2"])
    assert res.exit_code == 0 and "over 2 episodes" in res.output, res.output
    assert "spec_hash" in torch.load(d / "checkpoint.pt", weights_only=True)  # adopted: the run's spec's hash


def test_a_checkpoint_without_a_spec_hash_is_refused_with_the_way_to_adopt_it(toy_run, tmp_path):
    d = copy_run(toy_run, tmp_path / "runs")
    ck = torch.load(d / "checkpoint.pt", weights_only=True)
    del ck["spec_hash"]
    torch.save(ck, d / "checkpoint.pt")
    one_error_line(CliRunner().invoke(app, ["evaluate", str(d)]), "older qdffdt-bench", "trust-checkpoint")


@pytest.mark.parametrize("damage,want", [
    (lambda ck: ck.pop("learner"), "not a qdffdt-bench checkpoint (no 'learner' key)"),
    (lambda ck: ck.update(spec_hash="0" * 16), "trained under another spec"),
])
def test_a_checkpoint_missing_a_part_or_of_another_spec_is_one_line(toy_run, tmp_path, damage, want):
    d = copy_run(toy_run, tmp_path / "runs")
    ck = torch.load(d / "checkpoint.pt", weights_only=True)
    damage(ck)
    torch.save(ck, d / "checkpoint.pt")
    one_error_line(CliRunner().invoke(app, ["evaluate", str(d)]), str(d / "checkpoint.pt"), want)


def test_a_resume_under_another_spec_is_refused_whatever_else_is_missing(fake, fake_registry, tmp_path):
    """provenance.json gone (it held the spec hash): the checkpoint's own hash still refuses the resume, and
    spec.json is not rewritten to claim the new spec."""
    from qdffdt_bench.run.api import train_one

    sets = ["train.steps=20", "train.checkpoint_every=10", "value.v_steps=5", "value.alpha_steps=5"]
    train_one(make_spec(fake, sets=[*sets, "train.lr=3e-4"]), fake, fake_registry, tmp_path, seed=0)
    for name in ("summary.json", "provenance.json"):
        (tmp_path / name).unlink()
    spec_json = (tmp_path / "spec.json").read_text()
    with pytest.raises(BenchError, match="trained under another spec"):
        train_one(make_spec(fake, sets=[*sets, "train.lr=1e-3"]), fake, fake_registry, tmp_path, seed=0)
    assert (tmp_path / "spec.json").read_text() == spec_json


# ------------------------------------------------------------------------------ 2. nothing outside its root
def test_a_dataset_id_cannot_leave_the_store(tmp_path, monkeypatch):
    store, victim = tmp_path / "store", tmp_path / "victim-v0"
    victim.mkdir()
    (victim / "precious").write_text("keep")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(store / "a"))
    res = CliRunner().invoke(app, [*TOY, "--out", str(tmp_path / "runs"), "--set",
                                   'data.dataset_id="qdffdt/../../../victim-v0"'])
    one_error_line(res, "data.dataset_id", "should match pattern")
    # a store entry that is a symbolic link out of the store: never written through, never deleted
    (store / "a" / "qdffdt" / "toy").mkdir(parents=True)
    (store / "a" / "qdffdt" / "toy" / "stitch-v0").symlink_to(victim)
    one_error_line(CliRunner().invoke(app, ["collect", "--suite", "toy", "--task", "stitch", "--force"]),
                   "outside", "refusing to write or delete there")
    assert (victim / "precious").read_text() == "keep" and [p.name for p in victim.iterdir()] == ["precious"]


def test_a_lock_that_is_a_symlink_is_never_followed(toy_run, tmp_path):
    d = copy_run(toy_run, tmp_path / "runs")
    (d / "summary.json").unlink()
    target = tmp_path / "victim.txt"
    target.write_text("keep")
    (d / ".lock").unlink(missing_ok=True)
    (d / ".lock").symlink_to(target)
    one_error_line(CliRunner().invoke(app, [*TOY, "--out", str(tmp_path / "runs")]), "is a symbolic link")
    assert target.read_text() == "keep"


def test_run_files_get_the_umasks_mode(toy_run):
    mask = os.umask(0)
    os.umask(mask)
    for name in ("summary.json", "checkpoint.pt", "spec.json"):
        assert (toy_run / name).stat().st_mode & 0o777 == 0o666 & ~mask, name


# ------------------------------------------------------------------------------ 3-4. collection
def _collect_cmd():
    return [sys.executable, "-m", "qdffdt_bench.cli", "collect", "--suite", "toy", "--task", "stitch"]


def test_two_collectors_of_one_dataset_wait_for_each_other(tmp_path, tmp_path_factory):
    """Both start while a third process holds the dataset's store lock: one collects, the other waits and then
    uses what it wrote; both succeed and the dataset is whole."""
    from qdffdt_bench.contract.registry import default_registry
    from qdffdt_bench.data import minari_io
    from qdffdt_bench.data.sources import load_dataset

    env = dict(os.environ, MINARI_DATASETS_PATH=str(tmp_path), OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    os.environ["MINARI_DATASETS_PATH"], previous = str(tmp_path), os.environ["MINARI_DATASETS_PATH"]
    logs = [tmp_path_factory.mktemp("collector-logs") / f"collector{i}.log" for i in range(2)]  # not in the store
    try:
        with minari_io.store_lock("qdffdt/toy/stitch-v0"):
            procs = [subprocess.Popen(_collect_cmd(), env=env, stdout=log.open("w"), stderr=subprocess.STDOUT,
                                      text=True) for log in logs]
            # the lock is let go once both say they wait on it (not after a fixed sleep: on a loaded machine a
            # collector may reach the lock only after it is free, and then never waits)
            deadline = time.time() + 240
            while time.time() < deadline and not all("is collecting it; waiting" in log.read_text() for log in logs):
                assert all(p.poll() is None for p in procs), [log.read_text() for log in logs]
                time.sleep(0.2)
            assert all(p.poll() is None for p in procs)
        for p in procs:
            p.wait(timeout=300)
        outs = [log.read_text() for log in logs]
        assert [p.returncode for p in procs] == [0, 0], outs
        assert sum("written to" in o for o in outs) == 1 and sum("collected meanwhile" in o for o in outs) == 1
        assert all("is collecting it; waiting" in o for o in outs), outs
        toy = default_registry().suite("toy")
        assert len(load_dataset(make_spec(toy, preset="paper"), toy, allow_collect=False).trajectories) > 0
        assert sorted(p.name for p in tmp_path.iterdir()) == [".locks", "qdffdt"]  # no private store left behind
    finally:
        os.environ["MINARI_DATASETS_PATH"] = previous


def test_collect_force_on_a_full_disk_keeps_the_old_dataset(tmp_path, monkeypatch):
    from qdffdt_bench.data import minari_io

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    res = CliRunner().invoke(app, ["collect", "--suite", "toy", "--task", "stitch", "--steps", "200"])
    assert res.exit_code == 0, res.output
    before = tree_digest(tmp_path / "qdffdt")
    data = tmp_path / "qdffdt" / "toy" / "stitch-v0" / "data" / "main_data.hdf5"
    inode = data.stat().st_ino

    def full(ds, provenance):  # Minari's files are written; the disk fills while stamping our provenance
        raise OSError(errno.ENOSPC, "No space left on device")

    real = minari_io._stamp
    monkeypatch.setattr(minari_io, "_stamp", full)
    res = CliRunner().invoke(app, ["collect", "--suite", "toy", "--task", "stitch", "--steps", "300", "--force"])
    one_error_line(res, "qdffdt/toy/stitch-v0: disk full while collecting it", "an existing dataset is intact")
    assert tree_digest(tmp_path / "qdffdt") == before and data.stat().st_ino == inode
    monkeypatch.setattr(minari_io, "_stamp", real)
    res = CliRunner().invoke(app, ["collect", "--suite", "toy", "--task", "stitch", "--steps", "300", "--force"])
    assert res.exit_code == 0 and data.stat().st_ino != inode, res.output  # replaced, by a whole new one
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".") and p.name != ".locks"] == []


# ------------------------------------------------------------------------------ 5. Ray cells: the driver's data
def test_a_cell_whose_copy_of_the_data_differs_fails_in_one_line(toy, tmp_path, monkeypatch):
    """What a Ray worker runs (run_cell) with the fingerprint the driver sent: another file at the same path is
    refused before training (the sweep test on a real cluster covers the store location)."""
    from qdffdt_bench.data.sources import fingerprint, prepare_dataset
    from qdffdt_bench.run.sweep import Cell, run_cell

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "store"))
    spec = make_spec(toy, sets=["train.steps=5", "value.v_steps=2", "value.alpha_steps=2", "eval.episodes=2"])
    prepare_dataset(spec, toy)
    fp = fingerprint(spec, toy)
    assert fp["source"] == "minari" and fp["store"] == str((tmp_path / "store").resolve())
    cell = Cell("toy", "stitch", "qdffdt", spec, 0, str(tmp_path / "runs" / "a"), "a",
                dataset={**fp, "sha256": "0" * 64})
    res = run_cell(cell, str(tmp_path / "runs"), 1)
    assert not res["ok"] and "this worker's copy differs from the driver's" in res["error"]
    assert not (tmp_path / "runs" / "a").exists()
    res = run_cell(Cell("toy", "stitch", "qdffdt", spec, 0, str(tmp_path / "runs" / "b"), "b", dataset=fp),
                   str(tmp_path / "runs"), 1)
    assert res["ok"], res


# ------------------------------------------------------------------------------ 7. Ctrl-C
@pytest.mark.kernels
def test_an_interrupted_run_checkpoints_and_resumes_exactly(fake, fake_registry, tmp_path, monkeypatch):
    """The first Ctrl-C stops the policy stage between two updates with a checkpoint there; the resumed run
    ends with the same weights and metrics as one never interrupted."""
    from qdffdt_bench.algo.learner import Learner
    from qdffdt_bench.run.api import train_one
    from qdffdt_bench.util import interrupt

    spec = make_spec(fake, sets=["train.steps=30", "train.checkpoint_every=100", "train.eval_every=30",
                                 "train.log_every=1", "value.v_steps=5", "value.alpha_steps=5"])
    train_one(spec, fake, fake_registry, tmp_path / "a", seed=0)
    real, calls = Learner.update, []

    def update(self, batch, **kw):
        calls.append(1)
        if len(calls) == 13:
            interrupt._requested.set()  # what the SIGINT handler does
        return real(self, batch, **kw)

    monkeypatch.setattr(Learner, "update", update)
    with pytest.raises(interrupt.Interrupted, match="stopped at step 13 \\(checkpointed\\)"):
        train_one(spec, fake, fake_registry, tmp_path / "b", seed=0)
    monkeypatch.setattr(Learner, "update", real)
    assert torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=True)["state"]["step"] == 13
    train_one(spec, fake, fake_registry, tmp_path / "b", seed=0)
    pa, pb = (torch.load(tmp_path / d / "checkpoint.pt", weights_only=True)["learner"]["policy"] for d in "ab")
    assert all(torch.equal(pa[k], pb[k]) for k in pa)
    rows = [[json.loads(x) for x in (tmp_path / d / "metrics.jsonl").read_text().splitlines()] for d in "ab"]
    assert rows[0] == rows[1]


@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)], ids=["SIGINT", "SIGTERM"])
def test_a_stop_signal_stops_a_sweep_and_starts_no_new_cell(tmp_path, sig, code):
    """Two workers, three cells: SIGINT (or a scheduler's SIGTERM, issue 44 item 9) to the driver stops both
    running cells at their next step (each checkpointed mid-stage), the third never starts, exit code 128 + the
    signal's number with one line saying how to go on."""
    env = dict(os.environ, MINARI_DATASETS_PATH=str(tmp_path / "store"), OMP_NUM_THREADS="1")
    cli = [sys.executable, "-m", "qdffdt_bench.cli", "sweep", "--suites", "toy", "--tasks", "stitch", "--variants",
           "qrc-mlp", "--preset", "smoke", "--seeds", "3", "--set", "train.steps=100000", "--set",
           "train.checkpoint_every=100000", "--set", "train.eval_every=100000", "--out", str(tmp_path / "runs"),
           "--jobs", "2"]
    # SIGINT's default disposition in the driver, whatever pytest inherited: a shell without job control starts
    # a background job (`pytest ... &`, `nohup ... &`) with SIGINT ignored, that carries through exec into every
    # child, and Python then installs no KeyboardInterrupt handler at all (the driver would never stop)
    proc = subprocess.Popen(cli, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        runs = tmp_path / "runs" / "toy" / "stitch"
        deadline = time.time() + 240
        while time.time() < deadline and len(list(runs.glob("*/seed*/provenance.json"))) < 2:
            time.sleep(0.2)
        # then into the policy stage (qrc-mlp has no value stages, and nothing is flushed before its first
        # checkpoint): 3 s was too short under a load of ~5 on 2 cores, where the cells were still starting
        time.sleep(8)
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=120)
    finally:  # a driver that did not stop is killed (its workers die with it: PR_SET_PDEATHSIG), not left training
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == code, out + err
    assert "stopped:" in err and "the same command resumes" in err, err
    started = sorted(p.parent.name for p in runs.glob("*/seed*/provenance.json"))
    assert started == ["seed0", "seed1"], started  # seed2 never started
    for seed in started:
        ck = torch.load(runs / "qrc-mlp_preset=smoke_train.checkpoint_every=100000_train.eval_every=100000_"
                               "train.steps=100000" / seed / "checkpoint.pt", weights_only=True)
        assert 0 < ck["state"]["step"] < 100_000  # checkpointed where it stopped, not at a stage's end


IDLE_WORKER = """
import concurrent.futures as cf, multiprocessing as mp, os, signal, time
from qdffdt_bench.run.sweep import _worker_init
if __name__ == "__main__":
    with cf.ProcessPoolExecutor(1, mp_context=mp.get_context("spawn"), initializer=_worker_init) as pool:
        pid = pool.submit(os.getpid).result(timeout=60)  # the worker, started
        time.sleep(1)  # and now idle, waiting for its next task (just after a task, the signal may land in its
        os.kill(pid, signal.SIGINT)  # sending the result back, whose errors the pool catches and sends instead)
        time.sleep(1)
        print("alive" if pool.submit(os.getpid).result(timeout=60) == pid else "another worker")
"""


def test_ctrl_c_leaves_an_idle_sweep_worker_alive(tmp_path):
    """A sweep's Ctrl-C is passed to every worker of its pool, idle ones included (a sweep's tail, or the driver
    collecting the next dataset). An idle worker died of it, the broken pool then sent SIGTERM to the others — a
    second stop signal, which stops a running cell at once instead of at its next step, checkpointed — and no
    further cell could run. Now an idle worker ignores it: the same pool runs the next task. (A script of its own:
    under pytest the spawned worker did not die of the signal even before the fix.)"""
    script = tmp_path / "idle_worker.py"
    script.write_text(IDLE_WORKER)
    res = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    assert res.returncode == 0 and res.stdout.strip() == "alive", res.stdout + res.stderr[-2000:]


@pytest.mark.parametrize("sig,code", [(signal.SIGTERM, 143), (signal.SIGHUP, 129)], ids=["SIGTERM", "SIGHUP"])
def test_sigterm_and_sighup_stop_a_run_as_ctrl_c_does(tmp_path, sig, code):
    """`kill` or a closed terminal mid-run (issue 44, item 9): the run checkpoints at its next step, says how
    to go on in one line and exits 128 + the signal's number (before: 143 / 129 with no word and no checkpoint
    at the stop); the same command then resumes from that step."""
    env = dict(os.environ, MINARI_DATASETS_PATH=str(tmp_path / "store"), OMP_NUM_THREADS="1")
    cli = [sys.executable, "-m", "qdffdt_bench.cli", "run", "--suite", "toy", "--task", "stitch", "--variant",
           "qrc-mlp", "--preset", "smoke", "--set", "train.steps=100000", "--set", "train.checkpoint_every=100000",
           "--set", "train.eval_every=100000", "--out", str(tmp_path / "runs")]
    proc = subprocess.Popen(cli, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 120
        while time.time() < deadline and not list((tmp_path / "runs").rglob("provenance.json")):
            time.sleep(0.2)
        time.sleep(3)  # in the policy stage
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == code, out + err
    assert "stopped:" in err and "the same command resumes" in err, err
    (ck,) = (tmp_path / "runs").rglob("checkpoint.pt")
    assert 0 < torch.load(ck, weights_only=True)["state"]["step"] < 100_000  # checkpointed where it stopped


# ------------------------------------------------------------------------------ 8. absurd specs
@pytest.mark.parametrize("override,want", [
    ("train.batch_size=1e9", "train.batch_size: Input should be less than or equal to 65536"),
    ("value.batch_size=1e9", "value.batch_size: Input should be less than or equal to 1048576"),
    ("model.context_len=1e6", "model.context_len: Input should be less than or equal to 1024"),
    ("model.embed_dim=1e6", "model.embed_dim: Input should be less than or equal to 8192"),
    # issue 44, item 8: values that pass every bound and fail only at the first evaluation
    ("data.rtg_scale=inf", "data.rtg_scale: Input should be a finite number"),
    ("eval.candidate_noise=inf", "eval.candidate_noise: Input should be a finite number"),
    ("eval.targets=[1.0, inf]", "eval.targets.1: Input should be a finite number"),
    ("eval.ref_min=nan", "eval.ref_min: Input should be a finite number"),
])
def test_absurd_spec_values_are_one_line(tmp_path, override, want):
    one_error_line(CliRunner().invoke(app, [*TOY, "--out", str(tmp_path), "--set", override]), want)


def test_a_spec_that_cannot_fit_is_refused_with_its_estimate(tmp_path):
    """Within the bounds but far beyond the machine (batch 65536 × 1024 steps × width 8192): refused, after the
    dataset is read and before any tensor is allocated, naming the estimate and what to lower."""
    res = CliRunner().invoke(app, [*TOY, "--out", str(tmp_path), "--set", "train.batch_size=65536", "--set",
                                   "model.context_len=1024", "--set", "model.embed_dim=8192"])
    line = one_error_line(res, "this spec needs about", "mostly activations", "lower train.batch_size")
    assert "GiB free" in line
    assert not list(tmp_path.rglob("checkpoint.pt"))


def test_every_in_tree_preset_fits_the_estimate(registry):
    """The estimate never refuses what the suites ship: each task × preset of every suite, for the variants with
    the most memory, needs under 8 GiB at its own dataset size (Atari's paper preset is the largest, ~5 GiB)."""
    from qdffdt_bench.util import memory

    for name in registry.suites.names():
        suite = registry.suite(name)
        for preset in suite.presets():
            for task in suite.tasks():
                for variant in ("qdffdt", "qt", "dt"):
                    spec = suite.spec(task, variant, preset)
                    obs = (4, 84, 84) if spec.model.encoder == "nature_cnn" else (64,)
                    need = sum(memory.estimate(spec, obs, 8, spec.data.collect_steps).values())
                    assert need < 8 * 2**30, (name, task, preset, variant, memory.gib(need))


# ------------------------------------------------------------------------------ 9. bad data
@pytest.mark.parametrize("mutate,want", [
    (lambda d: d.update(observations=d["observations"].astype(np.complex64) * 1j),
     "field observations: dtype complex64 is not a real number type"),
    (lambda d: d.update(observations=np.array([b"x" * 8] * len(d["observations"]))),
     "field observations: dtype |S8 is not a real number type"),
    (lambda d: d.update(rewards=d["rewards"][:, None]), "field rewards: shape (80, 1), expected (80,)"),
])
def test_odd_hdf5_fields_are_one_line(toy, tmp_path, mutate, want):
    path = toy_hdf5(tmp_path / "toy.hdf5", toy, mutate)
    one_error_line(run_with_hdf5(tmp_path, path), str(path), want)


def test_minari_episodes_with_no_end_marked_anywhere_are_refused(toy, tmp_path, monkeypatch):
    import minari
    from minari.data_collector import EpisodeBuffer

    from qdffdt_bench.data.minari_io import read_minari

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    env = toy.make_env(make_spec(toy, preset="paper"))
    rng = np.random.default_rng(0)
    buffers = [EpisodeBuffer(id=i, observations=rng.normal(size=(5, *env.observation_space.shape)).astype(np.float32),
                             actions=rng.integers(0, 2, 4), rewards=[0.0] * 4, terminations=[False] * 4,
                             truncations=[False] * 4) for i in range(3)]
    minari.create_dataset_from_buffers(dataset_id="qdffdt/toy/noend-v0", buffer=buffers, env=env,
                                       algorithm_name="test", data_format="hdf5")
    with pytest.raises(DatasetError, match="none of the 3 episodes ends with a termination or a truncation"):
        read_minari("qdffdt/toy/noend-v0")


# ------------------------------------------------------------------------------ 11. smaller
def test_a_sweep_rerun_appends_to_its_cells_logs(registry, tmp_path):
    from qdffdt_bench.run.sweep import Grid, sweep

    grid = [Grid(suites=["toy"], tasks=["stitch"], variants=["qrc-mlp"], presets=["smoke"], seeds=1,
                 options=[{"train.steps": 10, "train.eval_every": 10, "eval.episodes": 2}])]
    first = sweep(grid, tmp_path, jobs=1, registry=registry)
    log = Path(first[0]["log"])
    trained = log.read_text()
    sweep(grid, tmp_path, jobs=1, registry=registry)
    again = log.read_text()
    assert again.startswith(trained) and "already complete, skipping" in again[len(trained):]


@pytest.mark.parametrize("name", ["summary.json", "provenance.json"])
def test_valid_json_of_the_wrong_type_is_one_line(toy_run, tmp_path, name):
    d = copy_run(toy_run, tmp_path / "runs")
    if name == "provenance.json":
        (d / "summary.json").unlink()
    (d / name).write_text("[1, 2]\n")
    one_error_line(CliRunner().invoke(app, [*TOY, "--out", str(tmp_path / "runs")]), str(d / name),
                   "holds a JSON list, not an object")
    if name == "summary.json":
        one_error_line(CliRunner().invoke(app, ["report", str(tmp_path / "runs"), "--out", str(tmp_path / "r")]),
                       str(d / name), "holds a JSON list")


def test_an_unwritable_out_dir_is_one_line(toy_run, tmp_path):
    """A path that cannot hold a directory (a regular file in the way: what a read-only mount is to root, who
    ignores permission bits) for run, sweep and report."""
    blocker = tmp_path / "file"
    blocker.write_text("")
    one_error_line(CliRunner().invoke(app, [*TOY, "--out", str(blocker / "runs")]), "cannot write")
    one_error_line(CliRunner().invoke(app, ["sweep", "--suites", "toy", "--tasks", "stitch", "--variants", "qrc-mlp",
                                            "--preset", "smoke", "--seeds", "1", "--jobs", "1", "--out",
                                            str(blocker / "runs")]), "cannot write")
    one_error_line(CliRunner().invoke(app, ["report", str(toy_run.parents[3]), "--layout", "table2", "--out",
                                            str(blocker / "rep")]), "cannot write")


@pytest.mark.parametrize("n", ["-5", "0"])
def test_evaluate_needs_at_least_one_episode(toy_run, n):
    one_error_line(CliRunner().invoke(app, ["evaluate", str(toy_run), "--episodes", n]),
                   f"--episodes: expected a number of episodes >= 1 (got {n})")


def test_a_plugin_that_exits_is_an_error_not_the_end_of_the_program():
    from qdffdt_bench.contract.registry import Registry
    from qdffdt_bench.util.errors import PluginError

    def register(reg):
        sys.exit(3)

    with pytest.raises(PluginError, match=r"plugin 'quits' \(test\) failed in register\(\): SystemExit\(3\)"):
        Registry().register_plugin("quits", register, "test")


def test_report_counts_a_run_reached_from_two_out_dirs_once(toy_run, tmp_path):
    from qdffdt_bench.report import collect_summaries

    for copy in ("a", "b"):
        copy_run(toy_run, tmp_path / "all" / copy)
    assert len(collect_summaries(tmp_path / "all")) == 1


@pytest.mark.parametrize("suite,task,did", [("mujoco", "hopper-medium", "mujoco/hopper/medium-v0"),
                                            ("atari", "pong", "atari/pong/expert-v0")])
def test_a_stand_in_is_never_written_under_minaris_official_namespaces(tmp_path, monkeypatch, suite, task, did):
    """Our mujoco and atari suites share their names with Minari's official namespaces: a missing official id is
    one line, never collected (the next tool that opened the store would take the stand-in for Minari's data)."""
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "store"))
    res = CliRunner().invoke(app, ["run", "--suite", suite, "--task", task, "--variant", "dt", "--preset", "smoke",
                                   "--out", str(tmp_path / "runs"), "--set", f'data.dataset_id="{did}"'])
    one_error_line(res, f"Minari dataset '{did}' is not in the local store", "only ids under qdffdt/ are collected")
    assert not any((tmp_path / "store").rglob("metadata.json"))


def test_rescore_through_the_cli_says_how_to_keep_checkpoints(toy_run):
    """`rescore` on a run trained without train.keep_checkpoints: one line saying how to keep them; a rule that
    does not exist: one line naming the known ones."""
    one_error_line(CliRunner().invoke(app, ["rescore", str(toy_run), "--rules", "first"]),
                   "keeps no checkpoints to rescore", "train.keep_checkpoints=true")
    one_error_line(CliRunner().invoke(app, ["rescore", str(toy_run), "--rules", "first", "--steps", "1000,last"]),
                   "--steps: expected whole numbers (got 'last')")


def test_evaluate_says_which_step_it_scores_and_warns_on_an_unfinished_run(toy_run, tmp_path):
    """Issue 47, item 1: a finished run's evaluation names its checkpoint's step; an unfinished one (its
    checkpoint short of train.steps) is scored with a warning and 'unfinished' on the score's line, and the
    API's load() says the same (Agent.step, Agent.finished)."""
    from qdffdt_bench import load

    res = CliRunner().invoke(app, ["evaluate", str(toy_run), "--episodes", "2"])
    steps = json.loads((toy_run / "spec.json").read_text())["train"]["steps"]
    assert res.exit_code == 0 and f"the checkpoint at policy step {steps} of {steps})" in res.output, res.output
    assert "unfinished" not in res.output
    d = copy_run(toy_run, tmp_path / "runs")
    ck = torch.load(d / "checkpoint.pt", weights_only=True)
    ck["state"]["step"] = steps // 2
    torch.save(ck, d / "checkpoint.pt")
    res = CliRunner().invoke(app, ["evaluate", str(d), "--episodes", "2"])
    assert res.exit_code == 0 and f"is unfinished: evaluating its checkpoint at stage policy, policy step " \
        f"{steps // 2} of {steps}" in res.output, res.output
    assert f"policy step {steps // 2} of {steps}, unfinished)" in res.output
    agent = load(d)
    assert agent.step == steps // 2 and not agent.finished
