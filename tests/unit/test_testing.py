"""qdffdt_bench.testing.check_suite: the core tests' fork suite passes it, and each deliberately broken copy of
it (a subclass with one defect) fails it with exactly one line naming that defect; several defects at once are
all named, each in its own line."""

from __future__ import annotations

import os
import re
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from fake import FakeSuite, ForkEnv
from qdffdt_bench.data.task_check import env_name
from qdffdt_bench.data.trajectories import Dataset, Trajectory
from qdffdt_bench.testing import SuiteCheckError, check_suite

SMALL = {"options.copies": 10}  # 20 episodes instead of 200: the data phase reads them twice


def test_the_fork_suite_passes_and_the_store_is_restored(tmp_path):
    before = os.environ.get("MINARI_DATASETS_PATH")
    seconds = check_suite(FakeSuite(), overrides=SMALL)
    assert set(seconds) == {"spec", "env", "data", "train"}
    assert os.environ.get("MINARI_DATASETS_PATH") == before
    # a store of the caller's keeps the tiny dataset (reused by the next check); the pixel task: uint8 frames, CNN
    check_suite(FakeSuite, "fork-pixels", store=tmp_path / "store", overrides={"options.copies": 3})
    assert (tmp_path / "store" / "qdffdt" / "fake" / "fork-pixels-v0").is_dir()
    assert os.environ.get("MINARI_DATASETS_PATH") == before


# ---------------------------------------------------------------- one defect each
class WiderEnv(FakeSuite):
    """The eval env has one more cell per branch than the collector's data."""

    def make_env(self, spec, render_mode=None):
        o = self.options(spec)
        return ForkEnv(o.branch_len + 1, o.reward_goal, o.observation)


class WideningPostprocess(FakeSuite):
    def postprocess(self, spec, dataset):
        trajs = [Trajectory(np.concatenate([t.observations, np.zeros((len(t.observations), 1), np.float32)], 1),
                            t.actions, t.rewards, t.terminated) for t in dataset.trajectories]
        return Dataset(trajs, dataset.discrete, dataset.action_dim, dataset.info)


class LyingActionSpace(FakeSuite):
    def env_spaces(self, spec):
        obs, _ = super().env_spaces(spec)
        return obs, gym.spaces.Discrete(3)


class InPlaceRewardUnits(FakeSuite):
    def reward_units(self, spec, reward):
        reward *= 2.0
        return reward


class ScalarRewardUnits(FakeSuite):
    def reward_units(self, spec, reward):
        return np.sum(reward)


class ForeignDeclared(FakeSuite):
    def declared_fields(self, spec, declared):
        return [("env_spec.id", env_name(declared["env_spec"]["id"]), "Elsewhere")]


class NoRenderMode(FakeSuite):
    def make_env(self, spec):
        return super().make_env(spec)


class Float64Observations(FakeSuite):
    def make_env(self, spec, render_mode=None):
        return gym.wrappers.TransformObservation(super().make_env(spec), lambda o: o.astype(np.float64),
                                                 gym.spaces.Box(0.0, 1.0, (7,), np.float32))


class RefusesItsOwnSpec(FakeSuite):
    def check(self, spec):
        return ["options.branch_len: 2 is too short (got 2)"]


class WrongSuccesses(FakeSuite):
    def episode_successes(self, spec, dataset):
        return np.array([True])


class OtherName(FakeSuite):
    name = "fork"


class BadSpecValue(FakeSuite):
    def __init__(self, path: Path) -> None:
        super().__init__()
        self.spec_path = path


class BrokenBehaviour(FakeSuite):
    def behavior_score(self, spec):
        raise RuntimeError("boom")


class RegistersItsEnvInInit(FakeSuite):
    """The env id is registered when the suite is built, so a worker that gets the suite unpickled cannot make it."""

    def __init__(self) -> None:
        super().__init__()
        gym.register("ForkOnlyHere-v0", entry_point=ForkEnv)

    def make_env(self, spec, render_mode=None):
        o = self.options(spec)
        return gym.make("ForkOnlyHere-v0", branch_len=o.branch_len, reward_goal=o.reward_goal,
                        observation=o.observation, disable_env_checker=True).unwrapped


def test_an_env_an_async_worker_cannot_make_is_one_line():
    """eval.vector = "async" sends (suite, spec) to fresh processes, where the suite's __init__ never ran."""
    with pytest.raises(SuiteCheckError) as info:
        check_suite(RegistersItsEnvInInit, train=False, overrides={**SMALL, "eval.vector": "async"})
    assert len(info.value.failures) == 1, info.value.failures
    assert re.search(r"^env: make_env\(spec\) in an async evaluation's worker .*: NameNotFound: Environment "
                     r"`ForkOnlyHere` doesn't exist", info.value.failures[0]), info.value.failures[0]


CASES = [
    (WiderEnv, r"^data: the collected dataset: observations \(7,\) per step \(after obs_transform\), but the env's "
               r"observation space is \(9,\)$"),
    (WideningPostprocess, r"^data: postprocess changes the observations from \(7,\) float32 per step to \(8,\) "
                          r"float32$"),
    (LyingActionSpace, r"^env: env_spaces\(spec\)'s action space Discrete\(3\) is not make_env\(spec\)'s "
                       r"Discrete\(2\)$"),
    (InPlaceRewardUnits, r"^data: reward_units\(spec, reward\) modifies reward in place"),
    (ScalarRewardUnits, r"^data: reward_units\(spec, reward\): shape \(\) for a trajectory's rewards of shape \(3,\)"),
    (ForeignDeclared, r"^declared: the suite's own collected dataset declares env_spec.id = 'Fork', but task fake/fork "
                      r"evaluates 'Elsewhere'"),
    (NoRenderMode, r"^env: make_env\(spec, render_mode=None\): takes no render_mode"),
    (Float64Observations, r"^env: reset\(\) returns an observation of dtype float64; its observation space's is "
                          r"float32$"),
    (RefusesItsOwnSpec, r"^spec: .*fake.toml: tasks.fork, tasks.fork-pixels \(presets paper, smoke\): Suite.check: "
                        r"options.branch_len: 2 is too short \(got 2\)$"),
    (WrongSuccesses, r"^data: episode_successes\(spec, dataset\): shape \(1,\) dtype bool for 20 episodes"),
    (OtherName, r"^spec: .*fake.toml: suite = 'fake', but Suite.name is 'fork'"),
]


@pytest.mark.parametrize("broken,line", CASES, ids=[c[0].__name__ for c in CASES])
def test_each_defect_is_one_line(broken, line):
    with pytest.raises(SuiteCheckError) as info:
        check_suite(broken, train=False, overrides=SMALL)
    assert len(info.value.failures) == 1, info.value.failures
    assert re.search(line, info.value.failures[0]), info.value.failures[0]
    assert isinstance(info.value, AssertionError) and info.value.failures[0] in str(info.value)


def test_a_bad_spec_value_is_its_validation_line(tmp_path):
    bad = tmp_path / "fake.toml"
    bad.write_text(FakeSuite.spec_path.read_text().replace("lr = 3e-4\ncritic_lr", "lr = -1\ncritic_lr"))
    with pytest.raises(SuiteCheckError) as info:
        check_suite(BadSpecValue(bad), overrides=SMALL)
    assert info.value.failures == [f"spec: {bad}: defaults.train.lr: Input should be greater than 0 (got -1)"]
    assert info.value.skipped == ["env", "data", "train"]


def test_a_failing_run_names_the_plugins_line():
    with pytest.raises(SuiteCheckError) as info:
        check_suite(BrokenBehaviour, overrides=SMALL)
    (line,) = info.value.failures
    assert re.fullmatch(r"train: RuntimeError: boom \(at test_testing.py:\d+ in behavior_score\)", line), line


class ManyDefects(NoRenderMode, LyingActionSpace, WideningPostprocess, InPlaceRewardUnits):
    pass


def test_every_defect_is_named_at_once():
    with pytest.raises(SuiteCheckError) as info:
        check_suite(ManyDefects, overrides=SMALL)
    failures = info.value.failures
    assert len(failures) == 4, failures
    for _, line in [c for c in CASES if c[0] in ManyDefects.__mro__]:
        assert sum(bool(re.search(line, f)) for f in failures) == 1, (line, failures)
    assert info.value.skipped == ["train"]
    assert str(info.value).splitlines()[0] == "check_suite('fake', task 'fork', preset 'smoke'): 4 failures"
