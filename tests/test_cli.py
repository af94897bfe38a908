"""The Typer CLI, through its own test runner."""

import json

import pytest
from typer.testing import CliRunner

from conftest import REPO
from qdffdt_bench.cli import app

runner = CliRunner()
TOY = ["run", "--suite", "toy", "--task", "stitch"]
FAST = ["--set", "train.steps=60", "--set", "train.eval_every=30", "--set", "value.v_steps=20",
        "--set", "value.alpha_steps=20", "--set", "eval.episodes=20"]


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def test_run_prints_success_rate_writes_run_dir_and_skips_when_done(tmp_path):
    res = invoke(*TOY, "--variant", "qdffdt", "--preset", "smoke", "--out", tmp_path, *FAST)
    assert res.exit_code == 0, res.output
    assert "success rate %" in res.output and "toy/stitch" in res.output
    d = next(tmp_path.glob("toy/stitch/*/seed0"))
    for name in ("spec.json", "provenance.json", "metrics.jsonl", "eval.jsonl", "alpha_hist.json",
                 "alpha_hist.png", "checkpoint.pt", "summary.json"):
        assert (d / name).exists(), name
    prov = json.loads((d / "provenance.json").read_text())
    assert prov["dataset_id"] == "qdffdt/toy/stitch-v0" and prov["stand_in"] is True and prov["git_commit"]
    assert json.loads((d / "spec.json").read_text())["train"]["steps"] == 60
    again = invoke(*TOY, "--variant", "qdffdt", "--preset", "smoke", "--out", tmp_path, *FAST)
    assert again.exit_code == 0 and "already complete, skipping" in again.output

    rep = invoke("report", tmp_path)
    assert rep.exit_code == 0 and "| toy | stitch (local stand-in data) | qdffdt_" in rep.output
    assert (tmp_path / "report.csv").read_text().startswith("suite,task,variant")
    assert (tmp_path / "curves_toy_stitch.png").stat().st_size > 1000


def test_run_options_change_the_spec_and_the_run_label(tmp_path):
    res = invoke(*TOY, "--variant", "dffdt", "--preset", "smoke", "--out", tmp_path, *FAST,
                 "--alpha-fixed", "0.5", "--fusion", "cat", "--bellman", "1step", "--context", "2")
    assert res.exit_code == 0, res.output
    d = next(tmp_path.glob("toy/stitch/*/seed0"))
    spec = json.loads((d / "spec.json").read_text())
    assert spec["variant"]["alpha"] == "fixed" and spec["variant"]["alpha_fixed"] == 0.5
    assert spec["model"]["fusion"] == "cat" and spec["model"]["context_len"] == 2
    assert spec["train"]["bellman"] == "1step"
    assert "alpha=0.5" in d.parent.name and "fusion=cat" in d.parent.name


@pytest.mark.parametrize("args,message", [
    (["run", "--suite", "toi"], "unknown suite 'toi'. Did you mean: toy"),
    (["run", "--suite", "toy", "--variant", "qdfdt"], "unknown variant 'qdfdt'. Did you mean: qdffdt"),
    (["run", "--suite", "toy", "--task", "stich"], "Did you mean: stitch"),
    (["run", "--suite", "toy", "--preset", "smok"], "Did you mean: smoke"),
    (["run", "--suite", "toy", "--set", "train.batch_size=0"],
     "train.batch_size: Input should be greater than 0 (got 0)"),
    (["run", "--suite", "toy", "--device", "tpu"], "--device: expected cpu, cuda or auto"),
])
def test_bad_input_exits_2_with_one_line(args, message):
    res = invoke(*args)
    assert res.exit_code == 2
    assert message in res.output
    assert len([line for line in res.output.splitlines() if line.startswith("error:")]) == 1


def test_suites_lists_tasks_and_dataset_status():
    res = invoke("suites")
    assert res.exit_code == 0 and "stitch" in res.output and "stitch-pixels" in res.output


def test_spec_show_and_validate(tmp_path):
    res = invoke("spec", "show", "--suite", "toy", "--task", "stitch", "--variant", "ssdt", "--preset", "smoke")
    assert res.exit_code == 0
    spec = json.loads(res.stdout)
    assert spec["variant"]["name"] == "ssdt" and spec["model"]["context_len"] == 1 and spec["train"]["steps"] == 300

    assert invoke("spec", "validate", REPO / "specs" / "toy.toml").exit_code == 0
    bad = tmp_path / "toy.toml"
    bad.write_text((REPO / "specs" / "toy.toml").read_text().replace("sigma = 0.7", "sigma = 1.5"))
    res = invoke("spec", "validate", bad)
    assert res.exit_code == 2
    assert res.output.strip().splitlines() == [f"{bad}: defaults.value.sigma: Input should be less than 1 (got 1.5)"]


def test_collect_writes_once(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    res = invoke("collect", "--suite", "toy", "--task", "stitch")
    assert res.exit_code == 0 and "written to" in res.output
    assert invoke("collect", "--suite", "toy", "--task", "stitch").output.count("already in the local store") == 1
    assert "minari" in invoke("suites").output


def test_missing_dataset_without_collection_fails_with_how_to(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "empty"))
    res = invoke("run", "--suite", "toy", "--task", "stitch", "--no-collect", "--out", tmp_path)
    assert res.exit_code == 2
    assert "qdffdt-bench collect --suite toy --task stitch" in res.output


def test_progress_lines_when_output_is_not_a_terminal(tmp_path, monkeypatch):
    """Redirected output (CliRunner's is not a TTY) gets plain progress lines instead of rich bars, and the
    run says where its results and its dataset went."""
    monkeypatch.setenv("QDFFDT_BENCH_PROGRESS_EVERY", "0")  # a line at every update
    res = invoke(*TOY, "--variant", "qdffdt", "--preset", "smoke", "--out", tmp_path, *FAST, "--seeds", "2")
    assert res.exit_code == 0, res.output
    lines = res.output.splitlines()
    assert any(line.startswith("toy/stitch qdffdt seed0 train  60/60  score") for line in lines)
    assert any(line.startswith("toy/stitch qdffdt seed1 v  20/20  loss") for line in lines)
    assert any("train  30/60" in line and "ETA 0:" in line for line in lines)
    assert any(line.startswith("toy qdffdt: runs  1/2") and "ETA" in line for line in lines)  # across runs
    d = next(tmp_path.glob("toy/stitch/*/seed0"))
    assert f"run directory: {d}" in lines and f"  results in {d}" in lines
    assert any(line.startswith("dataset qdffdt/toy/stitch-v0: ") for line in lines)
    assert "  data score 0.0; behaviour policy —" in lines
    assert not any("\x1b[" in line for line in lines)  # no terminal control codes


def test_third_party_notices_are_silenced():
    import subprocess
    import sys

    res = subprocess.run([sys.executable, "-m", "qdffdt_bench.cli", "suites"], capture_output=True, text=True)
    assert res.returncode == 0 and "maze2d" in res.stdout
    assert "AdroitHand" not in res.stderr  # gymnasium-robotics' import-time notice
