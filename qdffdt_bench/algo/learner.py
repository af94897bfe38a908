"""The QDFFDT learner: networks, optimisers, one update of each stage and inference (the *how*).

Algorithm 1, App. A.1. Stage 1 fits V (Eq. 2), stage 2 fits α (Eq. 3) against the frozen V; both
are then frozen. Stage 3, per step: the twin critics on the n-step or 1-step target (Eq. 7), then
the policy on λ·BC − Q/mean|Q| (Eq. 8), then Polyak averaging of the target policy and target
critics. :meth:`Learner.act` is Algorithm 1's inference step over E envs × M RTG candidates. The
trainer (:mod:`qdffdt_bench.run.trainer`) decides when each runs.

α̂ has one owner, :meth:`Learner.alpha_hat`: the frozen alpha network (or the variant's constant)
applied to the observations of a batch in training and of the context at evaluation. Its output for
every dataset observation is computed once when α̂ freezes (:meth:`Learner.dataset_alpha_hat`, the
trainer's call); stage-3 batches then carry those values (``Batch.alpha``) and :meth:`Learner.update`
runs the alpha network only on batches that do not. The V network takes no part in stage 3.

Choices the paper leaves open, and deviations (also in docs/method.md):
- the target policy runs in eval mode (no dropout) so the bootstrap action is deterministic
  (QT's EMA copy keeps dropout on);
- the policy's Q term and inference use min(Q1, Q2) (QT flips a coin between the critics);
- discrete actions: Q(s, ·) heads; the Q term is E_{a∼softmax π}[min_i Q_i(s, a)], the bootstrap is
  E_{a∼softmax π'}[min_i Q'_i(s', a)]; no conservatism term is added (none in the paper);
- optimiser: AdamW with the spec's weight decay (0 = Adam, as Table 4; torch's fused kernel), linear warm-up, then
  constant or cosine decay to lr_floor·lr at lr_decay_steps (0 = train.steps);
- ``train.q_source = "exact"`` (a toy option, Table 1's QT rows): the suite's Q* replaces the critics.
"""

from __future__ import annotations

import contextlib
import copy
import math
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import torch
import torch.nn.functional as F

from ..data.trajectories import Batch, StateBatch
from ..nn.policy import Policy
from ..nn.value import AlphaNetwork, TwinCritic, VNetwork
from ..util import precision
from ..util.errors import BenchError
from . import losses

if TYPE_CHECKING:
    import gymnasium as gym

    from ..contract.registry import Registry
    from ..contract.suite import Suite
    from ..data.trajectories import Dataset, FlatData
    from ..nn.encoders import Encoder
    from ..specs.schema import TaskSpec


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


FUSED_DEVICES = ("cpu", "cuda")  # where torch has a fused Adam kernel


def adam(cls: type[torch.optim.Adam] | type[torch.optim.AdamW], params: Iterable[torch.nn.Parameter],
         device: torch.device, **kwargs: Any) -> torch.optim.Optimizer:
    """``cls`` (Adam or AdamW) on torch's fused kernel where the device has one (else the multi-tensor path):
    one kernel over every parameter instead of a dozen ops per parameter (torch's default on CPU is the
    per-parameter loop). The same update rule; it rounds differently from the loop, within fp32 rounding
    (tests/unit/test_learner.py). On a cpu-preset qdffdt step (maze2d/umaze, 1 thread, AVX2 EPYC) the fused
    kernel took 0.95× the step time of the multi-tensor path (interleaved blocks)."""
    if device.type in FUSED_DEVICES:
        return cls(params, fused=True, **kwargs)
    return cls(params, foreach=True, **kwargs)


def use_fused_kernel(opt: torch.optim.Optimizer, device: torch.device) -> None:
    """After ``load_state_dict`` (which restores the saved groups' flags): back on the kernel :func:`adam` picks
    for ``device``, so a run resumed from a checkpoint of another kernel (an older one's multi-tensor path, or a
    fused one moved to a device without the fused kernel) steps as a fresh one. The fused kernel wants each
    state's ``step`` as a float32 tensor on its parameter's device; ``load_state_dict`` moves it there only when
    the saved group was fused, so it is moved here."""
    fused = device.type in FUSED_DEVICES
    for g in opt.param_groups:
        g["foreach"], g["fused"] = (None, True) if fused else (True, None)
        if fused:
            for p in g["params"]:
                state = opt.state.get(p, {})
                if isinstance(state.get("step"), torch.Tensor):
                    state["step"] = state["step"].to(device=p.device, dtype=torch.float32)


@contextlib.contextmanager
def frozen(parameters: Iterable[torch.nn.Parameter]):
    """These parameters take no gradient inside the block (the critics in the actor step)."""
    params = [p for p in parameters if p.requires_grad]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in params:
            p.requires_grad_(True)


class Learner:
    """The learner of every variant, DT included (the variant's structure says which networks it has): the
    networks and optimisers, one update of each stage (Eq. 2, 3, 6-8), ``alpha_hat``, ``act`` over E envs × M
    candidates, and save/load. The trainer decides when each runs."""

    def __init__(self, spec: TaskSpec, obs_shape: Sequence[int], action_dim: int, discrete: bool,
                 encoder_factory: Callable[[tuple[int, ...], int], Encoder], device: str | torch.device = "cpu",
                 action_low: Sequence[float] | np.ndarray | None = None,
                 action_high: Sequence[float] | np.ndarray | None = None,
                 exact_q: Callable[[torch.Tensor], torch.Tensor] | None = None):
        """``exact_q``: for ``train.q_source = "exact"``, the suite's Q*(s, ·) (a function of normalised
        observations (..., *obs_shape) → (..., A)); it replaces the twin critics, which are then neither
        built nor trained (discrete actions only)."""
        self.spec, self.device, self.discrete, self.action_dim = spec, torch.device(device), discrete, action_dim
        # what a checkpoint needs besides the spec to rebuild this learner (see load())
        self.init_args = {"obs_shape": list(obs_shape), "action_dim": action_dim, "discrete": discrete,
                          "action_low": None if action_low is None else [float(x) for x in action_low],
                          "action_high": None if action_high is None else [float(x) for x in action_high]}
        m, v, tr = spec.model, spec.variant, spec.train
        self.K = m.context_len
        # "auto" resolves to fp32 (until bf16 is shown harmless for learning); explicit bf16 where it is not
        # native fails here, in one line (precision.py)
        self.precision = precision.of_spec(spec, self.device)
        self.autocast_dtype = precision.autocast_dtype(self.precision["train"])
        self.eval_autocast_dtype = precision.autocast_dtype(self.precision["eval"])

        def enc():
            return encoder_factory(tuple(obs_shape), m.embed_dim)

        self.policy = Policy(
            enc(), action_dim, discrete, use_global=v.use_global, use_local=v.use_local,
            action_tokens=v.action_tokens, embed_dim=m.embed_dim, n_layers=m.n_layers, n_heads=m.n_heads,
            dropout=m.dropout, activation=m.activation, mlp_hidden=m.mlp_hidden, mlp_layers=m.mlp_layers,
            fusion=m.fusion, max_timestep=m.max_timestep, action_low=action_low, action_high=action_high,
        ).to(self.device)
        self.policy_opt = adam(torch.optim.AdamW, self.policy.parameters(), self.device, lr=tr.lr, betas=tr.betas,
                               weight_decay=tr.weight_decay)
        self.policy_sched = torch.optim.lr_scheduler.LambdaLR(
            self.policy_opt, _lr_lambda(tr.warmup_steps, tr.lr_decay_steps or tr.steps, tr.lr_schedule, tr.lr_floor))
        self.modules: dict[str, torch.nn.Module] = {"policy": self.policy}
        self._compiled_policy = None  # eval.compile's wrapper (_inference_policy)
        self.last_pick: tuple[torch.Tensor, torch.Tensor | None] | None = None  # act's last picks and Q
        self.optims: dict[str, Any] = {"policy_opt": self.policy_opt, "policy_sched": self.policy_sched}
        self.exact = v.q_learning and tr.q_source == "exact"
        if self.exact:  # Table 1's QT rows: Q assigned by dynamic programming, no value learning
            if not discrete or exact_q is None:
                raise BenchError(f"train.q_source = 'exact' needs a discrete-action suite that defines exact_q "
                                 f"(suite '{spec.suite}' {'does not' if discrete else 'has continuous actions'})")
            self.critic = self.critic_target = ExactCritic(exact_q)
        elif v.q_learning:  # VARIANT: Q-augmented variants (qdffdt, qrc-*)
            self.critic = TwinCritic(enc, action_dim, discrete, m.critic_hidden, m.critic_layers).to(self.device)
            self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
            self.policy_target = copy.deepcopy(self.policy).requires_grad_(False).eval()
            self.critic_opt = adam(torch.optim.Adam, self.critic.parameters(), self.device, lr=tr.critic_lr)
            self.modules.update(critic=self.critic, critic_target=self.critic_target,
                                policy_target=self.policy_target)
            self.optims["critic_opt"] = self.critic_opt
            # Polyak's (target, source) parameter lists, made once: walking the module trees every step cost
            # more than the lerp itself at the small presets (the lists hold the same tensors a checkpoint loads into)
            self._polyak_pairs: list[tuple[list[torch.Tensor], list[torch.Tensor]]] = [
                (list(tgt.parameters()), list(src.parameters()))
                for tgt, src in ((self.policy_target, self.policy), (self.critic_target, self.critic))]
        if v.alpha == "learned":  # VARIANT: learned α̂ (qdffdt, dffdt)
            self.vnet = VNetwork(enc(), m.value_hidden).to(self.device)
            self.alphanet = AlphaNetwork(enc(), m.alpha_hidden).to(self.device)
            self.v_opt = adam(torch.optim.Adam, self.vnet.parameters(), self.device, lr=spec.value.lr)
            self.alpha_opt = adam(torch.optim.Adam, self.alphanet.parameters(), self.device, lr=spec.value.lr)
            self.modules.update(vnet=self.vnet, alphanet=self.alphanet)
            self.optims.update(v_opt=self.v_opt, alpha_opt=self.alpha_opt)

    # ------------------------------------------------------------------ helpers
    def autocast(self, inference: bool = False):
        """bf16 autocast where ``train.precision`` (or, for ``inference``, ``eval.precision``) asks for it."""
        dtype = self.eval_autocast_dtype if inference else self.autocast_dtype
        if dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(self.device.type, dtype=dtype)

    @torch.no_grad()
    def alpha_hat(self, obs: torch.Tensor) -> torch.Tensor:
        """α̂(s) = α_min + (1 − α_min)·α_ω(s) (Eq. 3, frozen after stage 2) or the variant's constant, for
        (normalised) observations of any leading shape; fp32, outside autocast."""
        v = self.spec.variant
        if v.alpha == "learned":
            return losses.alpha_hat(self.alphanet(obs), self.spec.value.alpha_min)
        lead = obs.shape[: obs.dim() - self.policy.encoder.obs_ndim]
        return torch.full(lead, cast(float, v.alpha_fixed), device=obs.device)  # set when alpha = "fixed" (VariantSpec)

    @torch.no_grad()
    def dataset_alpha_hat(self, flat: FlatData, chunk: int = 4096) -> np.ndarray:
        """α̂ of every observation of ``flat`` (a :class:`~qdffdt_bench.data.trajectories.FlatData`; frames
        stacked as the networks see them), (rows,) float32, in forwards of ``chunk`` rows.

        These values stand in for a stage-3 batch's own forward of the same network. They agree with it to
        fp32 rounding, not bit for bit: a matrix product's rounding depends on the row count and on the
        kernels the CPU picks (MKL's and oneDNN's panels differ between AVX2, AVX-512 and AMX). So a run
        computes its table once and keeps it in its checkpoints (the trainer), and the training path never
        mixes the table with per-batch forwards."""
        n = len(flat.obs)
        out = np.empty(n, np.float32)
        for lo in range(0, n, chunk):
            obs = torch.tensor(flat.observations(np.arange(lo, min(n, lo + chunk))), device=self.device)
            out[lo:lo + len(obs)] = self.alpha_hat(obs).float().cpu().numpy()
        return out

    @staticmethod
    def _params(opt: torch.optim.Optimizer) -> list[torch.nn.Parameter]:
        """The parameters ``opt`` steps (its one group): the module's, without walking its tree again."""
        return opt.param_groups[0]["params"]

    def _step(self, opt: torch.optim.Optimizer, loss: torch.Tensor, clip: float | None):
        opt.zero_grad(set_to_none=True)
        loss.backward()
        norm = torch.nn.utils.clip_grad_norm_(self._params(opt), clip) if clip else None
        opt.step()
        return norm

    # ------------------------------------------------------------------ stages 1-2
    def update_v(self, batch: StateBatch) -> float:
        b = batch.to(self.device)
        with self.autocast():
            u = b.rtg - self.vnet(b.obs).float()
            loss = losses.expectile_loss(u, self.spec.value.sigma)
        self._step(self.v_opt, loss, None)
        return loss.item()

    def update_alpha(self, batch: StateBatch) -> float:
        b = batch.to(self.device)
        with self.autocast():
            with torch.no_grad():
                v = self.vnet(b.obs).float()
            loss = losses.alpha_loss(self.alphanet(b.obs).float(), v, b.rtg, self.spec.value.temperature)
        self._step(self.alpha_opt, loss, None)
        return loss.item()

    # ------------------------------------------------------------------ stage 3
    def q_targets(self, b: Batch, alpha: torch.Tensor | None = None) -> torch.Tensor:
        """Eq. 7 targets for the K window positions; one target-policy forward of the shifted window.
        ``alpha``: α̂ of the window's K+1 observations (computed here when not given)."""
        K, tr = self.K, self.spec.train
        nxt = slice(1, K + 1)
        alpha = self.alpha_hat(b.obs) if alpha is None else alpha
        window = (b.obs[:, nxt], b.rtg[:, nxt], b.timestep[:, nxt], alpha[:, nxt],
                  b.act[:, nxt] if self.spec.variant.action_tokens else None)
        with torch.no_grad(), self.autocast():
            if tr.bellman == "nstep":
                L = b.step_mask[:, :K].sum(1).long().clamp_min(1)
                bi = torch.arange(L.shape[0], device=L.device)
                # the bootstrap reads one position per row (L − 1 of the shifted window): the target policy's
                # last layer and head run there alone (Policy.features' read=)
                a_boot = self.policy_target(*window, read=L - 1).float()
                q_boot = self._value_of(self.critic_target, b.obs[bi, L], a_boot)
                y = losses.nstep_targets(b.rew[:, :K], b.step_mask[:, :K], b.term[bi, L - 1], q_boot, tr.gamma)
            else:
                q_next = self._value_of(self.critic_target, b.obs[:, nxt], self.policy_target(*window).float())
                y = losses.onestep_targets(b.rew[:, :K], b.term[:, :K], q_next, tr.gamma)
        return y.float()

    def _value_of(self, critic: TwinCritic | ExactCritic, obs: torch.Tensor, policy_out: torch.Tensor) -> torch.Tensor:
        """min_i Q_i(s, π(τ)): at the action (continuous) or in expectation under softmax π (discrete)."""
        if self.discrete:
            return (F.softmax(policy_out.float(), -1) * critic.min(obs).float()).sum(-1)
        return critic.min(obs, policy_out).float()

    def update(self, batch: Batch, diagnose: bool = False) -> dict[str, float]:
        """One stage-3 update (critics, then policy, then Polyak). ``diagnose`` (the trainer's log steps) also
        measures ‖∇(λ·L_BC)‖ and ‖∇(w·L_Q)‖ on the policy's parameters (``grad_bc``, ``grad_q``: which term
        steers the policy; two extra backward passes that leave the update itself untouched)."""
        b = batch.to(self.device)
        K, tr, v = self.K, self.spec.train, self.spec.variant
        cur = slice(0, K)
        mask = b.step_mask[:, cur]
        # (B, K+1), frozen: from the sampler's table once the trainer has computed it (the same values)
        alpha = self.alpha_hat(b.obs) if b.alpha is None else b.alpha
        metrics: dict[str, float] = {}
        if v.q_learning and not self.exact:
            y = self.q_targets(b, alpha)
            with self.autocast():
                q1, q2 = self.critic(b.obs[:, cur], None if self.discrete else b.act[:, cur])
                if self.discrete:
                    idx = b.act[:, cur].unsqueeze(-1)
                    q1, q2 = q1.gather(-1, idx).squeeze(-1), q2.gather(-1, idx).squeeze(-1)
                c_loss = losses.critic_loss(q1.float(), q2.float(), y, mask)
            self._step(self.critic_opt, c_loss, tr.grad_clip)
            metrics.update(critic_loss=c_loss.item(), q_mean=losses.masked_mean(q1.detach().float(), mask).item())
        with self.autocast():
            pred = self.policy(b.obs[:, cur], b.rtg[:, cur], b.timestep[:, cur], alpha[:, cur],
                               b.act[:, cur] if v.action_tokens else None)
            bc = losses.bc_loss(pred.float(), b.act[:, cur], mask, self.discrete)
            q_term = None
            # the scheduler has stepped once per policy update so far (resumed with it): this update's index
            w = losses.q_weight(self.policy_sched.last_epoch, tr.q_warmup_steps, tr.q_ramp_steps)
            if v.q_learning and w > 0:
                with frozen(self.critic.parameters()):
                    q_term = losses.q_improvement(self._value_of(self.critic, b.obs[:, cur], pred), mask)
            if v.q_learning and q_term is None:  # the warm-up (w = 0): the critics train, the policy takes λ·BC
                p_loss = tr.lambda_bc * bc
            else:
                p_loss = losses.policy_loss(bc, q_term, tr.lambda_bc, w)
        if diagnose and q_term is not None:
            params = self._params(self.policy_opt)
            for name, term in (("grad_bc", tr.lambda_bc * bc), ("grad_q", w * q_term)):
                grads = torch.autograd.grad(term, params, retain_graph=True, allow_unused=True)
                metrics[name] = float(torch.linalg.vector_norm(
                    torch.stack([torch.linalg.vector_norm(g.float()) for g in grads if g is not None])))
        self._step(self.policy_opt, p_loss, tr.grad_clip)
        self.policy_sched.step()
        metrics.update(bc_loss=bc.item(), policy_loss=p_loss.item(), lr=float(self.policy_sched.get_last_lr()[0]))
        if q_term is not None:
            metrics["q_term"] = q_term.item()
        if v.q_learning and (tr.q_warmup_steps or tr.q_ramp_steps):
            metrics["q_weight"] = w
        if v.q_learning and not self.exact:
            self.polyak()
        return metrics

    @torch.no_grad()
    def polyak(self) -> None:
        """θ' ← ρθ' + (1 − ρ)θ for the target policy and both target critics."""
        w = 1.0 - self.spec.train.target_rho
        for tgt, src in self._polyak_pairs:
            # torch's fused in-place lerp; public, but not in torch's __all__
            torch._foreach_lerp_(tgt, src, w)  # pyright: ignore[reportPrivateImportUsage]

    # ------------------------------------------------------------------ inference (Algorithm 1, end)
    @torch.no_grad()
    def candidate_values(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """min_i Q'_i(s, ã) for each row (target critics, as in Algorithm 1)."""
        if self.discrete:
            return self.critic_target.min(obs).float().gather(-1, actions.unsqueeze(-1)).squeeze(-1)
        return self.critic_target.min(obs, actions).float()

    @torch.no_grad()
    def act(self, obs: torch.Tensor, rtg: torch.Tensor, timestep: torch.Tensor, actions: torch.Tensor,
            length: torch.Tensor, sample: bool = False, generator: torch.Generator | None = None,
            selection: str = "argmax", temperature: float = 1.0) -> torch.Tensor:
        """One inference step for E environments with M RTG candidates each, in one batched forward.

        Args: right-padded contexts ``obs`` (E, K, *obs_shape) (normalised), ``rtg`` (E, M, K) (scaled, one
        history per candidate), ``timestep`` (E, K), ``actions`` (E, K[, A]) (the action tokens of ``dt``),
        ``length`` (E,) valid positions; ``sample``: discrete actions drawn from the softmax (else argmax).
        Returns (E, ...) actions: per environment, the candidate whose action ã^i maximises
        min_i Q'_i(s_t, ã^i) (``selection = "argmax"``), one drawn from softmax(min-Q' / ``temperature``)
        (``"softmax"``, with ``generator``), or the first (``"first"``; also when there is one candidate or
        the variant has no critics): :func:`select_candidates`.
        """
        E, M, K = rtg.shape
        was_training = self.policy.training
        self.policy.eval()
        alpha = self.alpha_hat(obs)

        def rows(x: torch.Tensor):  # (E, ...) → (E·M, ...), candidate-major within each environment
            return x.repeat_interleave(M, 0)

        # read=: the policy computes only the position read (length − 1), not all K; repeat=: it encodes each
        # environment's observations once for its M candidates
        with self.autocast(inference=True):
            out = self._inference_policy()(obs, rtg.reshape(E * M, K), rows(timestep), rows(alpha),
                              rows(actions) if self.spec.variant.action_tokens else None, read=rows(length - 1),
                              repeat=M)
        self.policy.train(was_training)
        out = out.float()
        if not self.discrete:
            cand = out
        elif sample:
            cand = torch.multinomial(torch.softmax(out, -1).cpu(), 1, generator=generator).squeeze(-1).to(out.device)
        else:
            cand = out.argmax(-1)
        q = None
        if M > 1 and self.spec.variant.q_learning and selection != "first":
            s_now = obs[torch.arange(E, device=obs.device), length - 1]
            with self.autocast(inference=True):
                q = self.candidate_values(rows(s_now), cand).view(E, M)
        best = pick(q, E, selection, temperature, generator, cand.device)
        self.last_pick = (best, q)  # for the evaluation's critic diagnostics: each env's pick and its (E, M) Q
        return cand.view(E, M, *cand.shape[1:])[torch.arange(E, device=cand.device), best]

    def _inference_policy(self):
        """The policy as inference calls it: itself, or its ``torch.compile`` wrapper (``eval.compile``), made on
        first use; the wrapper shares the policy's parameters, so it always acts with the current weights."""
        if not self.spec.eval.compile:
            return self.policy
        if self._compiled_policy is None:
            self._compiled_policy = torch.compile(self.policy)
        return self._compiled_policy

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        return {k: m.state_dict() for k, m in {**self.modules, **self.optims}.items()}

    def load_state_dict(self, state: dict) -> None:
        for k, m in {**self.modules, **self.optims}.items():
            m.load_state_dict(state[k])
            if isinstance(m, torch.optim.Optimizer):
                use_fused_kernel(m, self.device)

    @classmethod
    def load(cls, run_dir: str | Path, registry: Registry | None = None, device: str = "cpu",
             checkpoint: Path | None = None) -> tuple[Learner, dict]:
        """The learner of a run directory's latest checkpoint (``checkpoint``: one it kept), and that checkpoint
        (which also holds the normaliser's state). ``registry`` resolves the spec's encoder (default: every
        installed plugin)."""
        from ..contract.registry import default_registry
        from ..store.runs import RunDir, restoring

        run = RunDir(run_dir)
        spec, ck = run.read_spec(), run.load_checkpoint(checkpoint)
        if ck is None or "learner_init" not in ck:
            raise BenchError(f"{run.path}: no checkpoint to load (checkpoint.pt is missing or predates "
                             "qdffdt-bench's load API)")
        encoder = (registry or default_registry()).encoders.get(spec.model.encoder)
        init = ck["learner_init"]
        exact_q = None
        if spec.train.q_source == "exact":
            exact_q = (registry or default_registry()).suite(spec.suite).exact_q(spec)
        path = checkpoint or run.file(run.CHECKPOINT)
        with restoring(path, "learner_init"):  # its sizes were bounded when read (summary.LearnerInit)
            learner = cls(spec, tuple(init["obs_shape"]), init["action_dim"], init["discrete"], encoder, device,
                          action_low=init["action_low"], action_high=init["action_high"], exact_q=exact_q)
        with restoring(path, "learner"):
            learner.load_state_dict(ck["learner"])
        return learner, ck


class ExactCritic(torch.nn.Module):
    """Stands in for :class:`TwinCritic` (and its target) when Q is given, not learned: ``min(obs)`` is the
    suite's Q*(s, ·) for every action (discrete). No parameters, so nothing to train or checkpoint."""

    def __init__(self, exact_q: Callable[[torch.Tensor], torch.Tensor]):
        super().__init__()
        self.exact_q = exact_q

    def min(self, obs: torch.Tensor, action: torch.Tensor | None = None) -> torch.Tensor:
        return self.exact_q(obs)


def pick(q: torch.Tensor | None, E: int, selection: str = "argmax", temperature: float = 1.0,
         generator: torch.Generator | None = None, device: torch.device | str = "cpu") -> torch.Tensor:
    """i* per environment (E,): argmax_i q[e, i] (Algorithm 1), a draw i* ~ softmax(q[e] / temperature)
    (``selection = "softmax"``, on the CPU with ``generator``), or 0 (``"first"``, and whenever q is None)."""
    if q is None or selection == "first":
        return torch.zeros(E, dtype=torch.long, device=device)
    if selection == "softmax":
        probs = torch.softmax(q.float().cpu() / temperature, dim=1)
        return torch.multinomial(probs, 1, generator=generator).squeeze(1).to(q.device)
    return q.argmax(1)


def select_candidates(actions: torch.Tensor, q: torch.Tensor | None, selection: str = "argmax",
                      temperature: float = 1.0, generator: torch.Generator | None = None) -> torch.Tensor:
    """a_t = ã^{i*} per environment, i* by :func:`pick`. Args: actions (E, M, ...), q (E, M) or None.
    Returns (E, ...)."""
    E = actions.shape[0]
    best = pick(q, E, selection, temperature, generator, actions.device)
    return actions[torch.arange(E, device=actions.device), best]


def build_learner(spec: TaskSpec, suite: Suite, dataset: Dataset, flat: FlatData, registry: Registry, device: str,
                  action_space: gym.Space) -> Learner:
    """The learner a run trains (and ``plan`` probes): the spec's networks for ``flat``'s observation shape and
    the dataset's actions, the tanh head scaled to the env's action bounds, the suite's exact Q where the spec
    asks for it (``train.q_source = "exact"``), the encoder from ``registry``."""
    low = high = None
    if not dataset.discrete:  # the tanh head is scaled to the env's action bounds
        box = cast("gym.spaces.Box", action_space)  # continuous actions: a Box (the dataset's checks)
        low, high = box.low, box.high
    exact_q = suite.exact_q(spec) if spec.train.q_source == "exact" else None
    return Learner(spec, flat.obs_shape, dataset.action_dim, dataset.discrete,
                  registry.encoders.get(spec.model.encoder), device, action_low=low, action_high=high,
                  exact_q=exact_q)
