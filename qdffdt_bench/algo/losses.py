"""Loss functions and Bellman targets, each the paper's equation as a pure function.

Masks are float tensors of 1 (valid step) / 0 (padding); every mean is over valid entries.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    return (x * mask).sum() / mask.sum().clamp_min(1.0)


def expectile_loss(u: torch.Tensor, sigma: float) -> torch.Tensor:
    """Eq. 1-2: E[|σ − 1(u < 0)| u²] with u = R̂ − V(s)."""
    weight = torch.abs(sigma - (u < 0).float())
    return (weight * u.pow(2)).mean()


def alpha_loss(alpha: torch.Tensor, v: torch.Tensor, rtg: torch.Tensor, temperature: float) -> torch.Tensor:
    """Eq. 3: E[α_ω(s) · max(V_ψ(s) − R̂, 0) / T], V frozen (detached)."""
    return (alpha * torch.relu(v.detach() - rtg) / temperature).mean()


def alpha_hat(alpha_raw: torch.Tensor, alpha_min: float) -> torch.Tensor:
    """α̂(s) = α_min + (1 − α_min) α_ω(s), the weight of the sequence branch."""
    return alpha_min + (1.0 - alpha_min) * alpha_raw


def bc_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, discrete: bool) -> torch.Tensor:
    """Eq. 6: masked MSE over the K positions (mean over action dimensions, as CORL/QT do);
    cross-entropy for discrete actions."""
    if discrete:
        ce = F.cross_entropy(pred.flatten(0, -2).float(), target.flatten(), reduction="none")
        return masked_mean(ce.view_as(mask), mask)
    return masked_mean((pred - target).pow(2).mean(-1), mask)


def nstep_targets(
    rew: torch.Tensor, step_mask: torch.Tensor, last_term: torch.Tensor, q_boot: torch.Tensor, gamma: float
) -> torch.Tensor:
    """Eq. 7 (n-step): for each valid position m < L of the window,

        Q̂_m = Σ_{j=m}^{L-1} γ^{j−m} r_j + γ^{L−m} (1 − d_{L−1}) min_i Q'_i(s_L, â_L),

    where L is the number of valid steps (L = K unless the trajectory ends inside the window —
    then the bootstrap is the state after its last step, and d is its termination flag).

    Args: rew, step_mask (B, K); last_term, q_boot (B,). Returns (B, K), 0 at padding.
    """
    K = rew.shape[1]
    boot = (1.0 - last_term) * q_boot
    running, out = boot, []
    for m in range(K - 1, -1, -1):
        nxt_valid = step_mask[:, m + 1] if m + 1 < K else torch.zeros_like(boot)
        # at m = L−1 the continuation is the bootstrap; before it, the return from m+1 on
        cont = torch.where(nxt_valid > 0, running, boot)
        running = step_mask[:, m] * (rew[:, m] + gamma * cont)
        out.append(running)
    return torch.stack(out[::-1], dim=1)


def onestep_targets(rew: torch.Tensor, term: torch.Tensor, q_next: torch.Tensor, gamma: float) -> torch.Tensor:
    """Eq. 7 (1-step): Q̂_m = r_m + γ (1 − d_m) min_i Q'_i(s_{m+1}, â_{m+1})."""
    return rew + gamma * (1.0 - term) * q_next


def critic_loss(q1: torch.Tensor, q2: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Eq. 7: Σ_i ‖Q̂_m − Q_φi(s_m, a_m)‖² over the valid window positions."""
    t = target.detach()
    return masked_mean((q1 - t).pow(2), mask) + masked_mean((q2 - t).pow(2), mask)


def q_improvement(q: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """The Q term of Eq. 8 with TD3+BC normalisation: −E[Q(s_i, π(τ)_i)] / E|Q|.detach()."""
    return -masked_mean(q, mask) / masked_mean(q.abs(), mask).detach().clamp_min(1e-6)


def policy_loss(bc: torch.Tensor, q_term: torch.Tensor | None, lam: float, q_weight: float = 1.0) -> torch.Tensor:
    """Eq. 8: L_π = λ · L_BC + w · L_Q (λ weights the BC term; w = 1 in the paper, :func:`q_weight` under the
    warm-up / ramp options); variants without Q: L_BC alone. (1.0 · L_Q is L_Q exactly: the paper's runs are
    unchanged.)"""
    return bc if q_term is None else lam * bc + q_weight * q_term


def q_weight(step: int, warmup: int, ramp: int) -> float:
    """w(step) of the Q term (its warm-up and ramp options; the paper: 1 always): 0 for the first ``warmup``
    policy steps, then rising linearly to 1 over ``ramp`` steps: w = clip((step − warmup + 1) / ramp, 0, 1) for 0-based
    ``step`` (the first ramp step already pushes a little), 1 when ``ramp`` = 0 past the warm-up."""
    if step < warmup:
        return 0.0
    if ramp == 0:
        return 1.0
    return min(1.0, (step - warmup + 1) / ramp)
