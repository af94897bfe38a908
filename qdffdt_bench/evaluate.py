"""Rollouts with multi-candidate RTG inference (Algorithm 1, end; DESIGN §2.7).

Each of E parallel environments (a gymnasium ``SyncVectorEnv``, same-step autoreset) carries M
RTG candidates, each with its own RTG history, decremented by the reward each step. Every step
runs the policy once on all E·M rows, scores each candidate's action with min_i Q'_i(s_t, ã^i),
and acts with the argmax per environment. Variants without Q use the first target only (M = 1).

Contexts are right-padded buffers of K positions, read at each row's last valid position — the
same layout training uses, so the causal mask hides the padding.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch

from .scores import episode_scores


def candidate_rtgs(eval_spec, rtg_scale: float, m: int, gen: torch.Generator) -> torch.Tensor:
    """M initial RTGs (scaled): the targets tiled, with N(0, noise²) on rows beyond len(targets)."""
    targets = torch.tensor(eval_spec.targets, dtype=torch.float32) / rtg_scale
    rows = targets.repeat(m // len(targets) + 1)[:m].clone()
    if m > len(targets) and eval_spec.candidate_noise > 0:
        rows[len(targets):] += eval_spec.candidate_noise * torch.randn(m - len(targets), generator=gen)
    return rows


def candidate_values(learner, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """min_i Q'_i(s, ã) for each row (target critics, as in Algorithm 1)."""
    if learner.discrete:
        return learner.critic_target.min(obs).float().gather(-1, actions.unsqueeze(-1)).squeeze(-1)
    return learner.critic_target.min(obs, actions).float()


def select_candidates(actions: torch.Tensor, q: torch.Tensor | None) -> torch.Tensor:
    """a_t = argmax_i q[e, i] per environment e; the first candidate when there is no Q.

    Args: actions (E, M, ...), q (E, M) or None. Returns (E, ...).
    """
    best = torch.zeros(actions.shape[0], dtype=torch.long, device=actions.device) if q is None else q.argmax(1)
    return actions[torch.arange(actions.shape[0], device=actions.device), best]


def make_vector_env(suite, spec, n_envs: int) -> gym.vector.VectorEnv:
    def make():
        return gym.wrappers.TimeLimit(suite.make_env(spec), spec.eval.horizon)

    return gym.vector.SyncVectorEnv([make] * n_envs, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)


@torch.no_grad()
def evaluate(learner, suite, spec, normalizer, seed: int, episodes: int | None = None, progress=None) -> dict:
    """Run ``episodes`` episodes; returns per-episode returns, successes and scores."""
    es, K, v = spec.eval, learner.K, spec.variant
    episodes = episodes or es.episodes
    E = min(es.n_envs, episodes)
    M = es.n_candidates if v.q_learning else 1
    quota = np.array([episodes // E + (i < episodes % E) for i in range(E)])
    dev, policy = learner.device, learner.policy
    gen = torch.Generator().manual_seed(seed)
    was_training = policy.training
    policy.eval()
    env = make_vector_env(suite, spec, E)
    obs_np, _ = env.reset(seed=[seed * 1000 + i for i in range(E)])

    def norm(o):
        return torch.as_tensor(normalizer.apply(np.asarray(o)), device=dev)

    first = norm(obs_np)
    obs_buf = torch.zeros((E, K, *first.shape[1:]), dtype=first.dtype, device=dev)
    rtg_buf = torch.zeros((E, M, K), device=dev)
    ts_buf = torch.zeros((E, K), dtype=torch.long, device=dev)
    alpha_buf = torch.zeros((E, K), device=dev)
    act_buf = torch.zeros((E, K), dtype=torch.long, device=dev) if learner.discrete else \
        torch.zeros((E, K, policy.head.out_features), device=dev)
    length = torch.ones(E, dtype=torch.long, device=dev)
    t = np.zeros(E, dtype=np.int64)
    ep_ret = np.zeros(E)
    done = np.zeros(E, dtype=np.int64)
    returns: list[float] = []
    successes: list[bool] = []

    def start(i: int, o: torch.Tensor) -> None:
        obs_buf[i].zero_()
        rtg_buf[i].zero_()
        ts_buf[i].zero_()
        alpha_buf[i].zero_()
        act_buf[i].zero_()
        obs_buf[i, 0] = o
        rtg_buf[i, :, 0] = candidate_rtgs(es, spec.data.rtg_scale, M, gen).to(dev)
        alpha_buf[i, 0] = learner.alpha_hat(o.unsqueeze(0))[0]
        length[i], t[i], ep_ret[i] = 1, 0, 0.0

    for i in range(E):
        start(i, first[i])
    task = progress.add_task(f"eval {spec.suite}/{spec.task}", total=episodes, info="") if progress else None
    rows = torch.arange(E * M, device=dev)
    env_rows = torch.arange(E, device=dev)
    while (done < quota).any():
        last = (length - 1).repeat_interleave(M)
        out = policy(
            obs_buf.repeat_interleave(M, 0), rtg_buf.reshape(E * M, K), ts_buf.repeat_interleave(M, 0),
            alpha_buf.repeat_interleave(M, 0), act_buf.repeat_interleave(M, 0) if v.action_tokens else None,
        )[rows, last].float()
        s_now = obs_buf[env_rows, length - 1]
        if learner.discrete:
            if es.sample_discrete:
                cand = torch.multinomial(torch.softmax(out, -1).cpu(), 1, generator=gen).squeeze(-1).to(dev)
            else:
                cand = out.argmax(-1)
        else:
            cand = out
        q = candidate_values(learner, s_now.repeat_interleave(M, 0), cand).view(E, M) if M > 1 else None
        action = select_candidates(cand.view(E, M, *cand.shape[1:]), q)
        obs_np, rew, term, trunc, info = env.step(action.cpu().numpy())
        new_obs = norm(obs_np)
        alpha_new = learner.alpha_hat(new_obs)
        ended = term | trunc
        final_info = info.get("final_info", {})
        ep_ret += rew
        for i in np.flatnonzero(ended):
            if done[i] < quota[i]:
                returns.append(float(ep_ret[i]))
                ok = "success" in final_info and final_info.get("_success", np.ones(E, bool))[i]
                successes.append(bool(final_info["success"][i]) if ok else False)
                if task is not None:
                    progress.advance(task)
            done[i] += 1
            start(i, new_obs[i])  # same-step autoreset: obs is the next episode's first
        live = torch.as_tensor(~ended, device=dev)
        if live.any():  # vectorised context update of the environments that go on
            last = length - 1
            act_buf[env_rows[live], last[live]] = action[live].to(act_buf.dtype)
            spent = torch.as_tensor(suite.rtg_reward(spec, np.asarray(rew)), dtype=torch.float32, device=dev)
            new_rtg = rtg_buf[env_rows, :, last] - spent[:, None] / spec.data.rtg_scale
            slide = live & (length == K)
            if slide.any():
                for buf in (obs_buf, ts_buf, alpha_buf, act_buf):
                    buf[slide] = torch.roll(buf[slide], -1, 1)
                rtg_buf[slide] = torch.roll(rtg_buf[slide], -1, 2)
            length = torch.where(live & (length < K), length + 1, length)
            t[~ended] += 1
            r, j = env_rows[live], (length - 1)[live]
            obs_buf[r, j] = new_obs[live]
            rtg_buf[r, :, j] = new_rtg[live]
            ts_buf[r, j] = torch.as_tensor(np.minimum(t, spec.model.max_timestep), device=dev)[live]
            alpha_buf[r, j] = alpha_new[live].to(alpha_buf.dtype)
            act_buf[r, j] = 0
    env.close()
    if task is not None:
        progress.remove_task(task)
    policy.train(was_training)
    scores = episode_scores(returns, successes, es)
    return {
        "returns": [float(x) for x in returns],
        "successes": successes,
        "scores": [float(x) for x in scores],
        "score_mean": float(np.mean(scores)),
        "return_mean": float(np.mean(returns)),
    }
