"""A third-party plugin package, built as a wheel and pip-installed (into a directory of its own), is found and run
through the CLI: it needs no file outside its own package."""

import os
import shutil
import subprocess
import sys

import pytest

from conftest import REPO

PLUGIN = REPO / "examples" / "corridor_plugin"


@pytest.fixture
def installed_corridor(tmp_path):
    """The plugin pip-installed into a directory of its own (its entry point with it), seen only by the
    subprocesses given it on PYTHONPATH: the shared venv is never changed, so tests running beside this one
    (pytest-xdist) never see a corridor suite appear and vanish."""
    site, wheels, src = tmp_path / "site", tmp_path / "wheels", tmp_path / "src"
    # built from a copy: setuptools writes build/ and *.egg-info into the tree it builds, never into the repository
    shutil.copytree(PLUGIN, src, ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    subprocess.run([sys.executable, "-m", "pip", "-q", "wheel", "--no-deps", "--no-build-isolation", "-w", str(wheels),
                    str(src)], check=True, capture_output=True)
    (wheel,) = wheels.glob("qdffdt_corridor-*.whl")  # built as a third party would publish it
    subprocess.run([sys.executable, "-m", "pip", "-q", "install", "--no-deps", "--target", str(site), str(wheel)],
                   check=True, capture_output=True)
    assert (site / "qdffdt_corridor" / "corridor.toml").is_file()  # its spec is its own package data
    return site


def test_out_of_tree_plugin_runs_through_cli(installed_corridor, tmp_path):
    path = os.pathsep.join(p for p in (str(installed_corridor), os.environ.get("PYTHONPATH")) if p)
    env = dict(os.environ, MINARI_DATASETS_PATH=str(tmp_path / "store"), OMP_NUM_THREADS="1", PYTHONPATH=path)
    cli = [sys.executable, "-m", "qdffdt_bench.cli"]
    out = subprocess.run(cli + ["suites"], env=env, capture_output=True, text=True, check=True).stdout
    assert "corridor" in out and "walk" in out
    res = subprocess.run(cli + ["run", "--suite", "corridor", "--variant", "qdffdt", "--preset", "smoke",
                                "--out", str(tmp_path / "runs")], env=env, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert "corridor/walk" in res.stdout and "normalized score" in res.stdout
    assert (tmp_path / "runs" / "corridor" / "walk" / "qdffdt_preset=smoke" / "seed0" / "summary.json").exists()


def test_corridor_passes_the_conformance_checker(monkeypatch):
    """qdffdt_bench.testing.check_suite on the example as its author would run it, uninstalled: its directory on
    sys.path (docs/plugins.md, step one)."""
    monkeypatch.syspath_prepend(str(PLUGIN))
    from qdffdt_bench.testing import check_suite
    from qdffdt_corridor.suite import CorridorSuite

    check_suite(CorridorSuite())
