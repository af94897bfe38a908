"""MLPs, the causal transformer of the global branch, and fusion (Eq. 5 / Eq. 9)."""

from __future__ import annotations

import math
from typing import cast

import torch
import torch.nn.functional as F
from torch import nn
from torch.autograd.function import once_differentiable


class _MishFunction(torch.autograd.Function):
    """Mish(x) = x · tanh(softplus(x)) through one exponential: with e = eˣ and n = e(e + 2),
    tanh(softplus(x)) = ((1 + e)² − 1) / ((1 + e)² + 1) = n / (n + 2); its derivative
    d/dx Mish = t + x (1 − t²) σ(x), t = n / (n + 2), σ(x) = e / (1 + e).

    Why: on an AVX2-only CPU torch's ``tanh`` and ``softplus`` run at ~0.3 G elements/s against ``exp``'s ~1.0
    (1 thread, a 1280 × 256 tensor), so the three-op form spent most of its time in two transcendentals; this
    one is 1.6-1.8× faster forward + backward and 2.5-3× without grad (the target critics and inference) at
    the critics' shapes (640 × 64 and 5120 × 256). eˣ is taken of min(x, 20): above 20, t is 1 in fp32, as
    ``F.mish``'s softplus returns x there. Computed in fp32 at least (bf16 under autocast: 1 − t² would cancel in
    bf16), returned in the input's dtype. Equal to ``F.mish`` (fp64) within fp32 rounding of
    the input. Once differentiable (its saved values are outside the graph): nothing here takes a second
    derivative."""

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        x32 = x.to(torch.promote_types(x.dtype, torch.float32))  # bf16 → fp32; fp32, fp64 as they are
        e = x32.clamp(max=20.0).exp_()
        n = (e + 2.0).mul_(e)
        t = n.div_(n + 2.0)
        ctx.save_for_backward(x32, e, t)
        return (x32 * t).to(x.dtype)

    @staticmethod
    @once_differentiable
    def backward(ctx, *grads: torch.Tensor) -> torch.Tensor:
        x, e, t = ctx.saved_tensors
        sigmoid = e / (e + 1.0)
        g = grads[0]
        return (g.to(x.dtype) * (1.0 - t * t).mul_(sigmoid).mul_(x).add_(t)).to(g.dtype)


class Mish(nn.Module):
    """Mish(x) = x · tanh(softplus(x)), the critics' activation (:class:`_MishFunction` computes it)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return cast(torch.Tensor, _MishFunction.apply(x))


ACTIVATIONS = {"gelu": nn.GELU, "relu": nn.ReLU, "mish": Mish}

_LANES = 65536  # a keep mask's resolution: one 16-bit lane per element


def dropout_keep_mask(shape: torch.Size | tuple[int, ...], p: float, device: torch.device) -> torch.Tensor:
    """A boolean mask, each element kept (True) with probability 1 − p′ independently, p′ = round(p·2¹⁶)/2¹⁶.

    Each element compares one 16-bit lane of full-range int64 draws (four lanes per draw) with a threshold:
    on this CPU 8× cheaper than ``bernoulli_``, which draws one 32-bit number per element (a 10240 × 256 mask:
    2.1 vs 17 ms at 2 threads). DEVIATION: the drop rate is rounded to a multiple of 2⁻¹⁶ (0.1 → 0.1000061).
    """
    n = math.prod(shape)
    words = torch.empty((n + 3) // 4, dtype=torch.int64, device=device).random_(-(2**63), None)
    return words.view(torch.int16)[:n].view(shape) >= round(p * _LANES) - _LANES // 2


class Dropout(nn.Module):
    """Inverted dropout, y = x ⊙ m / (1 − p) with m_i ~ Bernoulli(1 − p), identity in eval mode.

    On CPU the mask comes from :func:`dropout_keep_mask` (the profile of a full step put ``bernoulli_`` at 9 %
    of fp32 and 16 % of bf16 time; forward + backward of one 10240 × 256 dropout: 7.8 vs 18.8 ms); other
    devices use ``F.dropout`` (their generators are fast). No parameters, so checkpoints are unchanged.
    """

    def __init__(self, p: float):
        super().__init__()
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"dropout probability must be in [0, 1] (got {p})")
        self.p = p

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or self.p == 0.0:
            return x
        if x.device.type != "cpu":
            return F.dropout(x, self.p, True)
        if self.p == 1.0:
            return x * 0.0
        keep = dropout_keep_mask(x.shape, self.p, x.device)
        return x * keep.to(x.dtype).mul_(1.0 / (1.0 - self.p))

    def extra_repr(self) -> str:
        return f"p={self.p}"


def mlp(in_dim: int, hidden: int, out_dim: int, n_layers: int, activation: str) -> nn.Sequential:
    """``n_layers`` Linear layers with the activation between them (none after the last)."""
    act = ACTIVATIONS[activation]
    dims = [in_dim] + [hidden] * (n_layers - 1) + [out_dim]
    layers: list[nn.Module] = []
    for i in range(n_layers):
        layers.append(nn.Linear(dims[i], dims[i + 1]))
        if i < n_layers - 1:
            layers.append(act())
    return nn.Sequential(*layers)


class Block(nn.Module):
    """Pre-LN transformer block with causal self-attention (as CORL's DT)."""

    def __init__(self, dim: int, n_heads: int, dropout: float, activation: str):
        super().__init__()
        self.n_heads, self.dropout = n_heads, dropout
        self.ln1, self.ln2 = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)
        self.ff = nn.Sequential(nn.Linear(dim, 4 * dim), ACTIVATIONS[activation](), nn.Linear(4 * dim, dim))
        self.drop = Dropout(dropout)

    def forward(self, x: torch.Tensor, queries: slice | None = None) -> torch.Tensor:
        """(B, T, D) → (B, T, D); with ``queries`` (a slice of positions), the output at those positions only,
        ``forward(x)[:, queries]``: keys and values still come from every position, but the queries, the
        attention output, the projection and the feed-forward run at the selected ones alone (the last layer of
        a policy read at its state tokens: 10 of a layer's 12 d² multiply-adds per token are skipped at the
        others). Same function; the matmuls run at other shapes, so outputs agree within fp32 rounding."""
        B, T, D = x.shape
        H, p_att = self.n_heads, self.dropout if self.training else 0.0
        h = self.ln1(x)
        if queries is None:
            q, k, v = self.qkv(h).view(B, T, 3, H, D // H).permute(2, 0, 3, 1, 4)
        else:
            w, b = self.qkv.weight, self.qkv.bias  # rows [0, D) make queries, [D, 3D) keys and values
            k, v = F.linear(h, w[D:], b[D:]).view(B, T, 2, H, D // H).permute(2, 0, 3, 1, 4)
            q = F.linear(h[:, queries], w[:D], b[:D])
            q = q.view(B, q.shape[1], H, D // H).transpose(1, 2)
            x = x[:, queries]
        att = self._attend(q, k, v, p_att, queries)
        x = x + self.drop(self.proj(att.transpose(1, 2).reshape(B, x.shape[1], D)))
        return x + self.drop(self.ff(self.ln2(x)))

    def _attend(self, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, p_att: float,
                queries: slice | None) -> torch.Tensor:
        """Causal attention of the queries at positions ``queries`` (all when None) over every key: SDPA, but in
        training with dropout on CPU :meth:`_attend_with_dropout`."""
        explicit = bool(p_att) and q.device.type == "cpu"
        if queries is None and not explicit:
            return F.scaled_dot_product_attention(q, k, v, is_causal=True, dropout_p=p_att)
        at = torch.arange(k.shape[2], device=q.device)
        rows = at if queries is None else at[queries]
        visible = rows[:, None] >= at[None, :]  # the causal mask, rows at the query positions
        if explicit:
            return self._attend_with_dropout(q, k, v, visible)
        return F.scaled_dot_product_attention(q, k, v, attn_mask=visible, dropout_p=p_att)

    def _attend_with_dropout(self, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor,
                             visible: torch.Tensor) -> torch.Tensor:
        """softmax(q kᵀ / √d_h, masked to ``visible``) with dropout on the weights, then · v: what
        ``F.scaled_dot_product_attention(..., dropout_p=p)`` computes on CPU (dropout sends it to its math path),
        with the weights' keep mask from :class:`Dropout` instead of ``bernoulli_`` (2 % of a cpu-preset MuJoCo
        step here: 0.6 ms per call for a 64 × 40 × 40 mask). Training only; the same rounded drop rate as every
        other dropout (docs/method.md)."""
        scores = (q @ k.transpose(-2, -1)).float().mul_(1.0 / math.sqrt(q.shape[-1]))
        # the weights in fp32, as SDPA's math path keeps them (bf16 under autocast doubled their error)
        weights = torch.softmax(scores.masked_fill_(~visible, float("-inf")), dim=-1)
        return self.drop(weights).to(v.dtype) @ v

    def forward_at(self, x: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        """The block's output at one position per row, (B, D): ``forward(x)[b, pos[b]]`` without computing the
        other positions' attention output and feed-forward (keys and values still come from every position up
        to ``pos``: the causal mask as a boolean one). Inference only (no dropout)."""
        B, T, D = x.shape
        rows = torch.arange(B, device=x.device)
        q, k, v = self.qkv(self.ln1(x)).view(B, T, 3, self.n_heads, D // self.n_heads).permute(2, 0, 3, 1, 4)
        q = q[rows, :, pos].unsqueeze(2)  # (B, H, 1, hd)
        visible = (torch.arange(T, device=x.device) <= pos[:, None])[:, None, None, :]  # (B, 1, 1, T)
        att = F.scaled_dot_product_attention(q, k, v, attn_mask=visible)
        h = x[rows, pos] + self.proj(att.reshape(B, D))
        return h + self.ff(self.ln2(h))


class CausalTransformer(nn.Module):
    def __init__(self, dim: int, n_layers: int, n_heads: int, dropout: float, activation: str):
        super().__init__()
        if dim % n_heads:
            raise ValueError(f"embed_dim {dim} is not divisible by n_heads {n_heads}")
        self.blocks = nn.ModuleList(Block(dim, n_heads, dropout, activation) for _ in range(n_layers))

    def forward(self, x: torch.Tensor, queries: slice | None = None) -> torch.Tensor:
        """(B, T, D) → (B, T, D), or ``forward(x)[:, queries]``: every layer but the last at every position,
        the last at the ``queries`` positions alone (see :meth:`Block.forward`)."""
        for blk in self.blocks[:-1]:
            x = blk(x)
        return self.blocks[-1](x, queries)

    def forward_at(self, x: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        """``forward(x)[b, pos[b]]``, (B, D): every layer but the last at every position (the last one reads
        them all), the last layer at ``pos`` only — what inference reads, for about (n_layers − 1)/n_layers
        of the work."""
        for blk in self.blocks[:-1]:
            x = blk(x)
        last = cast(Block, self.blocks[-1])  # ModuleList types its items as Modules
        return last.forward_at(x, pos)


def fuse_add(h_loc: torch.Tensor, h_glo: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
    """Eq. 5: h = (1 − α̂) h_loc + α̂ h_glo, per position (alpha: (..., ) → broadcast over features)."""
    a = alpha.unsqueeze(-1).to(h_glo.dtype)
    return (1.0 - a) * h_loc + a * h_glo


class CatFusion(nn.Module):
    """Eq. 9: h = Linear(Concat((1 − α̂) h_loc, α̂ h_glo))."""

    def __init__(self, dim: int):
        super().__init__()
        self.proj = nn.Linear(2 * dim, dim)

    def forward(self, h_loc: torch.Tensor, h_glo: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
        a = alpha.unsqueeze(-1).to(h_glo.dtype)
        return self.proj(torch.cat([(1.0 - a) * h_loc, a * h_glo], dim=-1))
