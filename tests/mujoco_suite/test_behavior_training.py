"""The plugin's `mujoco behavior train` / `mujoco behavior export-replay` through the CLI on a real (tiny)
SAC run, and the medium-replay dataset built from the exported buffer."""

import json
import pickle
import zipfile

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import make_spec
from qdffdt_bench.cli import app_with_plugins
from qdffdt_bench.data.sources import load_dataset
from qdffdt_bench.util.errors import DatasetError
from qdffdt_mujoco.behavior import load_replay
from qdffdt_mujoco.policy import SACActor

pytestmark = pytest.mark.mujoco
pytest.importorskip("stable_baselines3")
app = app_with_plugins()  # the mujoco plugin's command group mounted, as `qdffdt-bench` does


@pytest.fixture(scope="module")
def sac_run(tmp_path_factory):
    """600 SAC steps on Hopper-v5 in two sittings (400, then resumed to 600), checkpoints every 200."""
    out = tmp_path_factory.mktemp("behavior") / "hopper"
    cli = CliRunner()
    for steps in (400, 600):
        res = cli.invoke(app, ["mujoco", "behavior", "train", "--env", "hopper", "--steps", str(steps),
                               "--every", "200", "--out", str(out)])
        assert res.exit_code == 0, res.output
    return out


def test_training_checkpoints_and_resumes(sac_run):
    manifest = json.loads((sac_run / "manifest.json").read_text())
    assert [c["steps"] for c in manifest["checkpoints"]] == [200, 400, 600]  # the re-run continued, not restarted
    for c in manifest["checkpoints"]:
        assert (sac_run / f"policy_{c['steps']}.pt").exists()
        lo, hi = manifest["d4rl_ref"]
        assert c["normalized"] == pytest.approx(100 * (c["score"] - lo) / (hi - lo))
    actor = SACActor.load(sac_run / "policy_600.pt")
    assert actor.act(np.zeros(11), deterministic=True).shape == (3,)


def test_the_exported_actor_acts_as_sb3s_policy(sac_run):
    """policy_<steps>.pt, loaded without SB3, gives SB3's own deterministic actions (one observation and a
    batch): the check of the loader that holds on every CPU (recorded scores do not: test_behavior_policies)."""
    from stable_baselines3 import SAC

    sb3 = SAC.load(sac_run / "last.zip", device="cpu")
    actor = SACActor.load(sac_run / "policy_600.pt")
    obs = np.random.default_rng(0).normal(size=(64, 11)).astype(np.float32)
    assert np.allclose(actor.act(obs, deterministic=True), sb3.predict(obs, deterministic=True)[0], atol=1e-6)
    assert np.allclose(actor.act(obs[0], deterministic=True), sb3.predict(obs[0], deterministic=True)[0], atol=1e-6)


def test_export_replay_round_trip(sac_run, tmp_path, monkeypatch, registry):
    cli = CliRunner()
    res = cli.invoke(app, ["mujoco", "behavior", "export-replay", "--env", "hopper", "--upto", "601",
                           "--out", str(sac_run)])
    assert res.exit_code == 2 and "holds 600 transitions, fewer than --upto 601" in res.output
    res = cli.invoke(app, ["mujoco", "behavior", "export-replay", "--env", "hopper", "--upto", "600",
                           "--out", str(sac_run)])
    assert res.exit_code == 0, res.output
    assert not (sac_run / "replay.pkl").exists()  # nothing pickled is written, so nothing pickled is read
    with np.load(sac_run / "replay.npz", allow_pickle=False) as f:
        buf = type("Buf", (), {k: f[k] for k in f.files})
    episodes = load_replay(sac_run / "replay_600.npz")
    # No transition lost across the resume: rows are the buffer's, in order, and episodes chain.
    assert sum(len(a) for _, a, _, _ in episodes) == 600
    assert np.array_equal(np.concatenate([o[:-1] for o, _, _, _ in episodes]),
                          buf.observations[:600, 0].astype(np.float32))
    assert np.array_equal(np.concatenate([r for _, _, r, _ in episodes]), buf.rewards[:600, 0])
    last_rows = np.cumsum([len(a) for _, a, _, _ in episodes]) - 1
    assert np.array_equal(np.stack([o[-1] for o, _, _, _ in episodes]),
                          buf.next_observations[last_rows, 0].astype(np.float32))
    # Episodes end at SB3's dones, plus one cut where the resumed run started from a fresh reset.
    assert set(np.flatnonzero(buf.dones[:600, 0])) <= set(last_rows)
    assert len(last_rows) - (buf.dones[:600, 0] > 0).sum() in (1, 2)  # the resume cut, the prefix's end
    assert not episodes[-1][3]  # the prefix ends mid-episode: cut, not terminal

    # medium-replay from this run: the buffer up to the checkpoint closest to the medium target.
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    suite = registry.suite("mujoco")
    (sac_run / "replay_200.npz").unlink(missing_ok=True)
    spec = make_spec(suite, task="hopper-medium-replay", sets=[f'options.policy_dir="{sac_run.parent}"'])
    picked = suite.pick(spec, "medium")["steps"]
    if picked != 600:
        cli.invoke(app, ["mujoco", "behavior", "export-replay", "--env", "hopper", "--upto", str(picked),
                         "--out", str(sac_run)])
    suite.collect(spec, steps=10**6, seed=0)
    ds = load_dataset(spec, suite)
    want = load_replay(sac_run / f"replay_{picked}.npz")
    assert len(ds.trajectories) == len(want)
    for t, (o, a, r, term) in zip(ds.trajectories, want, strict=True):
        assert np.array_equal(t.observations, o) and np.array_equal(t.actions, a)
        assert np.array_equal(t.rewards, r) and t.terminated == term
    prov = ds.info.metadata["provenance"]
    assert prov["stand_in_for"] == "hopper-medium-replay-v2"
    assert prov["behavior_policy"]["medium-replay"]["transitions"] == picked


def test_a_crafted_pickle_in_a_behaviour_run_is_never_loaded(tmp_path):
    """A replay.pkl (SB3's pickle format) whose unpickling would write a marker file: export-replay refuses it
    in one line and the marker never appears."""
    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    d = tmp_path / "hopper"
    d.mkdir()
    (d / "replay.pkl").write_bytes(pickle.dumps(Evil()))
    with zipfile.ZipFile(d / "last.zip", "w") as z:
        z.writestr("data", json.dumps({"num_timesteps": 10}))
    res = CliRunner().invoke(app, ["mujoco", "behavior", "export-replay", "--env", "hopper", "--upto", "10",
                                   "--out", str(d)])
    assert res.exit_code == 2 and "never unpickled" in res.output, res.output
    assert not marker.exists()


def test_missing_replay_export_says_how_to_make_it(registry, tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    suite = registry.suite("mujoco")
    spec = make_spec(suite, task="walker2d-medium-replay", sets=[f'options.policy_dir="{tmp_path}"'])
    (tmp_path / "walker2d").mkdir()
    (tmp_path / "walker2d" / "manifest.json").write_text(json.dumps(
        {"algorithm": "SAC", "checkpoints": [{"steps": 5, "score": 1.0, "normalized": 1.0}]}))
    (tmp_path / "walker2d" / "policy_5.pt").write_bytes(b"")
    with pytest.raises(DatasetError, match=r"qdffdt-bench mujoco behavior export-replay --env walker2d --upto 5"):
        suite.collect(spec, steps=10, seed=0)


@pytest.mark.parametrize("command", [["train"], ["export-replay", "--upto", "10"]])
def test_behavior_commands_reject_an_unknown_env_in_one_line(command):
    res = CliRunner().invoke(app, ["mujoco", "behavior", *command, "--env", "ant"])
    assert res.exit_code == 2
    want = "error: suite 'mujoco': --env 'ant' is not one of ['halfcheetah', 'hopper', 'walker2d']"
    assert res.output.strip() == want


def test_a_planted_member_in_a_behaviour_checkpoint_refuses_the_resume(sac_run, tmp_path):
    """SB3's zip holds JSON, weights-only tensors and two text files; a zip with another member (a planted
    pickle) or a 'data' member past its bound is refused in one line before stable-baselines3 opens it."""
    import shutil

    for name, payload in (("payload.pkl", pickle.dumps({"x": 1})), ("data", b"{}" + b" " * (17 << 20))):
        d = tmp_path / name.replace(".", "_") / "hopper"
        shutil.copytree(sac_run, d)
        with zipfile.ZipFile(sac_run / "last.zip") as src, zipfile.ZipFile(d / "last.zip", "w") as dst:
            for info in src.infolist():
                if info.filename != name:
                    dst.writestr(info, src.read(info))
            dst.writestr(name, payload)
        res = CliRunner().invoke(app, ["mujoco", "behavior", "train", "--env", "hopper", "--steps", "800",
                                       "--every", "200", "--out", str(d)])
        assert res.exit_code == 2, res.output
        says = "not one that stable-baselines3 writes" if name != "data" else "more than 16,777,216"
        errors = [line for line in res.output.splitlines() if line.startswith("error:")]
        assert len(errors) == 1 and f"member {name!r}" in errors[0] and says in errors[0], res.output
