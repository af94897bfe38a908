"""A non-editable install works from any directory: the project built as a wheel, installed into a fresh
venv, runs the README's main command outside the source tree (each plugin's spec, sweeps and behaviour files are
its package data, installed with it)."""

import os
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

from conftest import REPO

README_MAIN = ["run", "--suite", "toy", "--task", "stitch", "--variant", "qdffdt", "--preset", "smoke"]


def test_wheel_in_a_fresh_venv_runs_the_main_command(tmp_path):
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", str(wheels),
                    str(REPO)], check=True, capture_output=True)
    (wheel,) = wheels.glob("qdffdt_bench-*.whl")
    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=True)
    py = env_dir / "bin" / "python"
    subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", str(wheel)], check=True, capture_output=True)
    # The dependencies (torch, gymnasium, ...) come from this test's environment, appended after the fresh
    # venv's own site-packages, so the project itself can only be the wheel's copy.
    site = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          check=True, capture_output=True, text=True).stdout.strip()
    with open(os.path.join(site, "_deps.pth"), "w") as f:
        f.write(sysconfig.get_paths()["purelib"] + "\n")

    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("QDFFDT_BENCH_HOME", "PYTHONPATH")}
    env.update(MINARI_DATASETS_PATH=str(tmp_path / "store"), OMP_NUM_THREADS="1")
    where = subprocess.run([str(py), "-c", "import qdffdt_bench, qdffdt_toy.suite as t; print(qdffdt_bench.__file__, "
                            "t.__file__, t.ToySuite.spec_path)"],
                           cwd=work, env=env, check=True, capture_output=True, text=True).stdout.split()
    assert all(p.startswith(str(env_dir)) for p in where), where  # code and specs from the install, not the repo

    cli = str(env_dir / "bin" / "qdffdt-bench")
    res = subprocess.run([cli, *README_MAIN], cwd=work, env=env, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert "success rate %" in res.stdout
    assert (work / "runs" / "toy" / "stitch" / "qdffdt_preset=smoke" / "seed0" / "summary.json").exists()
    # every suite's spec and sweeps and the MuJoCo behaviour files came with the wheel, inside its packages
    res = subprocess.run([cli, "suites"], cwd=work, env=env, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    for suite in ("toy", "maze2d", "mujoco", "atari"):
        assert suite in res.stdout
    assert "fig4 (maze2d+mujoco)" in res.stdout  # the plugins' sweep files, by name
    assert (Path(site) / "qdffdt_mujoco" / "behavior" / "mujoco" / "hopper" / "manifest.json").exists()
    assert (Path(site) / "qdffdt_bench" / "paper" / "table2.csv").exists()
