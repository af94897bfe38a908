"""The Python API (train, load) and `qdffdt-bench evaluate`, on real toy runs."""

import json

import pytest
from typer.testing import CliRunner

import qdffdt_bench
from qdffdt_bench.cli import app
from qdffdt_bench.store.runs import RunDir

FAST = {"train.steps": 60, "train.eval_every": 30, "value.v_steps": 20, "value.alpha_steps": 20,
        "eval.episodes": 20}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("api")
    summaries = qdffdt_bench.train(suite="toy", task="stitch", variant="qdffdt", seeds=1, preset="smoke", out=out,
                                   overrides=FAST, loggers=("csv", "tensorboard"))
    return out, summaries


def test_train_returns_summaries_and_writes_the_run(trained):
    out, summaries = trained
    assert len(summaries) == 1 and summaries[0]["seed"] == 0 and summaries[0]["label"].startswith("qdffdt_")
    d = next(out.glob("toy/stitch/*/seed0"))
    assert json.loads((d / "summary.json").read_text()) == summaries[0]
    spec = json.loads((d / "spec.json").read_text())
    assert spec["train"]["steps"] == 60 and spec["eval"]["episodes"] == 20
    assert d.parent.name == "qdffdt_eval.episodes=20_preset=smoke_train.eval_every=30_train.steps=60_" \
                            "value.alpha_steps=20_value.v_steps=20"


def test_load_evaluates_like_the_trainer_and_acts_in_an_env(trained):
    out, summaries = trained
    d = next(out.glob("toy/stitch/*/seed0"))
    agent = qdffdt_bench.load(d)
    step = agent.spec.train.steps
    # the run's own last evaluation, reproduced from the checkpoint with the trainer's seed
    res = agent.evaluate(seed=0 * 100_003 + step)
    assert res["score_mean"] == summaries[0]["final_score"] and len(res["scores"]) == 20
    # one step at a time, in an env of our own: a whole episode of valid actions
    env = agent.make_env()
    obs, _ = env.reset(seed=0)
    agent.reset()
    reward, done, length = 0.0, False, 0
    while not done:
        action = agent.predict(obs, reward)
        assert action in (0, 1)
        obs, reward, term, trunc, _ = env.step(action)
        done, length = term or trunc, length + 1
    assert length == 4  # every toy episode is A → … → E or K


def test_evaluate_command_rescoring_and_video(trained, tmp_path):
    out, _ = trained
    d = next(out.glob("toy/stitch/*/seed0"))
    res = CliRunner().invoke(app, ["evaluate", str(d), "--episodes", "3", "--video", str(tmp_path / "video")])
    assert res.exit_code == 0, res.output
    assert "success rate %" in res.output and "over 3 episodes" in res.output
    videos = sorted((tmp_path / "video").glob("*.mp4"))
    assert len(videos) == 3 and all(v.stat().st_size > 1000 for v in videos)
    import imageio.v2 as imageio

    frames = imageio.mimread(videos[0])
    assert len(frames) == 5 and frames[0].shape == (336, 336, 3)  # reset + 4 steps, the final state included


def test_evaluate_command_on_a_directory_without_a_run(tmp_path):
    res = CliRunner().invoke(app, ["evaluate", str(tmp_path)])
    assert res.exit_code == 2 and f"{tmp_path}: not a run directory (no spec.json)" in res.output


def test_a_resume_appends_a_provenance_record(trained, tmp_path):
    """Each session that worked on a run keeps its record (commit, time, where it resumed from)."""
    out, _ = trained
    src = next(out.glob("toy/stitch/*/seed0"))
    d = tmp_path / src.parent.name / "seed0"
    import shutil

    shutil.copytree(src, d)
    (d / "summary.json").unlink()  # as if killed after its last checkpoint
    spec = qdffdt_bench.load(d).spec
    from qdffdt_bench.contract.registry import default_registry
    from qdffdt_bench.run.api import train_one

    reg = default_registry()
    train_one(spec, reg.suite("toy"), reg, d, seed=0)
    sessions = RunDir(d).provenance()["sessions"]
    assert len(sessions) == 2 and sessions[0]["resumed_from"] is None
    assert sessions[1]["resumed_from"] == {"stage": "policy", "step": 60} and sessions[1]["git_commit"]


def test_labels_keep_the_whole_key():
    """Two overrides with the same last segment land in different run directories."""
    from qdffdt_bench.contract.registry import default_registry
    from qdffdt_bench.run.api import resolve

    toy = default_registry().suite("toy")
    _, a = resolve(toy, "stitch", "qdffdt", "smoke", ["train.lr=0.001"])
    _, b = resolve(toy, "stitch", "qdffdt", "smoke", ["value.lr=0.001"])
    assert a != b and "train.lr=0.001" in a and "value.lr=0.001" in b
    _, c = resolve(toy, "stitch", "qdffdt", "paper", {"train": {"lr": 0.001}}, alpha_fixed=0.5)
    assert c == "qdffdt_alpha=0.5_train.lr=0.001"


def test_a_run_directory_holds_one_spec(trained):
    """Re-running into a finished run's directory with another spec is an error, not a silent overwrite."""
    out, _ = trained
    d = next(out.glob("toy/stitch/*/seed0"))
    from qdffdt_bench.contract.registry import default_registry
    from qdffdt_bench.run.api import train_one
    from qdffdt_bench.util.errors import BenchError

    reg = default_registry()
    toy = reg.suite("toy")
    other = toy.spec("stitch", "qdffdt", "smoke", {"train": {"steps": 61}})
    held = json.loads((d / "spec.json").read_text())["train"]["steps"]
    with pytest.raises(BenchError, match=r"holds a run of a different spec .*use another --out or delete it") as exc:
        train_one(other, toy, reg, d, seed=0)
    assert "; differs in " in str(exc.value) and f"train.steps: {held} → 61" in str(exc.value)  # what changed


def test_metrics_go_to_csv_and_tensorboard(trained):
    """CSV mirrors of the JSONL logs always; TensorBoard event files with --logger tensorboard."""
    import csv

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out, _ = trained
    d = next(out.glob("toy/stitch/*/seed0"))
    rows = list(csv.DictReader((d / "metrics.csv").open()))
    assert [int(r["step"]) for r in rows] == [r["step"] for r in RunDir(d).read("metrics.jsonl")]
    assert {"bc_loss", "critic_loss", "q_mean"} <= set(rows[0])
    value = list(csv.DictReader((d / "value.csv").open()))
    assert {r["stage"] for r in value} == {"v", "alpha"} and value[-1]["step"] == "20"
    (events,) = (d / "tb").glob("events.out.tfevents.*")
    acc = EventAccumulator(str(events.parent))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"train/bc_loss", "train/critic_loss", "value/v_loss", "value/alpha_loss", "eval/score"} <= tags
    assert [e.step for e in acc.Scalars("eval/score")] == [30, 60]


def test_report_draws_loss_curves(trained):
    out, _ = trained
    res = CliRunner().invoke(app, ["report", str(out)])
    assert res.exit_code == 0, res.output
    assert (out / "losses_toy_stitch.png").stat().st_size > 1000 and "losses_toy_stitch.png" in res.output


def test_fig7_view_of_a_trained_run(trained):
    """report --layout fig7: per run with a learned α̂, α̂ against the RTG around fixed states (a PNG) and
    its statistics; α̂'s mean over the dataset's states is the one the run's summary recorded."""
    out, summaries = trained
    res = CliRunner().invoke(app, ["report", str(out), "--layout", "fig7", "--out", str(out / "fig7")])
    assert res.exit_code == 0, res.output
    import csv

    rows = list(csv.DictReader((out / "fig7" / "fig7.csv").open()))
    assert len(rows) == 1 and rows[0]["suite"] == "toy" and rows[0]["seed"] == "0"
    assert abs(float(rows[0]["α̂ mean"]) - summaries[0]["alpha_hat"]["mean"]) < 1e-3
    quartiles = [float(a) for a in rows[0]["α̂ by R̂ − V quartile (low → high)"].split(" / ")]
    assert len(quartiles) == 4 and all(0.3 <= a <= 1.0 for a in quartiles)  # α̂ ∈ [α_min, 1]
    for key in ("Spearman(α̂, RTG std)", "Spearman(α̂, R̂ − V)", "Spearman(α̂, R̂ − V), states"):
        value = float(rows[0][key])
        # a rank correlation, or NaN when α̂ is one value over the anchors (then its std is 0)
        assert -1.0 <= value <= 1.0 or (value != value and float(rows[0]["α̂ std"]) == 0)
    assert (out / "fig7" / rows[0]["figure"]).read_bytes()[:4] == b"\x89PNG"
