"""The stitching toy (paper §2, DESIGN §7): dynamics, rewards, data, and the Table 1 protocol."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import make_spec
from qdffdt_bench.cli import app
from qdffdt_toy.env import DOWN, UP, StitchToyEnv, frame
from qdffdt_toy.suite import dataset_trajectories

pytestmark = pytest.mark.toy


def rollout(actions, **kw):
    env = StitchToyEnv(**kw)
    obs, _ = env.reset()
    total, info = 0.0, {}
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        total += r
    return env.path, total, term, info


@pytest.mark.parametrize("actions,path,ret,success", [
    ([UP, UP, DOWN, UP], "ABCDE", 20.0, True),
    ([UP, DOWN, UP, DOWN], "ABCDK", 11.0, False),
    ([DOWN, UP, UP, UP], "AIJDE", 10.0, False),
    ([DOWN, DOWN, DOWN, DOWN], "AIJDK", 1.0, False),
])
def test_dynamics_rewards_and_success(actions, path, ret, success):
    p, total, term, info = rollout(actions)
    assert (p, total, term, info["success"]) == (path, ret, True, success)


def test_rewards_are_options():
    assert rollout([UP, UP, UP, UP], reward_cd=1.0, reward_de=2.0, reward_dk=3.0)[1] == 3.0


def test_dataset_holds_only_the_two_paths(toy):
    opts = toy.options(make_spec(toy))
    trajs = dataset_trajectories(opts, np.random.default_rng(0))
    returns = sorted({float(t.rewards.sum()) for t in trajs})
    assert returns == [10.0, 11.0] and len(trajs) == 2 * opts.copies
    # A-B-C-D-E (return 20) never occurs; from D the data goes up only after I-J
    paths = {"".join("ABCDEIJK"[int(np.argmax(o))] for o in t.observations) for t in trajs}
    assert paths == {"ABCDK", "AIJDE"}


def test_pixel_observations_distinguish_every_state():
    frames = [frame(s) for s in "ABCDEIJK"]
    assert all(f.shape == (4, 84, 84) and f.dtype == np.uint8 for f in frames)
    assert len({f.tobytes() for f in frames}) == 8


def test_table1_protocol_through_the_cli(tmp_path):
    """N models × 100 rollouts each, success rate printed as mean ± std over seeds."""
    res = CliRunner().invoke(app, ["run", "--suite", "toy", "--task", "stitch", "--variant", "rc-mlp", "--seeds", "2",
                                   "--preset", "smoke", "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    summaries = [json.loads(p.read_text()) for p in sorted(tmp_path.rglob("summary.json"))]
    assert [s["seed"] for s in summaries] == [0, 1] and all(s["episodes"] == 100 for s in summaries)
    evals = [json.loads(line) for line in (tmp_path.rglob("eval.jsonl").__next__()).read_text().splitlines()]
    assert len(evals[-1]["returns"]) == 100
    mean = np.mean([s["final_score"] for s in summaries])
    assert f"{mean:.1f} ±" in res.output and "success rate %" in res.output
    # the Markovian return-conditioned MLP stitches the toy (measured: 100 % at the smoke preset)
    assert mean >= 80.0
