"""The trainer's stage order: α̂ frozen after stage 2 is computed once and read from the sampler in stage 3
(issue 33, item 1), with updates identical to running the alpha network on every batch."""

import json

import numpy as np
import pytest
import torch

from conftest import make_spec
from qdffdt_bench import api, interrupt
from qdffdt_bench.algo.learner import QDFFDT
from qdffdt_bench.api import train_one
from qdffdt_bench.data.trajectories import Dataset, DatasetInfo, FlatData, Trajectory, WindowSampler
from qdffdt_bench.runs import read_jsonl

# T = 30 (not the spec's 1e5) and a larger lr spread α̂ over 0.44-0.56 within 100 steps, so the
# table's values differ from state to state and reading the wrong one would show
SETS = ["train.steps=200", "train.checkpoint_every=100", "train.eval_every=200", "train.log_every=1",
        "eval.episodes=4", "value.v_steps=100", "value.alpha_steps=100", "value.lr=1.5e-3", "value.temperature=30.0",
        "train.batch_size=32", "model.embed_dim=32", "model.mlp_hidden=32", "model.critic_hidden=32"]


class UncachedFlatData(FlatData):
    """The path before the table: the trainer's α̂ goes nowhere, so every update runs the alpha network on its
    batch's observations."""

    @property
    def alpha(self):
        return None

    @alpha.setter
    def alpha(self, value):
        pass


def checkpoint(run_dir):
    return torch.load(run_dir / "checkpoint.pt", weights_only=True)["learner"]


def same_state(a, b) -> bool:
    """Every tensor of two state dicts (modules and optimisers, nested) equal bit for bit."""
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b)
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same_state(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(same_state(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def test_frozen_alpha_from_the_sampler_gives_identical_updates(fake, fake_registry, tmp_path, monkeypatch):
    """200 policy steps on the fork. Run a reads α̂ from the table: every batch's α̂ is the alpha network's
    own output on its observations, bit for bit (so the old path, which computed exactly that, would update
    identically). Run b takes the old path (α̂ from the network in each update) for its first 113 steps, is
    interrupted there and resumed: the resumed run rebuilds the table from the loaded network and reads it for
    the other 87. Both runs' losses at every step, final weights and optimiser states are the same bit for bit."""
    spec = make_spec(fake, sets=SETS)
    real, calls = QDFFDT.update, []
    seen = {"table": 0, "network": 0}

    def update(self, batch):
        calls.append(1)
        if batch.alpha is None:
            seen["network"] += 1
        else:  # the table's values against the network's, recorded directly
            seen["table"] += 1
            assert torch.equal(torch.as_tensor(batch.alpha), self.alpha_hat(batch.to(self.device).obs))
        if len(calls) == 200 + 113:
            interrupt._requested.set()  # what the SIGINT handler does
        return real(self, batch)

    monkeypatch.setattr(QDFFDT, "update", update)
    train_one(spec, fake, fake_registry, tmp_path / "a", seed=0)
    assert seen == {"table": 200, "network": 0}
    hist = json.loads((tmp_path / "a" / "alpha_hist.json").read_text())
    assert hist["max"] - hist["min"] > 0.05, hist  # α̂ varies over the states: the check above has teeth

    with monkeypatch.context() as m, pytest.raises(interrupt.Interrupted, match="stopped at step 113"):
        m.setattr(api, "FlatData", UncachedFlatData)
        train_one(spec, fake, fake_registry, tmp_path / "b", seed=0)
    assert seen == {"table": 200, "network": 113}
    train_one(spec, fake, fake_registry, tmp_path / "b", seed=0)
    assert seen == {"table": 287, "network": 113}  # the resumed run's 87 steps read a rebuilt table

    rows = {d: read_jsonl(tmp_path / d / "metrics.jsonl") for d in "ab"}
    assert len(rows["a"]) == 200 and rows["a"] == rows["b"]
    assert same_state(checkpoint(tmp_path / "a"), checkpoint(tmp_path / "b"))
    assert read_jsonl(tmp_path / "a" / "eval.jsonl") == read_jsonl(tmp_path / "b" / "eval.jsonl")


@pytest.mark.parametrize("variant", ["dt", "qrc-mlp"])
def test_a_constant_alpha_keeps_no_table(fake, fake_registry, tmp_path, monkeypatch, variant):
    """Variants without a learned α̂ (DT's ≡ 1, the local branch's ≡ 0) compute their constant per batch, as
    before: no table, and their α̂ report is the constant."""
    spec = make_spec(fake, variant=variant, sets=SETS[:1] + SETS[-4:] + ["train.eval_every=200", "eval.episodes=2"])
    real, tables = QDFFDT.update, []

    def update(self, batch):
        tables.append(batch.alpha)
        return real(self, batch)

    monkeypatch.setattr(QDFFDT, "update", update)
    train_one(spec, fake, fake_registry, tmp_path, seed=0)
    assert len(tables) == 200 and all(t is None for t in tables)
    hist = json.loads((tmp_path / "alpha_hist.json").read_text())
    assert hist["min"] == hist["max"] == spec.variant.alpha_fixed


def test_frame_stacked_alpha_is_that_of_the_stacked_observation(fake, fake_registry):
    """Atari's layout: single frames stacked at sample time. The table holds α̂ of each index's stack (the
    trajectory's first frame repeated before its start), equal bit for bit to the network's on a batch's
    observations, whether its forwards overlap at the end (batch 4: 16 rows each, 20 observations) or pad a
    dataset smaller than one forward (batch 8: 32 rows)."""
    g = np.random.default_rng(0)
    trajs = [Trajectory(g.integers(0, 256, (n + 1, 84, 84), dtype=np.uint8), np.zeros(n, np.int64),
                        np.ones(n, np.float32), True) for n in (5, 9, 3)]
    flat = FlatData(Dataset(trajs, True, 2, DatasetInfo("x", "test", False)),
                    fake_registry.normalizers.get("image255")(), 1.0, 1.0, frame_stack=4)
    stacks = torch.tensor(flat.observations(np.arange(20)))
    # trajectory 2 starts at index 6: index 7's stack is frames 6, 6, 6, 7 (none of trajectory 1's)
    assert stacks.shape == (20, 4, 84, 84) and torch.equal(stacks[7], torch.tensor(flat.obs[[6, 6, 6, 7]]))
    tables = []
    for batch in (4, 8):
        spec = make_spec(fake, task="fork-pixels", sets=["model.embed_dim=16", "model.alpha_hidden=16",
                                                         f"train.batch_size={batch}"])
        torch.manual_seed(0)
        ln = QDFFDT(spec, flat.obs_shape, 2, True, fake_registry.encoders.get("nature_cnn"))
        torch.nn.init.normal_(ln.alphanet.net[-1].weight)  # α̂ varies from state to state (zero weights: constant)
        torch.nn.init.zeros_(ln.alphanet.net[-1].bias)  # off the sigmoid's flat end
        tables.append(ln.dataset_alpha_hat(flat, chunk=16))
        assert tables[-1].shape == (20,) and len(set(tables[-1].tolist())) == 20  # 20 stacks, 20 α̂
        flat.alpha = tables[-1]
        for seed in range(3):
            b = WindowSampler(flat, ln.K).sample(batch, np.random.default_rng(seed))
            assert torch.equal(torch.as_tensor(b.alpha), ln.alpha_hat(b.to(ln.device).obs))
    assert np.array_equal(tables[0], tables[1])
