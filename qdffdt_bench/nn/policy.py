"""The returns-conditioned policy of QDFFDT (Fig. 3, Eq. 4-5, Eq. 9) and every variant's branch set.

Global branch: a causal transformer over interleaved tokens (R̂_i, s_i) — Eq. 4, no action
tokens — read at each state token. Classic DT (variants ``dt``/``ssdt``) keeps (R̂, s, a) tokens.
Local branch: an MLP on the single pair (R̂_i, s_i). Both are LayerNorm-ed and fused per position
with α̂(s_i) (Eq. 5 "add" or Eq. 9 "cat"). Head: Linear → tanh (rescaled to the action bounds)
for continuous actions, logits for discrete ones.

α̂ is an *input* (B, K): the caller supplies the frozen alpha network's output or a constant,
so the policy stays a plain module and single-branch variants never compute the other branch.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, cast

import torch
from torch import nn

from .encoders import Encoder
from .layers import CatFusion, CausalTransformer, Dropout, fuse_add, mlp

if TYPE_CHECKING:
    from numpy.typing import ArrayLike


def gpt_init(m: nn.Module) -> None:
    """GPT's initialisation, as DT implementations use it (CORL, d3rlpy): Linear and Embedding weights N(0, 0.02),
    biases 0 (LayerNorms keep 1 / 0). Applied to the sequence branch (token embeddings and blocks); the local
    MLP, the head and the critics keep PyTorch's defaults.

    Why: with nn.Embedding's N(0, 1) the timestep rows (norm ≈ √d) swamp the RTG and state
    embeddings they are added to (≈ 0.6 per dimension) before the embedding LayerNorm, and the rows of timesteps
    the data rarely reach stay large random offsets at evaluation; at 3k steps on hopper-medium-replay our
    ``dt`` scored 3.9 / 22.3 (seeds 0 / 1) against d3rlpy's 86.5. The paper leaves the initialisation open
    (the official DT keeps nn.Embedding's default for its timestep table: a deviation, in docs/method.md)."""
    if isinstance(m, (nn.Linear, nn.Embedding)):
        nn.init.normal_(m.weight, 0.0, 0.02)
        bias = getattr(m, "bias", None)
        if bias is not None:
            nn.init.zeros_(bias)


class Policy(nn.Module):
    act_scale: torch.Tensor  # buffers (continuous actions): the tanh head's scale and offset
    act_bias: torch.Tensor

    def __init__(
        self,
        encoder: Encoder,
        action_dim: int,
        discrete: bool,
        *,
        use_global: bool,
        use_local: bool,
        action_tokens: bool,
        embed_dim: int,
        n_layers: int,
        n_heads: int,
        dropout: float,
        activation: str,
        mlp_hidden: int,
        mlp_layers: int,
        fusion: str,
        max_timestep: int,
        action_low: ArrayLike | None = None,
        action_high: ArrayLike | None = None,
    ):
        super().__init__()
        if not (use_global or use_local):
            raise ValueError("a policy needs at least one branch")
        self.encoder, self.discrete = encoder, discrete
        self.use_global, self.use_local, self.action_tokens = use_global, use_local, action_tokens
        self.max_timestep = max_timestep
        f, d = encoder.out_dim, embed_dim
        if use_global:
            # VARIANT: the sequence branch (qdffdt, dffdt, qrc-transformer, dt, ssdt)
            self.rtg_emb = nn.Linear(1, d)
            self.state_emb = nn.Linear(f, d)
            self.time_emb = nn.Embedding(max_timestep + 1, d)
            if action_tokens:  # VARIANT: classic DT's action tokens
                self.action_emb = nn.Embedding(action_dim, d) if discrete else nn.Linear(action_dim, d)
            self.emb_ln = nn.LayerNorm(d)
            self.emb_drop = Dropout(dropout)
            self.transformer = CausalTransformer(d, n_layers, n_heads, dropout, activation)
            self.ln_glo = nn.LayerNorm(d)
            for m in (self.rtg_emb, self.state_emb, self.time_emb, self.transformer,
                      *([self.action_emb] if action_tokens else [])):
                m.apply(gpt_init)
        if use_local:
            # VARIANT: the Markovian branch (qdffdt, dffdt, qrc-mlp, rc-mlp)
            self.local = mlp(1 + f, mlp_hidden, d, mlp_layers, activation)
            self.ln_loc = nn.LayerNorm(d)
        self.cat = CatFusion(d) if (fusion == "cat" and use_global and use_local) else None
        self.head = nn.Linear(d, action_dim)
        if not discrete:
            low = torch.full((action_dim,), -1.0) if action_low is None else torch.as_tensor(action_low).float()
            high = torch.full((action_dim,), 1.0) if action_high is None else torch.as_tensor(action_high).float()
            self.register_buffer("act_scale", (high - low) / 2)
            self.register_buffer("act_bias", (high + low) / 2)

    def features(self, obs: torch.Tensor, rtg: torch.Tensor, timestep: torch.Tensor, alpha: torch.Tensor,
                 actions: torch.Tensor | None = None, read: torch.Tensor | None = None,
                 repeat: int = 1) -> torch.Tensor:
        """Fused per-position features h_i, (B, K, d); with ``read`` (B,) positions, only h_read, (B, d) (what
        inference reads: the last transformer layer, the local branch and the fusion run there alone).
        ``repeat``: ``obs`` holds B / repeat histories, each shared by ``repeat`` consecutive rows of the other
        inputs (inference's RTG candidates): the encoder runs once per history (Atari's CNN: M× less work)."""
        f = self.encoder(obs)  # (B / repeat, K, F)
        if repeat > 1:
            f = f.repeat_interleave(repeat, 0)
        B, K = rtg.shape
        rows = torch.arange(B, device=rtg.device)
        h_glo = h_loc = None
        if self.use_global:
            t = self.time_emb(timestep.clamp(0, self.max_timestep))
            toks = [self.rtg_emb(rtg.unsqueeze(-1)) + t, self.state_emb(f) + t]
            if self.action_tokens:
                if actions is None:
                    actions = torch.zeros((B, K), dtype=torch.long, device=rtg.device) if self.discrete else \
                        torch.zeros((B, K, self.head.out_features), device=rtg.device)
                toks.append(self.action_emb(actions) + t)
            n = len(toks)
            x = torch.stack(toks, dim=2).reshape(B, n * K, -1)  # R̂_0, s_0, (a_0), R̂_1, ...
            x = self.emb_drop(self.emb_ln(x))
            if read is None:
                # read at each state token: the last layer runs its queries and feed-forward there alone
                h_glo = self.ln_glo(self.transformer(x, queries=slice(1, None, n)))
            else:
                h_glo = self.ln_glo(self.transformer.forward_at(x, n * read + 1))
        if read is not None:
            rtg, f, alpha = rtg[rows, read], f[rows, read], alpha[rows, read]
        if self.use_local:
            h_loc = self.ln_loc(self.local(torch.cat([rtg.unsqueeze(-1), f], dim=-1)))
        if h_glo is None:
            return cast(torch.Tensor, h_loc)  # a policy has at least one branch (__init__)
        if h_loc is None:
            return h_glo
        return self.cat(h_loc, h_glo, alpha) if self.cat is not None else fuse_add(h_loc, h_glo, alpha)

    def forward(self, obs: torch.Tensor, rtg: torch.Tensor, timestep: torch.Tensor, alpha: torch.Tensor,
                actions: torch.Tensor | None = None, read: torch.Tensor | None = None, repeat: int = 1) -> torch.Tensor:
        """Actions in the env's bounds (continuous) or logits (discrete), (B, K, A); at ``read`` only, (B, A)."""
        out = self.head(self.features(obs, rtg, timestep, alpha, actions, read, repeat))
        if self.discrete:
            return out
        return torch.tanh(out) * self.act_scale + self.act_bias
