"""Committed MuJoCo behaviour policies load without stable-baselines3 and reproduce their recorded scores."""

import json

import pytest

from conftest import REPO

pytestmark = pytest.mark.mujoco

POLICIES = sorted((REPO / "behavior" / "mujoco").glob("*/policy_*.pt"))


def recorded(path):
    manifest = json.loads((path.parent / "manifest.json").read_text())
    steps = int(path.stem.split("_")[1])
    return manifest, next(c for c in manifest["checkpoints"] if c["steps"] == steps)


@pytest.mark.parametrize("path", POLICIES, ids=[f"{p.parent.name}-{p.stem}" for p in POLICIES])
def test_policy_reaches_its_recorded_score(path):
    from qdffdt_mujoco.behavior import evaluate_policy
    from qdffdt_mujoco.policy import SACActor

    manifest, entry = recorded(path)
    actor = SACActor.load(path)
    # the manifest's score: 10 deterministic episodes, reset seeds 10000..10009 (behavior.py)
    score = evaluate_policy(lambda o: actor.act(o, deterministic=True), manifest["env"], 10, 10_000)
    assert score == pytest.approx(entry["score"], rel=0.02, abs=5.0)


def test_manifests_state_they_are_stand_ins():
    manifests = sorted((REPO / "behavior" / "mujoco").glob("*/manifest.json"))
    for m in manifests:
        data = json.loads(m.read_text())
        assert "stand-ins" in data["note"] and data["command"] and data["checkpoints"]
