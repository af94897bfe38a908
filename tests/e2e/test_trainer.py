"""The trainer's stage order: α̂ frozen after stage 2 is computed once and read from the sampler in stage 3
(issue 33, item 1), with updates identical to running the alpha network on every batch."""

import json

import numpy as np
import pytest
import torch

from conftest import make_spec
from qdffdt_bench.algo.learner import Learner
from qdffdt_bench.data.trajectories import Dataset, DatasetInfo, FlatData, Trajectory, WindowSampler
from qdffdt_bench.run import build
from qdffdt_bench.run.api import train_one
from qdffdt_bench.store.runs import read_jsonl
from qdffdt_bench.util import interrupt
from qdffdt_bench.util.errors import BenchError

# every test here compares two computations of floats: `nox -s kernels` reruns them at lower kernel levels
pytestmark = pytest.mark.kernels

# T = 30 (not the spec's 1e5) and a larger lr spread α̂ over 0.44-0.56 within 100 steps, so the
# table's values differ from state to state and reading the wrong one would show
SETS = ["train.steps=200", "train.checkpoint_every=100", "train.eval_every=200", "train.log_every=1",
        "eval.episodes=4", "value.v_steps=100", "value.alpha_steps=100", "value.lr=1.5e-3", "value.temperature=30.0",
        "train.batch_size=32", "model.embed_dim=32", "model.mlp_hidden=32", "model.critic_hidden=32"]


# α̂ from the table and from the network's own forward of a batch agree to fp32 rounding, not bit for bit: the
# two forwards have different row counts, and how a matrix product rounds depends on the row count and on the
# kernels the CPU picks (MKL/oneDNN panels differ between AVX2, AVX-512 and AMX; issue 43). α̂ lies in
# [α_min, 1], where fp32's spacing is ≤ 6e-8; a few roundings through the MLP or CNN and the sigmoid (slope
# ≤ 1/4) stay well under 1e-5, while reading another state's α̂ is off by ≥ 1e-3 here (asserted beside it).
ALPHA_ATOL = 1e-5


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


def test_frozen_alpha_is_read_from_the_table_and_a_resume_reads_the_same_table(fake, fake_registry, tmp_path,
                                                                             monkeypatch):
    """200 policy steps on the fork. Run a reads α̂ from the table: every batch's α̂ is the alpha network's own
    output on its observations, to fp32 rounding (ALPHA_ATOL). Run b is interrupted at step 113 and resumed:
    the resumed run reads the table stored in its checkpoint (the table is computed once per run), so both
    runs' losses at every step, final weights and optimiser states are the same bit for bit — exact by
    construction, on any CPU: the same table, the same RNG states, the same shapes."""
    spec = make_spec(fake, sets=SETS)
    real, calls, gaps = Learner.update, [], []
    real_table, tables = Learner.dataset_alpha_hat, []

    def update(self, batch, **kw):
        calls.append(1)
        assert batch.alpha is not None  # the policy stage never runs the alpha network on a batch
        gaps.append(float((torch.as_tensor(batch.alpha) - self.alpha_hat(batch.to(self.device).obs)).abs().max()))
        if len(calls) == 200 + 113:
            interrupt._requested.set()  # what the SIGINT handler does
        return real(self, batch, **kw)

    def dataset_alpha_hat(self, flat, chunk=4096):
        tables.append(real_table(self, flat, chunk))
        return tables[-1]

    monkeypatch.setattr(Learner, "update", update)
    monkeypatch.setattr(Learner, "dataset_alpha_hat", dataset_alpha_hat)
    train_one(spec, fake, fake_registry, tmp_path / "a", seed=0)
    assert len(tables) == 1 and max(gaps) <= ALPHA_ATOL, max(gaps)
    hist = json.loads((tmp_path / "a" / "alpha_hist.json").read_text())
    assert hist["max"] - hist["min"] > 0.05, hist  # α̂ varies over the states: the check above has teeth

    with pytest.raises(interrupt.Interrupted, match="stopped at step 113"):
        train_one(spec, fake, fake_registry, tmp_path / "b", seed=0)
    assert len(tables) == 2
    stored = torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=True)["alpha_table"]
    assert np.array_equal(stored.numpy(), tables[1])
    train_one(spec, fake, fake_registry, tmp_path / "b", seed=0)
    assert len(tables) == 2 and len(calls) == 400  # the resumed run's 87 steps read the stored table

    rows = {d: read_jsonl(tmp_path / d / "metrics.jsonl") for d in "ab"}
    assert len(rows["a"]) == 200 and rows["a"] == rows["b"]
    assert same_state(checkpoint(tmp_path / "a"), checkpoint(tmp_path / "b"))
    assert read_jsonl(tmp_path / "a" / "eval.jsonl") == read_jsonl(tmp_path / "b" / "eval.jsonl")


def test_the_table_path_updates_as_the_per_batch_network_did(fake, fake_registry, tmp_path, monkeypatch):
    """The table replaced running the alpha network on every batch (issue 33): the two paths differ only in α̂'s
    last bits. Here the table is made worse than any kernel makes it, every value moved by up to ALPHA_ATOL,
    and 50 policy steps of each path still give the same losses to 1e-4 relative (measured: 2e-6 on an AVX2
    EPYC; a wrong α̂ per state moves them by far more), so the check holds on every CPU, not only on the
    rounding of this one's kernels."""
    spec = make_spec(fake, sets=["train.steps=50", "train.eval_every=50", "train.checkpoint_every=50", *SETS[3:]])
    real_table = Learner.dataset_alpha_hat

    def perturbed(self, flat, chunk=4096):
        table = real_table(self, flat, chunk)
        return table + np.random.default_rng(0).uniform(-ALPHA_ATOL, ALPHA_ATOL, table.shape).astype(np.float32)

    with monkeypatch.context() as m:
        m.setattr(Learner, "dataset_alpha_hat", perturbed)
        train_one(spec, fake, fake_registry, tmp_path / "table", seed=0)
    monkeypatch.setattr(build, "FlatData", UncachedFlatData)
    train_one(spec, fake, fake_registry, tmp_path / "network", seed=0)
    rows = {d: read_jsonl(tmp_path / d / "metrics.jsonl") for d in ("table", "network")}
    assert len(rows["table"]) == 50 and [r["step"] for r in rows["table"]] == [r["step"] for r in rows["network"]]
    for a, b in zip(rows["table"], rows["network"], strict=True):
        for k in ("bc_loss", "critic_loss"):
            assert a[k] == pytest.approx(b[k], rel=1e-4, abs=1e-6), (a["step"], k)


def test_a_tampered_alpha_table_is_refused_in_one_line(fake, fake_registry, tmp_path, monkeypatch):
    """A checkpoint's α̂ table is data like any other: one of another length, or outside [α_min, 1], is refused
    on resume with the file and field named."""
    spec = make_spec(fake, sets=SETS[:1] + SETS[3:] + ["train.checkpoint_every=100", "train.eval_every=200"])
    real, calls = Learner.update, []

    def update(self, batch, **kw):
        calls.append(1)
        if len(calls) == 150:
            interrupt._requested.set()
        return real(self, batch, **kw)

    with monkeypatch.context() as m, pytest.raises(interrupt.Interrupted):
        m.setattr(Learner, "update", update)
        train_one(spec, fake, fake_registry, tmp_path, seed=0)
    path = tmp_path / "checkpoint.pt"
    ck = torch.load(path, weights_only=True)
    good = ck["alpha_table"].clone()
    for bad, says in ((good[:-1], "not float32 of shape"), (good * 0 + 2.0, "outside")):
        ck["alpha_table"] = bad
        torch.save(ck, path)
        with pytest.raises(BenchError, match=f"checkpoint.pt: field alpha_table .*{says}"):
            train_one(spec, fake, fake_registry, tmp_path, seed=0)


@pytest.mark.parametrize("variant", ["dt", "qrc-mlp"])
def test_a_constant_alpha_keeps_no_table(fake, fake_registry, tmp_path, monkeypatch, variant):
    """Variants without a learned α̂ (DT's ≡ 1, the local branch's ≡ 0) compute their constant per batch, as
    before: no table, and their α̂ report is the constant."""
    spec = make_spec(fake, variant=variant, sets=SETS[:1] + SETS[-4:] + ["train.eval_every=200", "eval.episodes=2"])
    real, tables = Learner.update, []

    def update(self, batch, **kw):
        tables.append(batch.alpha)
        return real(self, batch, **kw)

    monkeypatch.setattr(Learner, "update", update)
    train_one(spec, fake, fake_registry, tmp_path, seed=0)
    assert len(tables) == 200 and all(t is None for t in tables)
    hist = json.loads((tmp_path / "alpha_hist.json").read_text())
    assert hist["min"] == hist["max"] == spec.variant.alpha_fixed


def test_frame_stacked_alpha_is_that_of_the_stacked_observation(fake, fake_registry):
    """Atari's layout: single frames stacked at sample time. The table holds α̂ of each index's stack (the
    trajectory's first frame repeated before its start), the network's own α̂ on a batch's observations to fp32
    rounding (ALPHA_ATOL: the forwards differ in row count), whether the table is made in forwards of 16 rows
    (the last one partial: 20 observations) or in one."""
    g = np.random.default_rng(0)
    trajs = [Trajectory(g.integers(0, 256, (n + 1, 84, 84), dtype=np.uint8), np.zeros(n, np.int64),
                        np.ones(n, np.float32), True) for n in (5, 9, 3)]
    flat = FlatData(Dataset(trajs, True, 2, DatasetInfo("x", "test", False)),
                    fake_registry.normalizers.get("image255")(), 1.0, 1.0, frame_stack=4)
    stacks = torch.tensor(flat.observations(np.arange(20)))
    # trajectory 2 starts at index 6: index 7's stack is frames 6, 6, 6, 7 (none of trajectory 1's)
    assert stacks.shape == (20, 4, 84, 84) and torch.equal(stacks[7], torch.tensor(flat.obs[[6, 6, 6, 7]]))
    tables = []
    spec = make_spec(fake, task="fork-pixels", sets=["model.embed_dim=16", "model.alpha_hidden=16",
                                                     "train.batch_size=4"])
    torch.manual_seed(0)
    ln = Learner(spec, flat.obs_shape, 2, True, fake_registry.encoders.get("nature_cnn"))
    torch.nn.init.normal_(ln.alphanet.net[-1].weight, std=5.0)  # α̂ varies from state to state (zero: constant)
    torch.nn.init.zeros_(ln.alphanet.net[-1].bias)  # off the sigmoid's flat end
    for chunk in (16, 4096):
        tables.append(ln.dataset_alpha_hat(flat, chunk=chunk))
        values = np.sort(tables[-1])
        assert tables[-1].shape == (20,) and np.diff(values).min() > 10 * ALPHA_ATOL  # 20 stacks, 20 distinct α̂
        flat.alpha = tables[-1]
        for seed in range(3):
            for batch in (4, 8):
                b = WindowSampler(flat, ln.K).sample(batch, np.random.default_rng(seed))
                torch.testing.assert_close(torch.as_tensor(b.alpha), ln.alpha_hat(b.to(ln.device).obs),
                                           rtol=0, atol=ALPHA_ATOL)
    np.testing.assert_allclose(tables[0], tables[1], rtol=0, atol=ALPHA_ATOL)


def test_eval_rules_are_recorded_beside_the_headline(fake, fake_registry, tmp_path):
    """eval.rules (issue 45): every evaluation's row and the summary carry each rule's score on the same weights;
    the headline is unchanged by the rules (the same run without them scores the same)."""
    sets = SETS[:1] + SETS[3:] + ["train.eval_every=100", "eval.n_candidates=3", "eval.candidate_noise=0.1"]
    with_rules = train_one(make_spec(fake, sets=[*sets, 'eval.rules=["first", "per_target"]']), fake, fake_registry,
                           tmp_path / "rules", seed=0)
    plain = train_one(make_spec(fake, sets=sets), fake, fake_registry, tmp_path / "plain", seed=0)
    assert with_rules["final_score"] == plain["final_score"] and plain["final_rules"] is None
    assert set(with_rules["final_rules"]) == {"first", "per_target"}
    rows = read_jsonl(tmp_path / "rules" / "eval.jsonl")
    assert [r["step"] for r in rows] == [100, 200] and all(set(r["rules"]) == {"first", "per_target"} for r in rows)
    assert with_rules["final_rules"]["first"]["score_mean"] == rows[-1]["rules"]["first"]["score_mean"]


def test_rescore_of_kept_checkpoints_gives_back_their_evaluations_and_scores_other_rules(fake, fake_registry,
                                                                                         tmp_path):
    """train.keep_checkpoints keeps every evaluation's weights; `rescore` scores them under the run's own rule
    with the original env seeds, which gives back eval.jsonl's scores exactly (same weights, same seeds, same
    machine), and under other rules beside it, into rescore.jsonl."""

    from qdffdt_bench.run.api import rescore

    sets = SETS[:1] + SETS[3:] + ["train.eval_every=100", "eval.n_candidates=3", "eval.candidate_noise=0.1",
                                  "train.keep_checkpoints=true"]
    train_one(make_spec(fake, sets=sets), fake, fake_registry, tmp_path, seed=3)
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == ["step_00000100.pt", "step_00000200.pt"]
    rows = rescore(tmp_path, ["argmax", "first"], registry=fake_registry)
    evals = read_jsonl(tmp_path / "eval.jsonl")
    assert [r["step"] for r in rows] == [e["step"] for e in evals] == [100, 200]
    for r, e in zip(rows, evals, strict=True):
        assert r["score_mean"] == e["score_mean"] and r["rules"]["argmax"]["score_mean"] == e["score_mean"]
        assert set(r["rules"]) == {"argmax", "first"}
    assert read_jsonl(tmp_path / "rescore.jsonl") == rows
    # data_targets: the quantiles of the dataset's returns, as training recorded them in the summary
    quantiles = json.loads((tmp_path / "summary.json").read_text())["data_return_quantiles"]
    (more,) = rescore(tmp_path, ["data_targets"], registry=fake_registry)[-1:]
    assert more["rules"]["data_targets"]["targets"] == [quantiles[f"q{q:g}"] for q in (1, 0.9, 0.75, 0.5)]
    with pytest.raises(BenchError, match="--rules: 'best' is not a rule"):
        rescore(tmp_path, ["best"], registry=fake_registry)
    (last,) = rescore(tmp_path, ["first"], registry=fake_registry, steps=[200])  # one kept checkpoint only
    assert last["step"] == 200 and last["score_mean"] == evals[1]["score_mean"]
    with pytest.raises(BenchError, match="--steps: 300 not kept in .* \\(kept: 100, 200\\)"):
        rescore(tmp_path, ["first"], registry=fake_registry, steps=[300])
