"""Each domain's simulator is an extra (pyproject: ``[mujoco]``, ``[maze]``, ``[kitchen]``, ``[adroit]``,
``[atari]``): without them the toy runs, and every other suite is listed and says in one line what is missing and
how to install it (``registry.requires``). The CLI runs here in a subprocess whose import system refuses the
simulators' modules as an environment without those extras would (they are installed in this venv)."""

from __future__ import annotations

import os
import subprocess
import sys

BLOCKED = ("mujoco", "gymnasium_robotics", "ale_py", "cv2", "imageio", "imageio_ffmpeg")
# Refuse the modules at import time, as an interpreter without them would (find_spec raises, import fails).
PRELUDE = f"""
import importlib.abc, sys
class _NotInstalled(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {BLOCKED!r}:
            raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
        return None
sys.meta_path.insert(0, _NotInstalled())
from qdffdt_bench.cli import main
sys.argv = ["qdffdt-bench", *sys.argv[1:]]
main()
"""


def cli(tmp_path, *args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, MINARI_DATASETS_PATH=str(tmp_path / "store"), OMP_NUM_THREADS="1", COLUMNS="250")
    return subprocess.run([sys.executable, "-c", PRELUDE, *args], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=600)


def test_without_the_simulators_the_toy_runs_and_the_other_suites_say_which_extra(tmp_path):
    res = cli(tmp_path, "run", "--suite", "toy", "--task", "stitch", "--variant", "dt", "--preset", "smoke",
              "--set", "train.steps=20", "--set", "train.eval_every=20", "--set", "eval.episodes=2")
    assert res.returncode == 0, res.stderr[-2000:]
    assert (tmp_path / "runs" / "toy" / "stitch").is_dir()
    # without the video extra, `evaluate --video` is one line saying which, not imageio's traceback (issue 47)
    (run,) = (tmp_path / "runs" / "toy" / "stitch").glob("*/seed0")
    res = cli(tmp_path, "evaluate", str(run), "--episodes", "1", "--video", str(tmp_path / "videos"))
    errors = [line for line in res.stderr.splitlines() if line.startswith("error:")]
    assert res.returncode == 2 and len(errors) == 1 and "Traceback" not in res.stderr, res.stderr[-2000:]
    assert "--video needs the video extra" in errors[0] and "pip install -e '.[video]'" in errors[0]

    res = cli(tmp_path, "suites")
    assert res.returncode == 0, res.stderr[-2000:]
    listed = res.stdout
    assert "stitch-paper" in listed  # the toy's tasks
    for plugin, extra in (("mujoco", "mujoco"), ("maze2d", "maze"), ("antmaze", "maze"), ("kitchen", "kitchen"),
                          ("adroit", "adroit"), ("atari", "atari")):
        assert f"plugin '{plugin}' needs" in listed and f'qdffdt-bench[{extra}]' in listed, (plugin, listed)

    res = cli(tmp_path, "run", "--suite", "mujoco", "--task", "hopper-medium-replay", "--preset", "smoke")
    assert res.returncode != 0
    err = res.stderr.strip().splitlines()
    assert len(err) == 1 and "plugin 'mujoco' needs mujoco, not installed here" in err[0] \
        and 'pip install "qdffdt-bench[mujoco]"' in err[0], res.stderr
    assert not (tmp_path / "runs" / "mujoco").exists()

    res = cli(tmp_path, "mujoco", "behavior", "train", "--env", "hopper")  # the plugin's own commands
    assert res.returncode != 0 and "plugin 'mujoco' needs mujoco" in res.stderr, res.stderr

    # a study over two plugins whose simulators are missing is refused whole, naming both, never run in part
    assert "fig4 (maze2d (unavailable)+mujoco (unavailable))" in listed
    res = cli(tmp_path, "sweep", "fig4", "--out", str(tmp_path / "fig4"))
    err = res.stderr.strip().splitlines()
    assert res.returncode != 0 and len(err) == 1 and "plugin 'maze2d' needs" in err[0] \
        and "plugin 'mujoco' needs" in err[0], res.stderr
    assert not (tmp_path / "fig4").exists()


def test_without_the_simulators_report_still_lays_out_every_suites_runs(tmp_path):
    """A run tree is data: reading it needs no simulator. MuJoCo's suite imports without MuJoCo, so its runs keep
    the paper's names (hopper-m-r); Kitchen's cannot (its module imports MuJoCo), so its runs lay out under the
    defaults (kitchen-mixed, no domain) instead of failing the report."""
    import csv
    import json

    for suite, task in (("mujoco", "hopper-medium-replay"), ("kitchen", "mixed")):
        for seed, score in ((0, 40.0), (1, 60.0)):
            d = tmp_path / "runs" / suite / task / "qdffdt" / f"seed{seed}"
            d.mkdir(parents=True)
            (d / "summary.json").write_text(json.dumps({
                "suite": suite, "task": task, "variant": "qdffdt", "label": "qdffdt", "seed": seed,
                "final_score": score, "best_score_during_training": score, "data_score_mean": 10.0, "behavior": {},
                "steps": 100, "episodes": 10, "stand_in": True, "metric": "normalized"}))
            (d / "eval.jsonl").write_text(json.dumps({"step": 100, "score_mean": score}) + "\n")
    res = cli(tmp_path, "report", str(tmp_path / "runs"), "--layout", "table2", "--out", str(tmp_path / "t"))
    assert res.returncode == 0, res.stderr[-2000:]
    ours = {r["dataset"]: r for r in csv.DictReader((tmp_path / "t" / "table2.csv").open()) if r["source"] == "ours"}
    assert ours["hopper-m-r"]["final score"] == "50.0 ± 14.1" and ours["hopper-m-r"]["domain"] == "Gym"
    assert ours["kitchen-mixed"]["final score"] == "50.0 ± 14.1"
