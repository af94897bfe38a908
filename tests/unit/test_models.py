"""The policy's structure: fusion (Eq. 5, 9), the causal mask, the one-pass 1-step target, α init."""

import math

import pytest
import torch

from qdffdt_bench.nn.encoders import NatureCNN, VectorEncoder
from qdffdt_bench.nn.layers import Block, CatFusion, CausalTransformer, Dropout, Mish, dropout_keep_mask, fuse_add
from qdffdt_bench.nn.policy import Policy
from qdffdt_bench.nn.value import AlphaNetwork, TwinCritic

# every test here compares two computations of floats: `nox -s kernels` reruns them at lower kernel levels
pytestmark = pytest.mark.kernels

OBS, ACT, K, B = 5, 2, 4, 3


def make_policy(use_global=True, use_local=True, action_tokens=False, fusion="add", discrete=False, seed=0):
    torch.manual_seed(seed)
    return Policy(VectorEncoder((OBS,), 16), ACT, discrete, use_global=use_global, use_local=use_local,
                  action_tokens=action_tokens, embed_dim=16, n_layers=2, n_heads=2, dropout=0.1,
                  activation="gelu", mlp_hidden=32, mlp_layers=3, fusion=fusion, max_timestep=20).eval()


def inputs(seed=1, k=K):
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(B, k, OBS, generator=g), torch.randn(B, k, generator=g),
            torch.randint(0, 20, (B, k), generator=g), torch.rand(B, k, generator=g))


def test_fuse_add_eq5():
    h_loc, h_glo = torch.ones(1, 2, 3), 3 * torch.ones(1, 2, 3)
    out = fuse_add(h_loc, h_glo, torch.tensor([[0.25, 1.0]]))
    assert torch.allclose(out[0, 0], torch.full((3,), 1.5)) and torch.allclose(out[0, 1], torch.full((3,), 3.0))


def test_cat_fusion_eq9():
    cat = CatFusion(3)
    h_loc, h_glo = torch.randn(2, 3), torch.randn(2, 3)
    a = torch.tensor([0.0, 0.4])
    expect = cat.proj(torch.cat([(1 - a[:, None]) * h_loc, a[:, None] * h_glo], -1))
    assert torch.allclose(cat(h_loc, h_glo, a), expect)


@pytest.mark.parametrize("alpha,single", [(1.0, "global"), (0.0, "local")])
def test_fusion_at_alpha_extremes_equals_single_branch(alpha, single):
    both = make_policy()
    one = make_policy(use_global=single == "global", use_local=single == "local", seed=5)
    missing, unexpected = one.load_state_dict(both.state_dict(), strict=False)
    assert not missing  # every weight of the single-branch model comes from the fused one
    obs, rtg, ts, _ = inputs()
    a = torch.full((B, K), alpha)
    assert torch.allclose(both(obs, rtg, ts, a), one(obs, rtg, ts, a), atol=1e-6)


def test_fusion_in_between_differs_from_both_branches():
    p = make_policy()
    obs, rtg, ts, _ = inputs()
    mid = p(obs, rtg, ts, torch.full((B, K), 0.5))
    assert not torch.allclose(mid, p(obs, rtg, ts, torch.ones(B, K)))
    assert not torch.allclose(mid, p(obs, rtg, ts, torch.zeros(B, K)))


@pytest.mark.parametrize("action_tokens", [False, True])
def test_no_future_leakage_through_causal_mask(action_tokens):
    p = make_policy(use_local=False, action_tokens=action_tokens)
    obs, rtg, ts, alpha = inputs()
    act = torch.randn(B, K, ACT)
    base = p(obs, rtg, ts, alpha, act if action_tokens else None)
    j = 1
    obs2, rtg2, act2 = obs.clone(), rtg.clone(), act.clone()
    obs2[:, j + 1:] += 5.0
    rtg2[:, j + 1:] -= 3.0
    act2[:, j:] += 4.0  # a_j is *after* s_j in the (R̂, s, a) order: it must not reach position j
    out = p(obs2, rtg2, ts, alpha, act2 if action_tokens else None)
    assert torch.equal(out[:, : j + 1], base[:, : j + 1])
    assert not torch.allclose(out[:, j + 1:], base[:, j + 1:])


def test_one_pass_equals_k_prefix_passes():
    """1-step target actions â_{m+1}: one forward of the shifted window == K prefix forwards."""
    p = make_policy()
    obs, rtg, ts, alpha = inputs(k=K)
    full = p(obs, rtg, ts, alpha)
    for m in range(K):
        prefix = p(obs[:, : m + 1], rtg[:, : m + 1], ts[:, : m + 1], alpha[:, : m + 1])[:, -1]
        assert torch.allclose(full[:, m], prefix, atol=1e-6)


@pytest.mark.parametrize("kw", [{}, {"use_local": False}, {"use_global": False}, {"fusion": "cat"},
                                {"use_local": False, "action_tokens": True}, {"discrete": True}])
def test_reading_one_position_equals_the_full_forward(kw):
    """Inference's ``read=``: the last layer, local branch and fusion at one position per row give the full
    forward's output there (within fp32 rounding: the matmuls run at other shapes), for every variant."""
    p = make_policy(**kw)
    obs, rtg, ts, alpha = inputs(seed=3)
    act = torch.randn(B, K, ACT) if not kw.get("discrete") else torch.randint(0, ACT, (B, K))
    actions = act if kw.get("action_tokens") else None
    full = p(obs, rtg, ts, alpha, actions)
    for read in (torch.tensor([0, 1, 3]), torch.tensor([3, 3, 2]), torch.zeros(B, dtype=torch.long)):
        one = p(obs, rtg, ts, alpha, actions, read=read)
        assert one.shape == (B, ACT)
        assert torch.allclose(one, full[torch.arange(B), read], atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("start,step", [(1, 2), (1, 3), (0, 1), (2, 3)])
def test_last_layer_at_the_read_positions_equals_the_full_layer(start, step):
    """CausalTransformer(x, queries=slice(start, None, step)) — the last layer's queries, projection and
    feed-forward at the read positions only — gives the full forward there, and the same gradients (for
    every parameter and the input; dropout off so both draw nothing)."""
    torch.manual_seed(0)
    net = CausalTransformer(16, 2, 2, 0.0, "gelu")
    x = torch.randn(3, 12, 16, requires_grad=True)
    sel = slice(start, None, step)
    y_full = net(x)[:, sel]
    y_sel = net(x, queries=sel)
    assert y_sel.shape == y_full.shape and torch.allclose(y_sel, y_full, atol=1e-6)
    w = torch.randn_like(y_full)
    grads_full = torch.autograd.grad((y_full * w).sum(), [x, *net.parameters()])
    grads_sel = torch.autograd.grad((y_sel * w).sum(), [x, *net.parameters()])
    for a, b in zip(grads_full, grads_sel, strict=True):
        assert torch.allclose(a, b, atol=1e-5)


@pytest.mark.parametrize("queries", [None, slice(1, None, 2)])
def test_attention_dropout_is_softmax_attention_with_a_dropout_keep_mask(queries):
    """In training with dropout (CPU), a block's attention is softmax(q kᵀ / √d_h) under the causal mask, its
    weights dropped by dropout_keep_mask's mask and rescaled by 1 / (1 − p), then · v: the block's output equals
    that recomputation, drawn with the same seed (without dropout the block calls F.scaled_dot_product_attention,
    which test_last_layer_at_the_read_positions_equals_the_full_layer covers)."""
    torch.manual_seed(0)
    blk = Block(16, 2, 0.3, "gelu")
    x = torch.randn(3, 8, 16)
    sel = slice(None) if queries is None else queries
    torch.manual_seed(5)
    y = blk(x, queries)
    torch.manual_seed(5)  # the same draws, in the block's order: the attention weights' mask, then the residuals'
    B, T, D, H = 3, 8, 16, 2
    h = blk.ln1(x)
    q, k, v = blk.qkv(h).view(B, T, 3, H, D // H).permute(2, 0, 3, 1, 4)
    q = q[:, :, sel]
    at = torch.arange(T)
    scores = q @ k.transpose(-2, -1) / math.sqrt(D // H)
    weights = torch.softmax(scores.masked_fill(~(at[sel][:, None] >= at[None, :]), float("-inf")), -1)
    keep = dropout_keep_mask(weights.shape, 0.3, x.device)
    att = (weights * keep / 0.7) @ v
    xs = x[:, sel]
    r = xs + blk.drop(blk.proj(att.transpose(1, 2).reshape(B, xs.shape[1], D)))
    ref = r + blk.drop(blk.ff(blk.ln2(r)))
    assert 0 < (~keep).float().mean() < 0.6 and torch.allclose(y, ref, atol=1e-6)
    # with nothing dropped, the explicit attention is SDPA's, values and gradients
    blk.drop.p = 0.0
    qkv = [t.detach().requires_grad_() for t in (q, k, v)]
    visible = at[sel][:, None] >= at[None, :]
    mine = blk._attend_with_dropout(*qkv, visible)
    g_mine = torch.autograd.grad(mine.square().sum(), qkv)
    sdpa = torch.nn.functional.scaled_dot_product_attention(*qkv, attn_mask=visible)
    g_sdpa = torch.autograd.grad(sdpa.square().sum(), qkv)
    assert torch.allclose(mine, sdpa, atol=1e-6)
    assert all(torch.allclose(a, b, atol=1e-5) for a, b in zip(g_mine, g_sdpa, strict=True))


def test_continuous_head_respects_action_bounds():
    torch.manual_seed(0)
    p = Policy(VectorEncoder((OBS,), 8), 2, False, use_global=False, use_local=True, action_tokens=False,
               embed_dim=8, n_layers=1, n_heads=1, dropout=0.0, activation="gelu", mlp_hidden=8, mlp_layers=2,
               fusion="add", max_timestep=5, action_low=torch.tensor([0.0, -2.0]),
               action_high=torch.tensor([1.0, 2.0]))
    obs, rtg, ts, alpha = inputs()
    out = p(100 * obs, 100 * rtg, ts, alpha)
    assert (out[..., 0] >= 0).all() and (out[..., 0] <= 1).all() and (out[..., 1].abs() <= 2).all()


def test_discrete_policy_outputs_logits():
    p = make_policy(discrete=True, action_tokens=True, use_local=False)
    obs, rtg, ts, alpha = inputs()
    logits = p(obs, rtg, ts, alpha, torch.randint(0, ACT, (B, K)))
    assert logits.shape == (B, K, ACT)


def test_alpha_network_init_zero_weights_bias_5():
    net = AlphaNetwork(VectorEncoder((OBS,), 8), 16)
    assert torch.count_nonzero(net.net[-1].weight) == 0 and net.net[-1].bias.item() == 5.0
    out = net(torch.randn(10, OBS) * 100)
    assert torch.allclose(out, torch.full((10,), 1 / (1 + math.exp(-5))))


def test_nature_cnn_shapes():
    enc = NatureCNN((4, 84, 84), 32)
    frames = torch.randint(0, 256, (2, 3, 4, 84, 84), dtype=torch.uint8)
    assert enc(frames).shape == (2, 3, 32)


def test_twin_critic_min_and_discrete_heads():
    torch.manual_seed(0)
    tc = TwinCritic(lambda: VectorEncoder((OBS,), 8), ACT, False, 16, 4)
    s, a = torch.randn(6, OBS), torch.randn(6, ACT)
    q1, q2 = tc(s, a)
    assert torch.equal(tc.min(s, a), torch.minimum(q1, q2)) and not torch.equal(q1, q2)
    td = TwinCritic(lambda: VectorEncoder((OBS,), 8), 3, True, 16, 4)
    assert td(s)[0].shape == (6, 3)


@pytest.mark.parametrize("p", [0.1, 0.5, 0.9])
def test_dropout_keep_mask_keeps_each_element_with_probability_one_minus_p(p):
    torch.manual_seed(0)
    keep = dropout_keep_mask((1000, 1000), p, torch.device("cpu")).float()
    # a million elements: the kept fraction's standard error is ≤ 5e-4
    assert abs(keep.mean().item() - (1 - p)) < 2.5e-3
    # every one of a draw's four 16-bit lanes is used alike (no lane biased, as a signed int64's sign bit would be)
    lanes = keep.view(-1, 4).mean(0)
    assert (lanes - (1 - p)).abs().max().item() < 5e-3
    # neighbouring elements are independent: P(both kept) ≈ (1 − p)²
    both = (keep.view(-1)[:-1] * keep.view(-1)[1:]).mean().item()
    assert abs(both - (1 - p) ** 2) < 5e-3


def test_dropout_is_inverted_dropout_with_the_mask_in_its_gradient():
    torch.manual_seed(0)
    drop = Dropout(0.25).train()
    x = torch.randn(64, 33, requires_grad=True)  # 2112 elements: not a multiple of 4 lanes' worth of rows
    y = drop(x)
    kept = y != 0
    assert torch.allclose(y[kept], x[kept] / 0.75)
    y.sum().backward()
    assert torch.equal(x.grad, kept.float() / 0.75)
    assert 0.6 < kept.float().mean().item() < 0.9
    assert torch.equal(drop.eval()(x), x) and torch.equal(Dropout(0.0).train()(x), x)
    assert torch.equal(Dropout(1.0).train()(x), torch.zeros_like(x))
    # the seed decides the mask; successive calls draw new ones
    torch.manual_seed(3)
    a, b = drop.train()(x), drop(x)
    torch.manual_seed(3)
    assert torch.equal(drop(x), a) and not torch.equal(a, b)
    # bf16 activations keep their dtype
    assert drop(x.detach().bfloat16()).dtype == torch.bfloat16
    with pytest.raises(ValueError, match="dropout probability"):
        Dropout(1.5)


def test_mish_equals_torchs_own_value_and_gradient():
    """Mish through one exponential (n / (n + 2) for tanh(softplus(x))) against F.mish in fp64: values and
    gradients within fp32 rounding over ±100 (eˣ is capped at x = 20, where F.mish's softplus returns x), finite
    everywhere; fp64 gradcheck of the hand-written backward; the same values without grad; bf16 stays bf16."""
    x = torch.cat([torch.linspace(-100, 100, 20001), torch.randn(1000) * 3, torch.tensor([0.0, 20.0, 20.5])])
    x = x.requires_grad_()
    ref = x.detach().double().requires_grad_()
    y, y_ref = Mish()(x), torch.nn.functional.mish(ref)
    assert torch.allclose(y.double(), y_ref, atol=1e-6, rtol=1e-6)
    y.sum().backward()
    y_ref.sum().backward()
    assert torch.allclose(x.grad.double(), ref.grad, atol=1e-5, rtol=1e-5)
    assert torch.isfinite(x.grad).all()
    assert torch.autograd.gradcheck(Mish(), (torch.randn(64, dtype=torch.float64, requires_grad=True) * 5,))
    # bf16 in (autocast's activations), bf16 out, within bf16's rounding of the fp64 values and gradients
    xb = torch.linspace(-30, 30, 601).bfloat16().requires_grad_()
    rb = xb.detach().double().requires_grad_()
    yb, yr = Mish()(xb), torch.nn.functional.mish(rb)
    assert yb.dtype == torch.bfloat16
    assert torch.allclose(yb.double(), yr, atol=1e-2, rtol=1e-2)
    yb.sum().backward()
    yr.sum().backward()
    assert xb.grad.dtype == torch.bfloat16 and torch.allclose(xb.grad.double(), rb.grad, atol=1e-2, rtol=1e-2)


def test_the_sequence_branch_starts_at_gpts_initialisation():
    """Token embeddings (the timestep table included) and transformer blocks: weights N(0, 0.02), biases 0, as
    CORL's and d3rlpy's DT (issue 28: nn.Embedding's N(0, 1) timestep rows swamped the tokens they are added
    to); the local branch keeps PyTorch's default (uniform, non-zero biases)."""
    p = make_policy(action_tokens=True)
    for name, m in [("time_emb", p.time_emb), ("rtg_emb", p.rtg_emb), ("state_emb", p.state_emb),
                    ("action_emb", p.action_emb), *[(f"block {n}", m) for n, m in p.transformer.named_modules()
                                                    if isinstance(m, torch.nn.Linear)]]:
        w = m.weight.detach()
        assert abs(w.std().item() - 0.02) < 0.005 and abs(w.mean().item()) < 0.005, name
        assert m.__class__ is torch.nn.Embedding or torch.count_nonzero(m.bias) == 0, name
    assert torch.count_nonzero(p.local[0].bias) > 0
