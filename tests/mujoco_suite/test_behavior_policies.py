"""Committed MuJoCo behaviour policies load without stable-baselines3 and reproduce their recorded scores."""

import json

import numpy as np
import pytest

from conftest import REPO

pytestmark = pytest.mark.mujoco

POLICIES = sorted((REPO / "plugins" / "qdffdt_mujoco" / "behavior" / "mujoco").glob("*/policy_*.pt"))


def recorded(path):
    manifest = json.loads((path.parent / "manifest.json").read_text())
    steps = int(path.stem.split("_")[1])
    return manifest, next(c for c in manifest["checkpoints"] if c["steps"] == steps)


@pytest.mark.parametrize("path", POLICIES, ids=[f"{p.parent.name}-{p.stem}" for p in POLICIES])
def test_policy_reaches_its_recorded_score(path):
    """The manifest's score: 10 deterministic episodes, reset seeds 10000..10009 (behavior.py), recorded on the
    machine that trained the policy. There it reproduces to the digit. On another CPU the matmul kernels round
    differently and the chaotic walkers take other paths (an AVX2 AMD EPYC against the recording AMX Xeon:
    hopper still exact, halfcheetah and walker2d up to 9.7 % off, 2.2 standard errors of the difference at most),
    so the recorded mean counts as one draw of a 10-episode mean: the tolerance is 4 standard errors of the
    difference of two such means (the spread measured here), at least 2 %. The loader itself is checked
    exactly against SB3 in test_behavior_training."""
    from qdffdt_mujoco.behavior import episode_returns
    from qdffdt_mujoco.policy import SACActor

    manifest, entry = recorded(path)
    actor = SACActor.load(path)
    returns = episode_returns(lambda o: actor.act(o, deterministic=True), manifest["env"], 10, 10_000)
    se_diff = np.std(returns, ddof=1) / np.sqrt(len(returns)) * np.sqrt(2)
    assert np.mean(returns) == pytest.approx(entry["score"], rel=0.02, abs=max(5.0, 4 * se_diff))


def test_manifests_state_they_are_stand_ins():
    manifests = sorted((REPO / "plugins" / "qdffdt_mujoco" / "behavior" / "mujoco").glob("*/manifest.json"))
    for m in manifests:
        data = json.loads(m.read_text())
        assert "stand-ins" in data["note"] and data["command"] and data["checkpoints"]
