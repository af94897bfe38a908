"""Shared fixtures. Tests use 1 torch thread (2-thread jobs side by side are ~4× slower here) and a
private Minari store, always: neither ~/.minari nor a $MINARI_DATASETS_PATH the user has set is touched."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

_STORE = tempfile.mkdtemp(prefix="qdffdt-minari-")
os.environ["MINARI_DATASETS_PATH"] = _STORE  # not setdefault: a user's own store stays untouched
os.environ.setdefault("OMP_NUM_THREADS", "1")

import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def registry():
    from qdffdt_bench.registry import default_registry

    return default_registry()


@pytest.fixture(scope="session")
def toy(registry):
    return registry.suite("toy")


@pytest.fixture(scope="session")
def fake_registry():
    """A fresh registry holding only the core tests' own suite (tests/fake), registered as a plugin."""
    import fake
    from qdffdt_bench.registry import Registry

    reg = Registry()
    reg.register_plugin("fake", fake.register, "tests/fake")
    return reg


@pytest.fixture(scope="session")
def fake(fake_registry):
    return fake_registry.suite("fake")


@pytest.fixture
def bf16_anywhere(monkeypatch):
    """Let bf16 run on a CPU without native bf16 (the learner refuses it there, as a run would take hundreds of
    times longer): the bf16 tests check numerics, not speed, and stay small enough to run emulated (~30 s)."""
    from qdffdt_bench import precision

    monkeypatch.setattr(precision, "bf16_native", lambda device: True)


def make_spec(suite, task=None, variant="qdffdt", preset="smoke", sets=(), alpha_fixed=None):
    """Resolve a spec exactly as the CLI does (``sets`` as given to ``--set``); ``task`` defaults to the
    suite's first default task."""
    from qdffdt_bench.specs import parse_set

    return suite.spec(task or suite.default_tasks()[0], variant, preset, parse_set(list(sets)), alpha_fixed)


@pytest.fixture(scope="session")
def fake_dataset(fake):
    from qdffdt_bench.data.sources import load_dataset

    return load_dataset(make_spec(fake), fake)


def write_d4rl_hdf5(path, obs_dim: int, act_dim: int, n: int = 6):
    """A D4RL-format HDF5 file of one n-step episode of zeros (observations, actions, rewards, terminals,
    timeouts): enough to check how a suite reads (or refuses) a layout."""
    import h5py
    import numpy as np

    with h5py.File(path, "w") as f:
        f["observations"] = np.zeros((n, obs_dim), np.float32)
        f["actions"] = np.zeros((n, act_dim), np.float32)
        f["rewards"] = np.zeros(n, np.float32)
        f["terminals"] = np.zeros(n, bool)
        f["timeouts"] = np.arange(n) == n - 1
    return path
