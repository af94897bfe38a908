"""A third-party plugin package, installed into this venv, is found and run through the CLI."""

import os
import subprocess
import sys

import pytest

from conftest import REPO

PLUGIN = REPO / "examples" / "corridor_plugin"


@pytest.fixture
def installed_corridor():
    pip = [sys.executable, "-m", "pip", "-q"]
    subprocess.run(pip + ["install", "--no-deps", "--no-build-isolation", str(PLUGIN)], check=True,
                   capture_output=True)
    yield
    subprocess.run(pip + ["uninstall", "-y", "qdffdt-corridor"], check=True, capture_output=True)


def test_out_of_tree_plugin_runs_through_cli(installed_corridor, tmp_path):
    env = dict(os.environ, MINARI_DATASETS_PATH=str(tmp_path / "store"), OMP_NUM_THREADS="1")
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
