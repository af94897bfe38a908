"""Evaluation throughput at each suite's paper settings (E envs × M RTG candidates, context K, the suite's
model sizes): env steps per second of the evaluation loop (``evaluate.Contexts`` + the vector env), with
randomly initialised networks (the speed does not depend on the weights), interleaved blocks in one process:

    full  every candidate's full K-position forward on its own copy of the context, indexed at the position
          read (what inference computed before issue 18: the baseline)
    fp32  ``QDFFDT.act`` as it runs now: one position read, each env's observations encoded once
    bf16  the same with ``eval.precision = "bf16"``
    bf16+compile  and with ``eval.compile = true`` (compiled before timing)

Where the CPU has no native bf16 (an AVX2-only one runs it hundreds of times slower) the bf16 modes give way
to ``fp32+compile``.

    python benchmarks/bench_eval.py [suite:task ...] [--steps 8] [--rounds 2] [--threads 2] [--preset cpu]

Prints env steps/s per mode and each against ``full`` (target at the paper settings: ≥ 3×), and where the fp32
loop's time goes: the policy (forward and candidate scoring), the envs, the context update. Env stepping is
included, as evaluation pays it; env construction is not. ``--preset cpu`` times the small presets the CPU
studies run (issue 33, item 4; Atari has no cpu preset and is skipped there).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch


def modes(native_bf16: bool) -> list[str]:
    return ["full", "fp32"] + (["bf16", "bf16+compile"] if native_bf16 else ["fp32+compile"])


DEFAULT = ["mujoco:hopper-medium", "maze2d:umaze", "antmaze:umaze", "kitchen:partial", "adroit:pen-human",
           "atari:breakout"]


def full_recompute(policy) -> None:
    """Make ``policy`` ignore ``read``/``repeat`` and compute what they shortcut: all K positions of
    every row, each row encoding its own copy of the observations, then the read position; its last
    transformer layer, too, runs at every token (session 10's ``queries`` shortcut undone)."""
    forward = policy.forward
    if policy.use_global:
        tf, tf_forward = policy.transformer, policy.transformer.forward
        tf.forward = lambda x, queries=None: tf_forward(x) if queries is None else tf_forward(x)[:, queries]

    def fwd(obs, rtg, timestep, alpha, actions=None, read=None, repeat=1):
        out = forward(obs.repeat_interleave(repeat, 0) if repeat > 1 else obs, rtg, timestep, alpha, actions)
        return out if read is None else out[torch.arange(len(read)), read]

    policy.forward = fwd


def learner_for(suite, spec, spaces, mode: str):
    from gymnasium import spaces as gspaces

    from qdffdt_bench.algo.learner import Learner
    from qdffdt_bench.contract.registry import default_registry

    obs_space, act_space = spaces
    discrete = isinstance(act_space, gspaces.Discrete)
    if mode not in ("full", "fp32"):
        spec = spec.model_copy(update={"eval": spec.eval.model_copy(update={
            "precision": mode.split("+")[0], "compile": mode.endswith("+compile")})})
    torch.manual_seed(0)
    ln = Learner(spec, obs_space.shape, int(act_space.n) if discrete else int(np.prod(act_space.shape)), discrete,
                default_registry().encoders.get(spec.model.encoder), "cpu",
                action_low=None if discrete else act_space.low, action_high=None if discrete else act_space.high)
    if mode == "full":
        full_recompute(ln.policy)
    return ln


def normalizer_for(spec, obs_space):
    from qdffdt_bench.contract.registry import default_registry
    from qdffdt_bench.data.normalizers import StandardNormalizer

    norm = default_registry().normalizers.get(spec.data.obs_normalizer)()
    if isinstance(norm, StandardNormalizer):  # no dataset here: unit statistics
        norm.mean, norm.std = np.zeros(obs_space.shape, np.float32), np.ones(obs_space.shape, np.float32)
    return norm


def start_contexts(ln, spec, env, norm, seed: int):
    """The evaluation's contexts for ``env``'s E envs, reset with seeds seed·1000 + i."""
    from qdffdt_bench.run.evaluate import Contexts, n_candidates

    E = env.num_envs
    obs_np, _ = env.reset(seed=[seed * 1000 + i for i in range(E)])
    first = torch.as_tensor(norm.apply(np.asarray(obs_np)))
    ctx = Contexts(ln, spec, E, n_candidates(spec), first[0], torch.Generator().manual_seed(seed))
    for i in range(E):
        ctx.start(i, first[i])
    return ctx


@torch.no_grad()
def loop_step(ctx, suite, spec, env, norm, clock=time.perf_counter) -> tuple[float, float, float]:
    """One batched step of the evaluation loop (E env steps); the ``clock`` seconds spent in the policy (``act``:
    the forward and the candidates' scoring), the envs and the context update with its normalisation."""
    t0 = clock()
    action = ctx.act()
    t1 = clock()
    obs_np, rew, term, trunc, _ = env.step(action.cpu().numpy())
    t2 = clock()
    ctx.push(action, suite.reward_units(spec, np.asarray(rew)), torch.as_tensor(norm.apply(np.asarray(obs_np))),
             term | trunc)
    return t1 - t0, t2 - t1, clock() - t2


def block(ln, suite, spec, env, norm, steps: int, seed: int, parts: dict | None = None) -> float:
    """Env steps per second over ``steps`` batched steps of the evaluation loop; ``parts``, if given, gains the
    seconds spent in the policy (``act``), the envs (``env``) and the context update (``push``)."""
    ctx = start_contexts(ln, spec, env, norm, seed)
    t = time.perf_counter()
    spent = {"act": 0.0, "env": 0.0, "push": 0.0}
    for _ in range(steps):
        for k, dt in zip(spent, loop_step(ctx, suite, spec, env, norm), strict=True):
            spent[k] += dt
    if parts is not None:
        for k, v in spent.items():
            parts[k] = parts.get(k, 0.0) + v
    return steps * env.num_envs / (time.perf_counter() - t)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("tasks", nargs="*", default=DEFAULT, help="suite:task (paper settings)")
    ap.add_argument("--steps", type=int, default=8, help="batched steps (E env steps each) per timed block")
    ap.add_argument("--rounds", type=int, default=2, help="interleaved blocks per mode")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--preset", default="paper", help="the suites' preset whose settings are timed (e.g. cpu; a "
                    "suite without it is skipped)")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    from qdffdt_bench.contract.registry import default_registry
    from qdffdt_bench.run.evaluate import make_vector_env, n_candidates
    from qdffdt_bench.util.precision import bf16_native, cpu_name

    registry = default_registry()
    ms = modes(bf16_native("cpu"))
    print(f"torch {torch.__version__}, {a.threads} threads; {a.rounds} interleaved blocks of {a.steps} batched steps "
          f"per mode, median env steps/s; preset {a.preset}; {cpu_name()}"
          + ("" if "bf16" in ms else "; bf16 is not native on this CPU: no bf16 modes"))
    print("| suite/task | E envs | M candidates | K | embed | full (before) | " + " | ".join(ms[1:]) + " | "
          + " | ".join(f"{m} / full" for m in ms[1:]) + " | fp32's time: policy / envs / context | target |\n"
          + "|---" * (8 + 2 * len(ms[1:])) + "|")
    for name in a.tasks:
        suite_name, task = name.split(":")
        suite = registry.suite(suite_name)
        if a.preset not in suite.presets():
            print(f"| {suite_name}/{task} | no preset {a.preset!r} |")
            continue
        spec = suite.spec(task, "qdffdt", a.preset)
        spec = spec.model_copy(update={"eval": spec.eval.model_copy(update={"vector": "sync"})})
        spaces = suite.env_spaces(spec)
        E = spec.eval.n_envs
        env = make_vector_env(suite, spec, E)
        norm = normalizer_for(spec, spaces[0])
        learners = {m: learner_for(suite, spec, spaces, m) for m in ms}
        for ln in learners.values():
            block(ln, suite, spec, env, norm, 2, 0)  # warm-up (and compilation)
        rates: dict[str, list[float]] = {m: [] for m in learners}
        parts: dict[str, float] = {}
        for r in range(a.rounds):
            for m, ln in learners.items():
                rates[m].append(block(ln, suite, spec, env, norm, a.steps, r, parts if m == "fp32" else None))
        total = sum(parts.values())
        shares = " / ".join(f"{100 * parts[k] / total:.0f} %" for k in ("act", "env", "push"))
        env.close()
        med = {m: statistics.median(v) for m, v in rates.items()}
        print(f"| {suite_name}/{task} | {E} | {n_candidates(spec)} | {spec.model.context_len} | {spec.model.embed_dim} "
              f"| {med['full']:.1f} | " + " | ".join(f"{med[m]:.1f}" for m in ms[1:]) + " | "
              + " | ".join(f"{med[m] / med['full']:.2f}x" for m in ms[1:]) + f" | {shares} | "
              + ("≥ 3x |" if a.preset == "paper" else "— |"), flush=True)


if __name__ == "__main__":
    main()
