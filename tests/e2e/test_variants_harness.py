"""The shared harness: every variant trains a few hundred real steps, on vector and on image observations,
through the real run path (dataset written and read by Minari, real env rollouts), on the core tests'
own fork suite (tests/fake)."""

import json

import numpy as np
import pytest
import torch

from conftest import make_spec
from qdffdt_bench.algo import losses
from qdffdt_bench.algo.learner import Learner
from qdffdt_bench.data.sources import load_dataset
from qdffdt_bench.data.trajectories import FlatData, WindowSampler
from qdffdt_bench.run.api import train_one
from qdffdt_bench.specs.variants import VARIANTS
from qdffdt_bench.store.runs import read_jsonl

SETS = {
    "fork": ["train.steps=200", "value.v_steps=100", "value.alpha_steps=100", "train.eval_every=100",
               "train.log_every=20", "eval.episodes=20", "train.batch_size=32"],
    "fork-pixels": ["train.steps=400", "value.v_steps=40", "value.alpha_steps=40", "train.eval_every=400",
                      "train.log_every=20", "eval.episodes=10", "eval.n_envs=10", "train.batch_size=8", "train.lr=1e-3",
                      "value.batch_size=16", "model.embed_dim=32"],
}


def build_learner(spec, registry, dataset):
    obs_shape = dataset.obs_shape
    return Learner(spec, obs_shape, 2, True, registry.encoders.get(spec.model.encoder))


@torch.no_grad()
def objective(policy, learner, b) -> float:
    """What stage 3 minimises, on batch ``b``: L_BC (Eq. 6), or λ·L_BC + L_Q (Eq. 8) with learner's critic."""
    K, spec = learner.K, learner.spec
    policy.eval()
    pred = policy(b.obs[:, :K], b.rtg[:, :K], b.timestep[:, :K], learner.alpha_hat(b.obs[:, :K]),
                  b.act[:, :K] if spec.variant.action_tokens else None)
    mask = b.step_mask[:, :K]
    bc = losses.bc_loss(pred, b.act[:, :K], mask, True)
    if not spec.variant.q_learning:
        return bc.item()
    q = losses.q_improvement(learner._value_of(learner.critic, b.obs[:, :K], pred), mask)
    return losses.policy_loss(bc, q, spec.train.lambda_bc).item()


# On pixels the cells take 10-65 s each on an AVX2 CPU (9 variants: ~6 min): the slow session runs them, so
# the test command keeps near 15 minutes; the pixel path stays in `nox -s tests` through Atari's qdffdt CLI
# run and the NatureCNN tests.
CELLS = [pytest.param(v, t, marks=[pytest.mark.slow] if t == "fork-pixels" else [])
         for t in ("fork", "fork-pixels") for v in VARIANTS]


@pytest.mark.parametrize("variant,task", CELLS)
def test_variant_trains_and_evaluates(fake, fake_registry, tmp_path, variant, task):
    check_variant(fake, fake_registry, tmp_path, variant, task)


def test_bf16_autocast_trains(fake, fake_registry, tmp_path, bf16_anywhere):
    """The bf16 option (AMX / AVX-512 CPUs, GPUs) passes the same learning checks as fp32."""
    check_variant(fake, fake_registry, tmp_path, "qdffdt", "fork", ['train.precision="bf16"'])


def check_variant(suite, registry, tmp_path, variant, task, extra=()):
    spec = make_spec(suite, task=task, variant=variant, sets=SETS[task] + ["eval.n_candidates=3",
                                                                         "eval.candidate_noise=0.1", *extra])
    summary = train_one(spec, suite, registry, tmp_path, seed=0)
    assert json.loads((tmp_path / "summary.json").read_text()) == summary
    evals = read_jsonl(tmp_path / "eval.jsonl")
    assert [e["step"] for e in evals] == list(range(spec.train.eval_every, spec.train.steps + 1, spec.train.eval_every))
    assert len(evals[-1]["returns"]) == spec.eval.episodes
    assert 0.0 <= summary["final_score"] <= 100.0
    assert summary["data_score_mean"] == 50.0  # success rate of the data: half its episodes reach the goal
    rows = read_jsonl(tmp_path / "metrics.jsonl")
    assert len(rows) == spec.train.steps // 20
    # learning: on one fixed batch of 256 windows the trained policy's objective beats an untrained one's
    ds = load_dataset(spec, suite)
    trained, fresh = build_learner(spec, registry, ds), build_learner(spec, registry, ds)
    trained.load_state_dict(torch.load(tmp_path / "checkpoint.pt", weights_only=True)["learner"])
    flat = FlatData(ds, registry.normalizers.get(spec.data.obs_normalizer)(), spec.data.rtg_scale, 1.0)
    batch = WindowSampler(flat, trained.K).sample(256, np.random.default_rng(1)).to(trained.device)
    assert objective(trained.policy, trained, batch) < objective(fresh.policy, trained, batch) - 0.05
    assert ("critic_loss" in rows[0]) == VARIANTS[variant]["q_learning"]
    assert all(np.isfinite(r["policy_loss"]) for r in rows)
    hist = json.loads((tmp_path / "alpha_hist.json").read_text())
    assert summary["alpha_hat"]["quantiles"] == hist["quantiles"] and summary["alpha_hat"]["mean"] == hist["mean"]
    assert 0.0 <= summary["alpha_hat"]["frac_below_0.9"] <= 1.0
    assert sum(hist["counts"]) == ds.n_steps == spec.options["copies"] * 2 * 3  # every dataset state
    if VARIANTS[variant]["alpha"] == "fixed":
        assert hist["min"] == hist["max"] == VARIANTS[variant]["alpha_fixed"]
    else:
        assert spec.value.alpha_min <= hist["min"] <= hist["max"] < 1.0
