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
    assert rep.exit_code == 0, rep.output
    assert "| toy | stitch (local stand-in data) | QDFFDT (" in (tmp_path / "report.md").read_text()
    assert (tmp_path / "report.csv").read_text().startswith("suite,task,variant")
    assert "\ntoy,stitch,qdffdt_" in (tmp_path / "report.csv").read_text()  # the CSV keeps the run label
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
    (["run", "--suite", "antmaze", "--task", "umze"], "error: suite 'antmaze' has no task 'umze'. Did you mean: umaze? "
                                                      "Known: large-diverse"),
    (["run", "--suite", "toy", "--preset", "smok"], "suite 'toy' has no preset 'smok'. Did you mean: smoke?"),
    (["run", "--suite", "toy", "--set", "train.stepz=10"],
     "command line.train.stepz: Extra inputs are not permitted (got 10). Did you mean: train.steps?"),
    (["run", "--suite", "toy", "--set", "trian.steps=10"], "Did you mean: train?"),
    (["run", "--suite", "toy", "--set", "options.observatoin=onehot"], "Did you mean: options.observation?"),
])
def test_bad_input_exits_2_with_one_line(args, message):
    res = invoke(*args)
    assert res.exit_code == 2
    assert message in res.output
    assert len([line for line in res.output.splitlines() if line.startswith("error:")]) == 1


def test_suites_lists_tasks_and_dataset_status():
    res = invoke("suites")
    assert res.exit_code == 0 and "stitch" in res.output and "stitch-pixels" in res.output


@pytest.mark.parametrize("terminal", [None, 60, 250])
def test_suites_never_cuts_a_name(monkeypatch, registry, terminal):
    """Piped (None), or on a terminal of 60 or 250 columns: every task and dataset id of every suite is printed
    whole (rich's table cut them to "medium-diver…" at 80 columns); the table only where it fits."""
    import re

    from rich.console import Console

    from qdffdt_bench import cli

    monkeypatch.setenv("COLUMNS", "60")
    if terminal is not None:
        monkeypatch.setattr(cli, "console", Console(force_terminal=True, width=terminal))
    res = runner.invoke(app, ["suites"], env={"COLUMNS": "60"})
    assert res.exit_code == 0, res.output
    assert "…" not in res.output
    assert ("┏" in res.output) == (terminal == 250)
    names = [n for s in registry.suites.names() for t in registry.suite(s).tasks()
             for n in (t, registry.suite(s).spec(t).data.dataset_id)]
    assert len(names) > 20
    for n in names:
        assert re.search(rf"(?<![\w/-]){re.escape(n)}(?![\w/-])", res.output), n
    if terminal is None:  # piped: one line per task, for grep
        assert any(line.split()[:2] == ["umaze-diverse", "qdffdt/antmaze/umaze-diverse-v0"]
                   for line in res.output.splitlines())


def test_spec_show_and_validate(tmp_path):
    res = invoke("spec", "show", "--suite", "toy", "--task", "stitch", "--variant", "ssdt", "--preset", "smoke")
    assert res.exit_code == 0
    spec = json.loads(res.stdout)
    assert spec["variant"]["name"] == "ssdt" and spec["model"]["context_len"] == 1 and spec["train"]["steps"] == 1000

    assert invoke("spec", "validate", REPO / "plugins" / "qdffdt_toy" / "toy.toml").exit_code == 0
    bad = tmp_path / "toy.toml"
    bad.write_text((REPO / "plugins" / "qdffdt_toy" / "toy.toml").read_text()
                   .replace("[defaults.value]\n", "[defaults.value]\nsigma = 1.5\n"))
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
    # a phase's last line once: the final update's line is not printed again when the phase ends
    assert len([line for line in lines if line.startswith("toy qdffdt: runs  2/2")]) == 1
    assert len([line for line in lines if line.startswith("toy/stitch qdffdt seed1 train  60/60")]) == 2  # 2 evals
    d = next(tmp_path.glob("toy/stitch/*/seed0"))
    assert f"run directory: {d}" in lines and f"  results in {d}" in lines
    assert any(line.startswith("dataset qdffdt/toy/stitch-v0: ") for line in lines)
    assert "  data score 0.0; our behaviour controller —" in lines
    assert not any("\x1b[" in line for line in lines)  # no terminal control codes


# summary.json shapes the suites write (api.train_one), each with the lines `run` must print for it (summary.json
# is written with sorted keys, so related controllers come in name order)
SUMMARY_SHAPES = [
    ({"metric": "normalized", "final_score": 71.3, "best_score_during_training": 80.0, "best_step": 30,
      "data_score_mean": 12.5, "behavior": {"behavior": 41.0, "planner_to_goal": 90.0}},  # maze2d, antmaze
     ["normalized score 71.3 (best during training 80.0 at step 30)",
      "  data score 12.5; our behaviour controller 41.0 (planner_to_goal 90.0)"]),
    ({"metric": "success", "final_score": 50.0, "best_score_during_training": 60.0, "best_step": 60,
      "final_success_rate": 0.5, "data_score_mean": 0.0, "behavior": {"behavior": 100.0}},  # toy-like, one policy
     ["success rate 50.0 % (best during training 60.0 % at step 60)",
      "  data score 0.0; our behaviour controller 100.0"]),
    ({"metric": "normalized", "final_score": 20.0, "best_score_during_training": 25.0, "best_step": 30,
      "data_score_mean": 48.0,  # pen-cloned: the data mix two policies, so no behaviour score of its own
      "behavior": {"demonstrator": 2900.5, "bc": None, "bc_noisy": 30.0, "behavior": None}},
     ["normalized score 20.0 (best during training 25.0 at step 30)",
      "  data score 48.0; our behaviour controller — (bc —, bc_noisy 30.0, demonstrator 2900.5)"]),
    ({"metric": "normalized", "final_score": 5.0, "best_score_during_training": 5.0, "best_step": 60,
      "data_score_mean": None, "behavior": {"demonstrator_to_targets": 75.0}},  # no data score; kitchen's naming
     ["normalized score 5.0 (best during training 5.0 at step 60)",
      "  data score —; our behaviour controller demonstrator_to_targets 75.0"]),
    ({"metric": "normalized", "final_score": 40.0, "best_score_during_training": 55.0, "best_step": 30,
      "data_score_mean": 10.0, "behavior": {},  # a variant without Q: one evaluation per target
      "final_per_target": [{"target": 0.8, "score_mean": 40.0, "return_mean": 1.0},
                           {"target": 1.2, "score_mean": 33.3, "return_mean": 0.9}]},
     ["normalized score 40.0 (best during training 55.0 at step 30)", "  per target: 0.8 → 40.0, 1.2 → 33.3",
      "  data score 10.0; our behaviour controller —"]),
    ({"metric": None, "final_score": None, "best_score_during_training": None, "best_step": None,
      "data_score_mean": None, "behavior": None},  # nothing known at all
     ["score — (best during training —)", "  data score —; our behaviour controller —"]),
]


def test_run_prints_every_summary_shape(tmp_path, toy):
    """Finished runs are skipped and their summary.json printed: one run directory per seed, each holding one
    shape; every shape prints its lines, and none ends in a traceback (pen-cloned's None behaviour score)."""
    from qdffdt_bench.run.api import resolve
    from qdffdt_bench.store.runs import RunDir, run_dir
    from qdffdt_bench.util.files import make_dir

    _, label = resolve(toy, "stitch", "qdffdt", "smoke")
    dirs = []
    for seed, (shape, _) in enumerate(SUMMARY_SHAPES):
        d = make_dir(run_dir(tmp_path, "toy", "stitch", label, seed))
        RunDir(d).write_summary({"suite": "toy", "task": "stitch", "variant": "qdffdt", "label": label, "seed": seed,
                                  **shape})
        dirs.append(d)
    res = invoke(*TOY, "--preset", "smoke", "--seeds", len(SUMMARY_SHAPES), "--out", tmp_path)
    assert res.exit_code == 0, res.output
    lines = res.output.splitlines()
    for seed, (_, expected) in enumerate(SUMMARY_SHAPES):
        at = lines.index(f"  results in {dirs[seed]}")
        head = next(i for i in range(at, -1, -1) if lines[i].startswith(f"toy/stitch {label} seed {seed}: "))
        assert lines[head:at] == [f"toy/stitch {label} seed {seed}: {expected[0]}", *expected[1:]]
    assert "behavior 100.0" not in res.output  # the key "behavior" is the behaviour policy itself: said once


def test_metrics_keep_full_precision_and_provenance_says_why_steps_differ(tmp_path, monkeypatch, toy):
    """value.jsonl, metrics.jsonl and their CSVs store losses as computed (7.1e-07 was stored as 1e-06: a flat
    α-loss plot); a suite's postprocess that drops steps (AntMaze's goal segments) is named in provenance.json
    beside dataset_steps."""
    from qdffdt_bench.algo.learner import Learner
    from qdffdt_bench.store.runs import read_jsonl

    tiny = 7.1e-07
    update_alpha, update, postprocess = Learner.update_alpha, Learner.update, type(toy).postprocess
    monkeypatch.setattr(Learner, "update_alpha", lambda self, batch: (update_alpha(self, batch), tiny)[1])
    monkeypatch.setattr(Learner, "update", lambda self, batch, **kw: {**update(self, batch, **kw), "tiny": tiny})

    def drop_first(self, spec, dataset):
        """Drop the first episode. Then the toy's own checks."""
        dataset = postprocess(self, spec, dataset)
        dataset.trajectories = dataset.trajectories[1:]
        return dataset

    monkeypatch.setattr(type(toy), "postprocess", drop_first)
    res = invoke(*TOY, "--variant", "qdffdt", "--preset", "smoke", "--out", tmp_path, *FAST)
    assert res.exit_code == 0, res.output
    d = next(tmp_path.glob("toy/stitch/*/seed0"))
    alpha = [r["loss"] for r in read_jsonl(d / "value.jsonl") if r["stage"] == "alpha"]
    assert alpha and all(x == tiny for x in alpha)
    rows = read_jsonl(d / "metrics.jsonl")
    assert rows and [r["tiny"] for r in rows] == [tiny] * len(rows)
    assert str(tiny) in (d / "value.csv").read_text() and str(tiny) in (d / "metrics.csv").read_text()
    prov = json.loads((d / "provenance.json").read_text())
    stored = prov["dataset_steps_stored"]
    assert prov["dataset_steps"] < stored
    assert prov["dataset_steps_note"] == (f"dataset_steps counts the transitions training uses: "
                                          f"{prov['dataset_steps']} of the {stored} the dataset stores, after "
                                          "suite 'toy''s postprocess: Drop the first episode")


def test_third_party_notices_are_silenced():
    import subprocess
    import sys

    res = subprocess.run([sys.executable, "-m", "qdffdt_bench.cli", "suites"], capture_output=True, text=True)
    assert res.returncode == 0 and "maze2d" in res.stdout
    assert "AdroitHand" not in res.stderr  # gymnasium-robotics' import-time notice
