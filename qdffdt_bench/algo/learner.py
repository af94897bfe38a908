"""The QDFFDT learner: networks, optimisers and one update of each stage (the *how*).

Algorithm 1, App. A.1. Stage 1 fits V (Eq. 2), stage 2 fits α (Eq. 3) against the frozen V; both
are then frozen and α̂ is looked up per dataset state. Stage 3, per step: the twin critics on the
n-step or 1-step target (Eq. 7), then the policy on λ·BC − Q/mean|Q| (Eq. 8), then Polyak
averaging of the target policy and target critics. The trainer (:mod:`qdffdt_bench.runner`)
decides when each runs.

Choices the paper leaves open, and deviations (also in docs/method.md):
- the target policy runs in eval mode (no dropout) so the bootstrap action is deterministic
  (QT's EMA copy keeps dropout on);
- the policy's Q term and inference use min(Q1, Q2) (QT flips a coin between the critics);
- discrete actions: Q(s, ·) heads; the Q term is E_{a∼softmax π}[min_i Q_i(s, a)], the bootstrap is
  E_{a∼softmax π'}[min_i Q'_i(s', a)]; no conservatism term is added (none in the paper);
- optimiser: AdamW with the spec's weight decay (0 = Adam, as Table 4), linear warm-up, then
  constant or cosine decay to lr_floor·lr at lr_decay_steps (0 = train.steps).
"""

from __future__ import annotations

import contextlib
import copy
import math

import torch
import torch.nn.functional as F

from ..nn.policy import Policy
from ..nn.value import AlphaNetwork, TwinCritic, VNetwork
from . import losses


def _lr_lambda(warmup: int, total: int, schedule: str, floor: float = 0.0):
    """lr multiplier: linear warm-up over ``warmup`` steps, then constant or
    floor + (1 − floor)·½(1 + cos(π·progress)), progress reaching 1 at step ``total``."""
    def f(step: int) -> float:
        if warmup and step < warmup:
            return (step + 1) / warmup
        if schedule == "cosine":
            progress = min(1.0, (step - warmup) / max(1, total - warmup))
            return floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * progress))
        return 1.0

    return f


@contextlib.contextmanager
def frozen(module: torch.nn.Module):
    """Parameters of ``module`` take no gradient inside the block (the critics in the actor step)."""
    params = [p for p in module.parameters() if p.requires_grad]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in params:
            p.requires_grad_(True)


class QDFFDT:
    def __init__(self, spec, obs_shape, action_dim: int, discrete: bool, encoder_factory, device="cpu",
                 action_low=None, action_high=None):
        self.spec, self.device, self.discrete = spec, torch.device(device), discrete
        m, v, tr = spec.model, spec.variant, spec.train
        self.K = m.context_len
        self.autocast_dtype = torch.bfloat16 if tr.precision == "bf16" else None

        def enc():
            return encoder_factory(tuple(obs_shape), m.embed_dim)

        self.policy = Policy(
            enc(), action_dim, discrete, use_global=v.use_global, use_local=v.use_local,
            action_tokens=v.action_tokens, embed_dim=m.embed_dim, n_layers=m.n_layers, n_heads=m.n_heads,
            dropout=m.dropout, activation=m.activation, mlp_hidden=m.mlp_hidden, mlp_layers=m.mlp_layers,
            fusion=m.fusion, max_timestep=m.max_timestep, action_low=action_low, action_high=action_high,
        ).to(self.device)
        self.policy_opt = torch.optim.AdamW(self.policy.parameters(), lr=tr.lr, betas=tr.betas,
                                            weight_decay=tr.weight_decay)
        self.policy_sched = torch.optim.lr_scheduler.LambdaLR(
            self.policy_opt, _lr_lambda(tr.warmup_steps, tr.lr_decay_steps or tr.steps, tr.lr_schedule, tr.lr_floor))
        self.modules = {"policy": self.policy}
        self.optims = {"policy_opt": self.policy_opt, "policy_sched": self.policy_sched}
        if v.q_learning:  # VARIANT: Q-augmented variants (qdffdt, qrc-*)
            self.critic = TwinCritic(enc, action_dim, discrete, m.critic_hidden, m.critic_layers).to(self.device)
            self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
            self.policy_target = copy.deepcopy(self.policy).requires_grad_(False).eval()
            self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=tr.critic_lr)
            self.modules.update(critic=self.critic, critic_target=self.critic_target,
                                policy_target=self.policy_target)
            self.optims["critic_opt"] = self.critic_opt
        if v.alpha == "learned":  # VARIANT: learned α̂ (qdffdt, dffdt)
            self.vnet = VNetwork(enc(), m.value_hidden).to(self.device)
            self.alphanet = AlphaNetwork(enc(), m.alpha_hidden).to(self.device)
            self.v_opt = torch.optim.Adam(self.vnet.parameters(), lr=spec.value.lr)
            self.alpha_opt = torch.optim.Adam(self.alphanet.parameters(), lr=spec.value.lr)
            self.modules.update(vnet=self.vnet, alphanet=self.alphanet)
            self.optims.update(v_opt=self.v_opt, alpha_opt=self.alpha_opt)

    # ------------------------------------------------------------------ helpers
    def autocast(self):
        if self.autocast_dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(self.device.type, dtype=self.autocast_dtype)

    def to_tensors(self, batch: dict) -> dict[str, torch.Tensor]:
        return {k: torch.as_tensor(x, device=self.device) for k, x in batch.items()}

    @torch.no_grad()
    def alpha_hat(self, obs: torch.Tensor) -> torch.Tensor:
        """α̂(s) for a batch of (normalised) observations: learned (frozen) or the variant's constant."""
        v = self.spec.variant
        if v.alpha == "learned":
            return losses.alpha_hat(self.alphanet(obs), self.spec.value.alpha_min)
        lead = obs.shape[: obs.dim() - self.policy.encoder.obs_ndim]
        return torch.full(lead, v.alpha_fixed, device=obs.device)

    def _step(self, opt, loss, params, clip: float | None):
        opt.zero_grad(set_to_none=True)
        loss.backward()
        norm = torch.nn.utils.clip_grad_norm_(params, clip) if clip else None
        opt.step()
        return norm

    # ------------------------------------------------------------------ stages 1-2
    def update_v(self, batch: dict) -> float:
        b = self.to_tensors(batch)
        with self.autocast():
            u = b["rtg"] - self.vnet(b["obs"]).float()
            loss = losses.expectile_loss(u, self.spec.value.sigma)
        self._step(self.v_opt, loss, self.vnet.parameters(), None)
        return loss.item()

    def update_alpha(self, batch: dict) -> float:
        b = self.to_tensors(batch)
        with self.autocast():
            with torch.no_grad():
                v = self.vnet(b["obs"]).float()
            loss = losses.alpha_loss(self.alphanet(b["obs"]).float(), v, b["rtg"], self.spec.value.temperature)
        self._step(self.alpha_opt, loss, self.alphanet.parameters(), None)
        return loss.item()

    # ------------------------------------------------------------------ stage 3
    def q_targets(self, b: dict) -> torch.Tensor:
        """Eq. 7 targets for the K window positions; one target-policy forward of the shifted window."""
        K, tr = self.K, self.spec.train
        nxt = slice(1, K + 1)
        with torch.no_grad(), self.autocast():
            out_next = self.policy_target(b["obs"][:, nxt], b["rtg"][:, nxt], b["timestep"][:, nxt],
                                          b["alpha"][:, nxt]).float()
            if tr.bellman == "nstep":
                L = b["step_mask"][:, :K].sum(1).long().clamp_min(1)
                bi = torch.arange(L.shape[0], device=L.device)
                s_boot, a_boot = b["obs"][bi, L], out_next[bi, L - 1]
                q_boot = self._value_of(self.critic_target, s_boot, a_boot)
                y = losses.nstep_targets(b["rew"][:, :K], b["step_mask"][:, :K], b["term"][bi, L - 1],
                                         q_boot, tr.gamma)
            else:
                q_next = self._value_of(self.critic_target, b["obs"][:, nxt], out_next)
                y = losses.onestep_targets(b["rew"][:, :K], b["term"][:, :K], q_next, tr.gamma)
        return y.float()

    def _value_of(self, critic: TwinCritic, obs, policy_out) -> torch.Tensor:
        """min_i Q_i(s, π(τ)): at the action (continuous) or in expectation under softmax π (discrete)."""
        if self.discrete:
            return (F.softmax(policy_out.float(), -1) * critic.min(obs).float()).sum(-1)
        return critic.min(obs, policy_out).float()

    def update(self, batch: dict) -> dict[str, float]:
        b = self.to_tensors(batch)
        K, tr, v = self.K, self.spec.train, self.spec.variant
        cur = slice(0, K)
        mask = b["step_mask"][:, cur]
        metrics: dict[str, float] = {}
        if v.q_learning:
            y = self.q_targets(b)
            with self.autocast():
                q1, q2 = self.critic(b["obs"][:, cur], None if self.discrete else b["act"][:, cur])
                if self.discrete:
                    idx = b["act"][:, cur].unsqueeze(-1)
                    q1, q2 = q1.gather(-1, idx).squeeze(-1), q2.gather(-1, idx).squeeze(-1)
                c_loss = losses.critic_loss(q1.float(), q2.float(), y, mask)
            self._step(self.critic_opt, c_loss, self.critic.parameters(), tr.grad_clip)
            metrics.update(critic_loss=c_loss.item(), q_mean=losses.masked_mean(q1.detach().float(), mask).item())
        with self.autocast():
            pred = self.policy(b["obs"][:, cur], b["rtg"][:, cur], b["timestep"][:, cur], b["alpha"][:, cur],
                               b["act"][:, cur] if v.action_tokens else None)
            bc = losses.bc_loss(pred.float(), b["act"][:, cur], mask, self.discrete)
            q_term = None
            if v.q_learning:
                with frozen(self.critic):
                    q_term = losses.q_improvement(self._value_of(self.critic, b["obs"][:, cur], pred), mask)
            p_loss = losses.policy_loss(bc, q_term, tr.lambda_bc)
        self._step(self.policy_opt, p_loss, self.policy.parameters(), tr.grad_clip)
        self.policy_sched.step()
        metrics.update(bc_loss=bc.item(), policy_loss=p_loss.item(), lr=self.policy_sched.get_last_lr()[0])
        if q_term is not None:
            metrics["q_term"] = q_term.item()
        if v.q_learning:
            self.polyak()
        return metrics

    @torch.no_grad()
    def polyak(self) -> None:
        """θ' ← ρθ' + (1 − ρ)θ for the target policy and both target critics."""
        w = 1.0 - self.spec.train.target_rho
        for tgt, src in ((self.policy_target, self.policy), (self.critic_target, self.critic)):
            torch._foreach_lerp_(list(tgt.parameters()), list(src.parameters()), w)

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        return {k: m.state_dict() for k, m in {**self.modules, **self.optims}.items()}

    def load_state_dict(self, state: dict) -> None:
        for k, m in {**self.modules, **self.optims}.items():
            m.load_state_dict(state[k])
