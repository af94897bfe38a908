"""Shared fixtures. Tests use 1 torch thread (2-thread jobs side by side are ~4× slower here) and a
private Minari store, always: neither ~/.minari nor a $MINARI_DATASETS_PATH the user has set is touched."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from pathlib import Path

_STORE = tempfile.mkdtemp(prefix="qdffdt-minari-")
atexit.register(shutil.rmtree, _STORE, ignore_errors=True)  # each pytest process's store goes with it
os.environ["MINARI_DATASETS_PATH"] = _STORE  # not setdefault: a user's own store stays untouched
os.environ.setdefault("OMP_NUM_THREADS", "1")

import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)

REPO = Path(__file__).resolve().parents[1]
# Each suite's test directory and the plugin whose extra it needs: `nox -s "domain(d)"` installs only its domain's
# extra, so the other suites' modules (which import their simulators) are not collected there. With every extra
# installed (`nox -s tests`, CI) nothing is left out.
SUITE_TEST_DIRS = {"maze2d": "maze2d", "antmaze": "antmaze", "mujoco_suite": "mujoco", "kitchen": "kitchen",
                   "adroit": "adroit", "atari": "atari"}


def pytest_ignore_collect(collection_path: Path, config) -> bool | None:
    rel = collection_path.relative_to(REPO / "tests").parts if collection_path.is_relative_to(REPO / "tests") else ()
    if rel and rel[0] in SUITE_TEST_DIRS:
        from qdffdt_bench.contract.registry import default_registry

        return True if default_registry().missing(SUITE_TEST_DIRS[rel[0]]) else None
    return None


@pytest.fixture(scope="session")
def registry():
    from qdffdt_bench.contract.registry import default_registry

    return default_registry()


@pytest.fixture(scope="session")
def toy(registry):
    return registry.suite("toy")


@pytest.fixture(scope="session")
def fake_registry():
    """A fresh registry holding only the core tests' own suite (tests/fake), registered as a plugin."""
    import fake
    from qdffdt_bench.contract.registry import Registry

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
    from qdffdt_bench.util import precision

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


def write_minari_layout(dataset_id: str, env, *, episodes: int = 1, steps: int = 5, scale: float = 0.1,
                        reset_options: dict | None = None, **kwargs):
    """A tiny Minari dataset written with Minari's own API from ``episodes`` rollouts of ``steps`` random
    actions (× ``scale``) in ``env``: the layout of Minari's own datasets of that env (its spec, spaces and
    observation structure, dicts nested as the env gives them, the env's rewards), each episode ending in a
    truncation. ``kwargs`` go to ``minari.create_dataset_from_buffers`` (``eval_env``, ref scores, ...).
    Returns the rollouts' (observations, actions, rewards) per episode."""
    import minari
    import numpy as np
    from minari.data_collector import EpisodeBuffer

    def stack(xs):
        return {k: stack([x[k] for x in xs]) for k in xs[0]} if isinstance(xs[0], dict) else np.stack(xs)

    buffers, rollouts = [], []
    for ep in range(episodes):
        obs, _ = env.reset(seed=ep, options=reset_options)
        env.action_space.seed(ep)
        seq, acts, rews = [obs], [], []
        for _ in range(steps):
            a = env.action_space.sample() * scale
            obs, r, *_ = env.step(a)
            seq.append(obs)
            acts.append(a)
            rews.append(float(r))
        rollouts.append((stack(seq), np.stack(acts), np.asarray(rews)))
        buffers.append(EpisodeBuffer(id=ep, observations=rollouts[-1][0], actions=rollouts[-1][1], rewards=rews,
                                     terminations=[False] * steps, truncations=[False] * (steps - 1) + [True]))
    kw = {"algorithm_name": "random", "author": "test", "author_email": "t@e.st",
          "code_permalink": "https://example.org", **kwargs}
    minari.create_dataset_from_buffers(dataset_id, buffers, env=env, **kw)
    return rollouts
