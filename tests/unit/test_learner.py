"""The learner's targets and updates against direct computations (Eq. 7, Polyak, stages 1-2)."""

import numpy as np
import pytest
import torch

from conftest import make_spec
from qdffdt_bench.algo.learner import Learner
from qdffdt_bench.data.normalizers import IdentityNormalizer
from qdffdt_bench.data.trajectories import Batch, FlatData, WindowSampler
from qdffdt_bench.nn.encoders import VectorEncoder

# every test here compares two computations of floats: `nox -s kernels` reruns them at lower kernel levels
pytestmark = pytest.mark.kernels

OBS, ACT = 5, 2


def continuous_learner(fake, bellman, variant="qdffdt"):
    spec = make_spec(fake, variant=variant, sets=[f"train.bellman={bellman!r}".replace("'", '"'),
                                                 "train.gamma=0.9", "train.target_rho=0.5"])
    torch.manual_seed(0)
    return Learner(spec, (OBS,), ACT, False, VectorEncoder)


def random_batch(K, B=4, seed=0, lengths=None):
    g = np.random.default_rng(seed)
    step_mask = np.ones((B, K + 1), np.float32)
    if lengths is not None:
        for i, n in enumerate(lengths):
            step_mask[i, n:] = 0
    return Batch(
        obs=g.normal(size=(B, K + 1, OBS)).astype(np.float32),
        act=g.uniform(-1, 1, size=(B, K + 1, ACT)).astype(np.float32),
        rew=(g.normal(size=(B, K + 1)) * step_mask).astype(np.float32),
        rtg=g.normal(size=(B, K + 1)).astype(np.float32),
        timestep=g.integers(0, 5, size=(B, K + 1)),
        term=np.zeros((B, K + 1), np.float32),
        step_mask=step_mask,
    )


def test_one_step_target_in_one_pass_equals_prefix_passes(fake):
    ln = continuous_learner(fake, "1step")
    K = ln.K
    b = random_batch(K).to(ln.device)
    b.term[:, 1] = 1.0
    y = ln.q_targets(b)
    with torch.no_grad():
        for m in range(K):
            sl = slice(1, m + 2)  # prefix of the shifted window up to m+1
            a = ln.policy_target(b.obs[:, sl], b.rtg[:, sl], b.timestep[:, sl], ln.alpha_hat(b.obs[:, sl]))[:, -1]
            q = ln.critic_target.min(b.obs[:, m + 1], a)
            expect = b.rew[:, m] + 0.9 * (1 - b.term[:, m]) * q
            assert torch.allclose(y[:, m], expect, atol=1e-5)


def test_nstep_target_bootstraps_after_last_valid_step(fake):
    ln = continuous_learner(fake, "nstep")
    K = ln.K
    b = random_batch(K, B=2, lengths=[K + 1, 2]).to(ln.device)  # row 1 ends after 2 steps
    y = ln.q_targets(b)
    with torch.no_grad():
        for row, L in ((0, K), (1, 2)):
            sl = slice(1, L + 1)
            obs = b.obs[row:row + 1, sl]
            a = ln.policy_target(obs, b.rtg[row:row + 1, sl], b.timestep[row:row + 1, sl], ln.alpha_hat(obs))[:, -1]
            q = ln.critic_target.min(b.obs[row:row + 1, L], a)[0]
            for m in range(L):
                ret = sum(0.9 ** (j - m) * b.rew[row, j] for j in range(m, L))
                assert torch.allclose(y[row, m], ret + 0.9 ** (L - m) * q, atol=1e-5)
            assert (y[row, L:] == 0).all()


def test_polyak_update(fake):
    ln = continuous_learner(fake, "nstep")
    before = [p.clone() for p in ln.critic_target.parameters()]
    ln.update(random_batch(ln.K))
    for old, tgt, src in zip(before, ln.critic_target.parameters(), ln.critic.parameters(), strict=True):
        assert torch.allclose(tgt, 0.5 * old + 0.5 * src, atol=1e-6)


def test_fused_optimisers_update_as_the_per_parameter_loop(fake):
    """The learner's optimisers run torch's fused Adam kernel (one kernel for every parameter): after 5 updates
    of every stage each parameter and optimiser state equals the per-parameter loop's (foreach=False,
    fused=False, what torch picks by default on CPU) within rounding amplified over 5 steps, and differs from a
    learner that skipped the last update by far more (so the comparison can tell a missed or wrong step).
    Loading a checkpoint written by the multi-tensor path puts the optimisers back on the fused kernel."""
    a, b, c = (continuous_learner(fake, "nstep") for _ in range(3))
    for opt in (b.policy_opt, b.critic_opt, b.v_opt, b.alpha_opt):
        assert all(g["fused"] for g in opt.param_groups)
        for g in opt.param_groups:
            g["fused"], g["foreach"] = False, False
    for ln, n in ((a, 5), (b, 5), (c, 4)):
        torch.manual_seed(1)  # dropout draws alike
        for i in range(n):
            batch = random_batch(ln.K, B=8, seed=i)
            ln.update_v(batch), ln.update_alpha(batch), ln.update(batch)
    worst = missed = 0.0
    for x, y, z in zip(a.state_dict().values(), b.state_dict().values(), c.state_dict().values(), strict=True):
        leaves = zip(*(torch.utils._pytree.tree_leaves(t) for t in (x, y, z)), strict=True)
        for u, w, v in leaves:
            if isinstance(u, torch.Tensor) and u.is_floating_point():
                scale = w.abs().max().clamp_min(1e-3)
                worst = max(worst, ((u - w).abs().max() / scale).item())
                missed = max(missed, ((v - w).abs().max() / scale).item())
    assert worst < 1e-3 and missed > 0.1  # measured: 3.5e-4 and 0.57 (relative to each tensor's largest entry)
    for g in b.policy_opt.param_groups:
        g["fused"], g["foreach"] = None, True
    a.load_state_dict(b.state_dict())
    for opt in (a.policy_opt, a.critic_opt, a.v_opt, a.alpha_opt):
        assert all(g["fused"] and not g["foreach"] for g in opt.param_groups)
    before = [p.clone() for p in a.policy.parameters()]
    a.update(random_batch(a.K, B=8, seed=9))  # and it steps on the fused kernel from there
    assert any(not torch.equal(p, q) for p, q in zip(before, a.policy.parameters(), strict=True))


def test_updates_reduce_losses(fake):
    ln = continuous_learner(fake, "nstep")
    batch = random_batch(ln.K, B=16)
    first = ln.update(batch)
    for _ in range(60):
        last = ln.update(batch)
    assert last["bc_loss"] < first["bc_loss"] and last["critic_loss"] < first["critic_loss"]


def test_alpha_stage_lowers_alpha_where_data_is_suboptimal(fake, fake_dataset):
    """After stages 1-2 on the fork, α̂ is lower at the start (RTG 1 on the upper branch vs 0 on the lower:
    V(start) exceeds the suboptimal RTG) than on the upper branch (one RTG only, so V = R̂ and Eq. 3
    vanishes)."""
    spec = make_spec(fake, sets=["value.v_steps=400", "value.alpha_steps=400", "value.lr=1e-3"])
    torch.manual_seed(0)
    ln = Learner(spec, fake_dataset.obs_shape, 2, True, VectorEncoder)
    flat = FlatData(fake_dataset, IdentityNormalizer(), spec.data.rtg_scale, 1.0)
    sampler = WindowSampler(flat, spec.model.context_len)
    rng = np.random.default_rng(0)
    for _ in range(400):
        ln.update_v(sampler.sample_states(64, rng))
    for _ in range(400):
        ln.update_alpha(sampler.sample_states(64, rng))
    upper, start = np.eye(fake_dataset.obs_shape[0], dtype=np.float32)[[1, 0]]  # cell 1: the upper branch
    a = ln.alpha_hat(torch.as_tensor(np.stack([upper, start])))
    init = 0.3 + 0.7 / (1 + np.exp(-5))
    assert a[1] < a[0] - 2e-3 and a[0] <= init  # the direction of Eq. 3; T = 1e5 keeps steps small


def test_lr_schedule_warmup_cosine_and_floor():
    """Table 7 / DT: linear warm-up, then floor + (1 − floor)·½(1 + cos(π·progress)), flat after the horizon."""
    from qdffdt_bench.algo.learner import _lr_lambda

    f = _lr_lambda(warmup=2, total=10, schedule="cosine", floor=0.1)
    assert [f(0), f(1)] == [0.5, 1.0]
    assert f(2) == 1.0 and abs(f(6) - (0.1 + 0.9 * 0.5)) < 1e-12  # progress (6 − 2)/(10 − 2) = ½
    assert abs(f(10) - 0.1) < 1e-12 and abs(f(50) - 0.1) < 1e-12
    assert _lr_lambda(0, 10, "constant")(7) == 1.0
    assert _lr_lambda(0, 10, "cosine")(10) == 0.0  # floor 0: decays to zero at train.steps


def contexts(E, M, K, seed):
    """Inference inputs for E envs × M candidates: observations (E, K, OBS), RTGs (E, M, K), timesteps, actions."""
    g = torch.Generator().manual_seed(seed)
    obs, rtg = torch.randn(E, K, OBS, generator=g), torch.randn(E, M, K, generator=g)
    return obs, rtg, torch.randint(0, 5, (E, K), generator=g), torch.zeros(E, K, ACT)


@torch.no_grad()
def per_candidate(ln, obs, rtg, ts, **kw):
    """The policy on every candidate's own copy of its env's context, (E·M, ...): what act shortcuts."""
    E, M, K = rtg.shape
    return ln.policy(obs.repeat_interleave(M, 0), rtg.reshape(E * M, K), ts.repeat_interleave(M, 0),
                     ln.alpha_hat(obs).repeat_interleave(M, 0), **kw)


def test_bf16_inference_stays_close_to_fp32(fake, bf16_anywhere):
    """eval.precision = "bf16": the same learner's chosen actions within bf16's tolerance of an fp32
    candidate's action (E = 3 envs × M = 4 candidates, a context at every fill level); min-Q may pick a
    different candidate on a near-tie, so the check is against the nearest one."""
    spec32 = make_spec(fake, sets=["model.embed_dim=64"])
    spec16 = make_spec(fake, sets=["model.embed_dim=64", 'eval.precision="bf16"'])
    assert spec32.eval.precision == "fp32"
    torch.manual_seed(0)
    a, b = Learner(spec32, (OBS,), ACT, False, VectorEncoder), Learner(spec16, (OBS,), ACT, False, VectorEncoder)
    b.load_state_dict(a.state_dict())
    E, M, K = 3, 4, a.K
    obs, rtg, ts, acts = contexts(E, M, K, seed=1)
    a.policy.eval()
    for n in range(1, K + 1):
        length = torch.full((E,), n)
        out32 = per_candidate(a, obs, rtg, ts, read=(length - 1).repeat_interleave(M))
        x32, x16 = a.act(obs, rtg, ts, acts, length), b.act(obs, rtg, ts, acts, length)
        assert x32.shape == x16.shape == (E, ACT)
        # each bf16 action is within tolerance of the fp32 action of some candidate of its env
        near = (out32.view(E, M, ACT) - x16[:, None]).abs().amax(-1).amin(-1)
        assert near.max() < 3e-2, near


def test_act_equals_the_full_recomputation(fake):
    """Algorithm 1's step as act runs it (one position read, each env's observations encoded once for its M
    candidates) against the plain recomputation: every candidate's full K-position forward on its own copy
    of the context, indexed at length − 1, then argmax of min target-Q. fp32: equal to 1e-6 (matmuls at other
    shapes round differently), the same candidate chosen."""
    spec = make_spec(fake, sets=["model.embed_dim=64"])
    torch.manual_seed(0)
    ln = Learner(spec, (OBS,), ACT, False, VectorEncoder)
    E, M, K = 3, 5, ln.K
    obs, rtg, ts, acts = contexts(E, M, K, seed=2)
    ln.policy.eval()
    for n in range(1, K + 1):
        length = torch.full((E,), n)
        full = per_candidate(ln, obs, rtg, ts)[:, n - 1]
        with torch.no_grad():
            q = ln.critic_target.min(obs[:, n - 1].repeat_interleave(M, 0), full).view(E, M)
        want = full.view(E, M, ACT)[torch.arange(E), q.argmax(1)]
        assert torch.allclose(ln.act(obs, rtg, ts, acts, length), want, atol=1e-6)


@pytest.mark.slow
def test_compiled_inference_acts_as_eager(fake):
    """eval.compile: the torch.compile'd policy chooses the eager policy's actions (fp32, within rounding), and
    after an update it acts with the new weights (the wrapper shares the parameters)."""
    spec = make_spec(fake, sets=["model.embed_dim=32", "eval.compile=true"])
    torch.manual_seed(0)
    ln = Learner(spec, (OBS,), ACT, False, VectorEncoder)
    eager = Learner(make_spec(fake, sets=["model.embed_dim=32"]), (OBS,), ACT, False, VectorEncoder)
    E, M, K = 2, 3, ln.K
    obs, rtg, ts, acts = contexts(E, M, K, seed=4)
    length = torch.full((E,), K)
    for _ in range(2):
        eager.load_state_dict(ln.state_dict())
        assert torch.allclose(ln.act(obs, rtg, ts, acts, length), eager.act(obs, rtg, ts, acts, length), atol=1e-5)
        ln.update(random_batch(K, B=8, seed=1))
    assert ln._compiled_policy is not None and eager._compiled_policy is None


def test_shared_encoding_equals_encoding_every_candidate():
    """Policy(repeat=M): one encoding per history, repeated for its M rows, equals encoding M copies (the CNN
    of Atari, where it saves M× the encoder's work at inference)."""
    from qdffdt_bench.nn.encoders import NatureCNN
    from qdffdt_bench.nn.policy import Policy

    torch.manual_seed(0)
    p = Policy(NatureCNN((4, 84, 84), 32), 3, True, use_global=True, use_local=True, action_tokens=False,
               embed_dim=32, n_layers=1, n_heads=1, dropout=0.1, activation="gelu", mlp_hidden=32, mlp_layers=2,
               fusion="add", max_timestep=50).eval()
    E, M, K = 2, 3, 4
    g = torch.Generator().manual_seed(0)
    obs = torch.randint(0, 256, (E, K, 4, 84, 84), generator=g, dtype=torch.uint8)
    rtg, ts = torch.randn(E * M, K, generator=g), torch.randint(0, 50, (E * M, K), generator=g)
    alpha = torch.rand(E * M, K)
    read = torch.tensor([3, 3, 3, 1, 1, 1])
    with torch.no_grad():
        shared = p(obs, rtg, ts, alpha, read=read, repeat=M)
        each = p(obs.repeat_interleave(M, 0), rtg, ts, alpha, read=read)
    assert shared.shape == (E * M, 3) and torch.allclose(shared, each, atol=1e-5)


def test_q_warm_up_and_ramp_weight_the_policys_q_term(fake):
    """train.q_warmup_steps = 2, q_ramp_steps = 2 (issue 45's options): the first two updates train the critics
    and give the policy λ·BC alone (no Q term computed), the next two weigh the Q term by 0.5 and 1.0."""
    torch.manual_seed(0)
    spec = make_spec(fake, sets=["train.q_warmup_steps=2", "train.q_ramp_steps=2", "train.lambda_bc=0.5"])
    ln = Learner(spec, (OBS,), ACT, False, VectorEncoder)
    rows = [ln.update(random_batch(ln.K, B=8, seed=i)) for i in range(5)]
    assert [r["q_weight"] for r in rows] == [0.0, 0.0, 0.5, 1.0, 1.0]
    assert all("critic_loss" in r for r in rows) and ["q_term" in r for r in rows] == [False, False, True, True, True]
    assert rows[0]["policy_loss"] == pytest.approx(0.5 * rows[0]["bc_loss"], rel=1e-6)
    assert rows[2]["policy_loss"] == pytest.approx(0.5 * rows[2]["bc_loss"] + 0.5 * rows[2]["q_term"], rel=1e-5)


def test_diagnosed_updates_measure_both_terms_gradients_and_update_alike(fake):
    """update(diagnose=True) adds ‖∇(λ·BC)‖ and ‖∇(w·L_Q)‖ on the policy, and leaves the update itself as it was:
    the same weights after the same batches as without it (autograd.grad neither accumulates nor draws)."""
    spec = make_spec(fake)
    out = []
    for diagnose in (False, True):
        torch.manual_seed(0)
        ln = Learner(spec, (OBS,), ACT, False, VectorEncoder)
        rows = [ln.update(random_batch(ln.K, B=8, seed=i), diagnose=diagnose) for i in range(3)]
        out.append((rows, [p.detach().clone() for p in ln.policy.parameters()]))
    (plain, a), (diagnosed, b) = out
    assert all(r["grad_bc"] > 0 and r["grad_q"] > 0 for r in diagnosed) and "grad_bc" not in plain[0]
    assert all(torch.equal(x, y) for x, y in zip(a, b, strict=True))
