"""What a trained toy policy does at D (a probe of Table 1).

At D the two data trajectories disagree: after B, C (A-B-C-D-K) the data go down with R̂_D = 1; after
I, J (A-I-J-D-E) they go up with R̂_D = 10. A rollout conditioned on 20 that went A-B-C reaches D with
R̂_D = 20 − 10 = 10, a pairing the data never show. The probe asks the policy for P(up at D) in all four
pairings of history × R̂_D, so one can see whether it follows the history (the paper's reading of DT) or
the RTG token.

The context is the one a rollout builds: the last K steps of A-B-C-D or A-I-J-D, RTG tokens consistent
with R̂_D (R̂ before D = R̂_D + the reward of C→D on the upper branch, R̂_D on the lower), timesteps 1..3.
Action tokens (``dt``, ``qt``) on the either-way arrows are averaged over both labels when the data drew
them uniformly, and are the fixed labels otherwise.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import torch

from .env import DOWN, UP, one_hot

HISTORIES = {"B,C": "ABCD", "I,J": "AIJD"}
RTG_AT_D = (10.0, 1.0)


def _contexts(path: str, rtg_d: float, reward_cd: float, labels: str, K: int):
    """Every (obs, rtg, timestep, actions) context of the last K steps of ``path`` ending at D, one per
    labelling of the either-way arrows (one context for fixed labels)."""
    from .suite import FIXED_LABELS

    rtg = {"A": rtg_d + (reward_cd if path[1] == "B" else 0.0)}
    for s in path[1:]:
        rtg[s] = rtg_d if s == "D" else rtg["A"]
    first = {"B": UP, "I": DOWN}[path[1]]  # the arrow out of A fixes its action
    either = list(path[1:3])
    choices = [[FIXED_LABELS[s]] for s in either] if labels == "fixed" else [[UP, DOWN]] * len(either)
    for combo in itertools.product(*choices):
        acts = [first, *combo, 0]  # the action at D is never seen by its own prediction (causal mask)
        idx = list(range(len(path)))[-K:]
        yield (np.stack([one_hot(path[i]) for i in idx]), np.array([rtg[path[i]] for i in idx], np.float32),
               np.array(idx), np.array([acts[i] for i in idx]))


@torch.no_grad()
def p_up_at_d(run_dir: str | Path) -> dict[str, float]:
    """P(up at D) of the run's final policy, keyed "history|R̂_D" (e.g. "B,C|10"), four entries."""
    from qdffdt_bench import load

    agent = load(run_dir)
    ln, spec = agent.learner, agent.spec
    opts = agent.suite.options(spec)
    if opts.observation != "onehot":
        raise ValueError(f"{run_dir}: the probe reads one-hot toy runs (options.observation = {opts.observation!r})")
    out = {}
    ln.policy.eval()
    for (name, path), rtg_d in itertools.product(HISTORIES.items(), RTG_AT_D):
        probs = []
        for obs, rtg, ts, acts in _contexts(path, rtg_d, opts.reward_cd, opts.labels, ln.K):
            o = torch.as_tensor(agent.normalizer.apply(obs), device=ln.device)[None]
            r = torch.as_tensor(rtg / spec.data.rtg_scale, device=ln.device)[None]
            t = torch.as_tensor(ts, device=ln.device)[None]
            a = torch.as_tensor(acts, device=ln.device)[None]
            read = torch.tensor([o.shape[1] - 1], device=ln.device)
            logits = ln.policy(o, r, t, ln.alpha_hat(o), a if spec.variant.action_tokens else None, read=read)
            probs.append(torch.softmax(logits.float(), -1)[0, UP].item())
        out[f"{name}|{rtg_d:g}"] = float(np.mean(probs))
    return out
