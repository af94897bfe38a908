"""What ``run`` is about to do and what it will cost, said before it does any of it.

:func:`make_plan` reads only what exists: for every task the runs still to do (seeds; complete ones are
skipped), the dataset's source as the ordered source chain would pick it
(:func:`~qdffdt_bench.data.sources.dataset_status`: found in the store, an HDF5 file, a suite's own format, or
to be collected, and whether it is a locally generated stand-in), the training steps of each stage and the
model's shape. :meth:`Plan.estimate` then times the job on this device with a short probe (a few seconds,
nothing written): the evaluation env made and stepped with random actions (:func:`probe_env`), and
(:func:`probe`) the actual model, built as a run builds it (:func:`qdffdt_bench.algo.learner.build_learner`, which also
gives its parameter count), doing real updates of each stage on windows of random data of the right shapes,
the inference step at the evaluation's batch (E envs × M candidates), a checkpoint and the α̂ histogram;
multiplied by the spec's counts.

What the estimate counts, per run: V, α and policy updates; every evaluation at the full ``eval.horizon``
(episodes that end earlier make it an upper bound); checkpoints; building the env and the learner; the plot.
Per dataset to collect: ``collect_steps`` at the suite's stated rate (``Suite.collect_steps_per_s``) or, when
it states none, at the env's own rate with random actions — a lower bound, the behaviour policy's compute comes
on top. Not counted: reading (and writing) the dataset, the suite's behaviour-policy score
(``Suite.behavior_score``), ``eval.compile``'s compilation, and what other processes take from the machine
meanwhile. A run that resumes from a checkpoint is counted whole.
"""

from __future__ import annotations

import io
import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, cast

import numpy as np
import torch

from ..data import minari_io
from ..data.sources import dataset_status
from ..store import runs
from .evaluate import n_candidates, n_eval_envs
from .trainer import schedule

if TYPE_CHECKING:
    import gymnasium as gym

    from ..contract.registry import Registry
    from ..contract.suite import Suite
    from ..specs.schema import TaskSpec

PROBE_S = {"v": 0.25, "alpha": 0.25, "policy": 0.6, "act": 0.3, "env": 0.3}
"""Seconds of timed calls per part of a probe (after one warm-up call each)."""
GPU_SCALE_S = 3600.0
"""A job at the ``paper`` preset that the estimate puts above this on a CPU is called a GPU-scale job."""


def plural(n: int, word: str) -> str:
    return f"{n:,} {word}{'s' * (n != 1)}"


def duration(seconds: float) -> str:
    """A duration as a person reads it: 45 s, 7 min, 2 h 10 min, 3.2 days."""
    s = max(0.0, float(seconds))
    if s < 90:
        return f"{s:.0f} s"
    if s < 3600:
        return f"{s / 60:.0f} min"
    if s < 48 * 3600:
        h, m = divmod(int(round(s / 60)), 60)
        return f"{h} h {m} min" if m else f"{h} h"
    return f"{s / 86400:.1f} days"


@dataclass
class Probe:
    """Seconds per call of each part of a run, measured on this device, and the model's parameter counts."""

    params: dict[str, int]
    v_s: float = 0.0
    alpha_s: float = 0.0
    policy_s: float = 0.0
    act_s: float = 0.0
    """One evaluation step of the policy: E × M rows through ``Learner.act`` and the context update."""
    build_s: float = 0.0
    """Building the learner (every network and optimiser)."""
    checkpoint_s: float = 0.0
    histogram_s: float = 0.0
    """The α̂ histogram every run plots (its second call: the first imports matplotlib, which a run does too)."""


@dataclass
class EnvProbe:
    """The task's evaluation env: its spaces, and the seconds to make it and to step it (random actions)."""

    obs_space: gym.Space
    action_space: gym.Space
    make_s: float
    step_s: float


def _per_call(fn: Callable[[], object], budget: float) -> float:
    """Seconds per call of ``fn``: one warm-up call (allocator, Adam's state, autocast caches), then calls until
    ``budget`` seconds have passed, or 50 calls and a tenth of a second (a small model), or one call when the
    warm-up alone took longer than the budget (a GPU-scale model on a CPU)."""
    t = time.perf_counter()
    fn()
    warm = time.perf_counter() - t
    n, t0 = 0, time.perf_counter()
    while True:
        fn()
        n += 1
        elapsed = time.perf_counter() - t0
        if warm > budget or elapsed >= budget or (n >= 50 and elapsed >= 0.1):
            return elapsed / n


def _random_dataset(spec: TaskSpec, obs_space: gym.Space, action_space: gym.Space, rng: np.random.Generator):
    """Four trajectories of random data in the env's spaces (stored frames when ``data.frame_stack`` > 1)."""
    from gymnasium import spaces

    from ..data.trajectories import Dataset, DatasetInfo, Trajectory

    discrete = isinstance(action_space, spaces.Discrete)
    obs_shape = cast(tuple[int, ...], obs_space.shape)  # a Box, or what a suite's obs_transform makes of one
    shape = tuple(obs_shape)[1:] if spec.data.frame_stack > 1 else tuple(obs_shape)
    T = max(2 * (spec.model.context_len + 1), 64)

    def obs():
        if np.dtype(obs_space.dtype) == np.uint8:
            return rng.integers(0, 256, size=(T + 1, *shape), dtype=np.uint8)
        return rng.standard_normal((T + 1, *shape)).astype(np.float32)

    def actions():
        if isinstance(action_space, spaces.Discrete):
            return rng.integers(0, int(action_space.n), size=T).astype(np.int64)
        box = cast(spaces.Box, action_space)  # continuous actions: a Box (data.validate)
        low, high = (np.nan_to_num(b, posinf=1.0, neginf=-1.0) for b in (box.low, box.high))
        return rng.uniform(low, high, size=(T, *box.shape)).astype(np.float32)

    trajs = [Trajectory(obs(), actions(), rng.standard_normal(T).astype(np.float32), False) for _ in range(4)]
    action_dim = int(action_space.n) if discrete else int(np.prod(cast(tuple[int, ...], action_space.shape)))
    return Dataset(trajs, discrete, action_dim, DatasetInfo("probe", "probe", stand_in=True))


def probe_env(spec: TaskSpec, suite: Suite) -> EnvProbe:
    """Make the task's evaluation env once and step it with random actions for a moment."""
    import gymnasium as gym

    t = time.perf_counter()
    env = gym.wrappers.TimeLimit(suite.make_env(spec), spec.eval.horizon)
    make_s = time.perf_counter() - t
    try:
        env.action_space.seed(0)
        env.reset(seed=0)

        def step():
            *_, term, trunc, _ = env.step(env.action_space.sample())
            if term or trunc:
                env.reset()

        return EnvProbe(env.observation_space, env.action_space, make_s, _per_call(step, PROBE_S["env"]))
    finally:
        env.close()


def probe(spec: TaskSpec, suite: Suite, registry: Registry, device: str, env: EnvProbe) -> Probe:
    """Time the updates of each stage, the evaluation's inference step and a checkpoint of one run of ``spec``
    on ``device``, on random data in ``env``'s spaces (see the module docstring); a few seconds at most."""
    from ..util.plots import alpha_histogram
    from .build import build_run
    from .evaluate import Contexts

    if spec.train.threads:  # as the run will
        torch.set_num_threads(spec.train.threads)
    # the compiled inference forward would be compiled here, once per probe (~15 s): timed eager instead
    spec = spec.model_copy(update={"eval": spec.eval.model_copy(update={"compile": False})})
    rng = np.random.default_rng(0)
    ds = _random_dataset(spec, env.obs_space, env.action_space, rng)
    # built as the run builds it, the memory check first: a spec that cannot fit is refused here in the same line
    # as the run would refuse it, before the probe allocates anything of its size (a probe of batch 65536 ×
    # K 1024 × width 8192 would take a 23 GB machine's memory)
    t = time.perf_counter()
    built = build_run(spec, suite, ds, registry, device, env.action_space)
    flat, learner, sampler = built.flat, built.learner, built.sampler
    out = Probe(params={}, build_s=time.perf_counter() - t)
    out.params = {name: sum(p.numel() for p in module.parameters())
                  for name, module in (("policy", learner.policy), ("critics", getattr(learner, "critic", None)),
                                       ("V", getattr(learner, "vnet", None)), ("α", getattr(learner, "alphanet", None)))
                  if isinstance(module, torch.nn.Module)}
    vs, tr = spec.value, spec.train
    if spec.variant.alpha == "learned":
        out.v_s = _per_call(lambda: learner.update_v(sampler.sample_states(vs.batch_size, rng)), PROBE_S["v"])
        out.alpha_s = _per_call(lambda: learner.update_alpha(sampler.sample_states(vs.batch_size, rng)),
                                PROBE_S["alpha"])
    out.policy_s = _per_call(lambda: learner.update(sampler.sample(tr.batch_size, rng)), PROBE_S["policy"])
    E, M = n_eval_envs(spec), n_candidates(spec)
    obs = torch.as_tensor(flat.observations(np.zeros(E, np.int64)), device=learner.device)
    ctx = Contexts(learner, spec, E, M, obs[0], torch.Generator().manual_seed(0))
    for i in range(E):
        ctx.start(i, obs[i])
    ctx.length[:] = learner.K  # full contexts, as most of an episode's steps have

    def act_step():
        a = ctx.act()
        ctx.push(a, np.zeros(E, np.float32), obs, np.zeros(E, bool))
        ctx.length[:] = learner.K

    out.act_s = _per_call(act_step, PROBE_S["act"])
    t = time.perf_counter()
    torch.save(learner.state_dict(), io.BytesIO())
    out.checkpoint_s = time.perf_counter() - t
    values = rng.uniform(0.3, 1.0, 1000)
    alpha_histogram(values, "probe")
    t = time.perf_counter()
    alpha_histogram(values, "probe")
    out.histogram_s = time.perf_counter() - t
    return out


def _probe_key(spec: TaskSpec, env: EnvProbe) -> str:
    """Specs with the same key cost the same per update (a suite's tasks often share their model)."""
    d = spec.model_dump(mode="json")
    return json.dumps([{k: d[k] for k in ("model", "value", "train", "eval", "variant")},
                       d["data"]["frame_stack"], d["data"]["obs_normalizer"],
                       repr(env.obs_space), repr(env.action_space)], sort_keys=True)


PARTS = ("collection", "V", "α", "policy", "evaluation", "other")


@dataclass
class TaskPlan:
    task: str
    spec: TaskSpec
    runs: int
    """Runs of this task still to do (the others are already complete)."""
    done: int
    source: str
    """The source the chain would use (``dataset_status``), or ``collect-off`` (collect, but --no-collect)."""
    collect_steps: int | None
    """Env steps to collect when this job collects the task's dataset (counted once per dataset id)."""
    env: EnvProbe | None = None
    probe: Probe | None = None

    def evaluations(self) -> int:
        return schedule(self.spec).evaluations

    def rollouts(self) -> int:
        """Sets of evaluation episodes one run plays: its evaluations × those each plays (targets alone, rules)."""
        from .evaluate import rollouts_per_evaluation

        return self.evaluations() * rollouts_per_evaluation(self.spec)

    def eval_env_steps(self) -> tuple[int, int]:
        """(vector-env steps of one set of evaluation episodes, envs per step): every batch of E envs at the full
        horizon; :meth:`rollouts` counts the sets (each target alone, each further rule)."""
        es = self.spec.eval
        E = n_eval_envs(self.spec)
        return math.ceil(es.episodes / E) * es.horizon, E

    def run_s(self) -> dict[str, float]:
        """Seconds of one run, by part."""
        # probed by Plan.estimate, which asks for this
        p, env, sp = cast(Probe, self.probe), cast(EnvProbe, self.env), self.spec
        steps, E = self.eval_env_steps()
        step_s = env.step_s * E / (min(E, os.cpu_count() or 1) if sp.eval.vector == "async" else 1)
        run = schedule(sp)
        return {"V": run.v_steps * p.v_s, "α": run.alpha_steps * p.alpha_s, "policy": run.policy_steps * p.policy_s,
                "evaluation": self.rollouts() * (steps * (p.act_s + step_s) + E * env.make_s),
                "other": run.checkpoints * p.checkpoint_s + p.build_s + env.make_s + p.histogram_s}

    def run_steps(self) -> dict[str, int]:
        """What one run counts of each part (updates; vector-env steps of the evaluations)."""
        run = schedule(self.spec)
        return {"V": run.v_steps, "α": run.alpha_steps, "policy": run.policy_steps,
                "evaluation": self.rollouts() * self.eval_env_steps()[0]}


@dataclass
class Plan:
    suite: Suite
    variant: str
    preset: str
    device: str
    tasks: list[TaskPlan]
    probe_s: float = 0.0
    totals: dict[str, float] = field(default_factory=dict)
    """Seconds of the whole job by part (:data:`PARTS`), once :meth:`estimate` has run."""
    counts: dict[str, int] = field(default_factory=dict)
    collect_stated: bool = True
    """Every collection's rate is one its suite states (else the env's own: a lower bound on the time)."""

    @property
    def n_runs(self) -> int:
        return sum(t.runs + t.done for t in self.tasks)

    @property
    def total_s(self) -> float:
        return sum(self.totals.values())

    def header(self) -> str:
        seeds = sorted({t.runs + t.done for t in self.tasks})
        per = f"{seeds[0]} seed{'s' * (seeds[0] != 1)}" if len(seeds) == 1 else "seeds " + "/".join(map(str, seeds))
        done = sum(t.done for t in self.tasks)
        return (f"plan: {self.suite.name} {self.variant}, preset {self.preset}, on {self.device}: "
                f"{len(self.tasks)} task{'s' * (len(self.tasks) != 1)} × {per} = {self.n_runs} "
                f"run{'s' * (self.n_runs != 1)}" + (f" ({done} already complete: skipped)" if done else ""))

    # ---------------------------------------------------------------- the estimate
    def estimate(self, registry: Registry) -> None:
        """Probe every task's env and every distinct model of the tasks with work to do; total the job."""
        t0, probes = time.perf_counter(), {}
        self.load = _load()  # what else ran while the probe measured: the estimate scales with it
        for t in self.tasks:
            if t.runs or t.collect_steps:
                t.env = probe_env(t.spec, self.suite)
                key = _probe_key(t.spec, t.env)
                if key not in probes:
                    probes[key] = probe(t.spec, self.suite, registry, self.device, t.env)
                t.probe = probes[key]
        self.probe_s = time.perf_counter() - t0
        totals: dict[str, float] = dict.fromkeys(PARTS, 0.0)
        counts: dict[str, int] = dict.fromkeys(PARTS, 0)
        stated = getattr(self.suite, "collect_steps_per_s", None)
        for t in self.tasks:
            if t.collect_steps:
                rate = float(stated) if stated else 1.0 / max(cast(EnvProbe, t.env).step_s, 1e-9)  # probed above
                totals["collection"] += t.collect_steps / rate
                counts["collection"] += t.collect_steps
            if t.runs:
                for k, sec in t.run_s().items():
                    totals[k] += t.runs * sec
                for k, n in t.run_steps().items():
                    counts[k] += t.runs * n
        self.totals, self.counts = totals, counts
        self.collect_stated = bool(stated) or not counts["collection"]

    def lines(self) -> list[str]:
        """Per task: its runs (and one run's estimate), its dataset, training and model; then the estimate."""
        out = []
        for t in self.tasks:
            sp, m, v = t.spec, t.spec.model, t.spec.variant
            n = t.runs + t.done
            each = (f", about {duration(sum(t.run_s().values()))}" + (" each" if t.runs > 1 else "")
                    + (" (training and evaluation; the collection is in the estimate below)"
                       if t.collect_steps else "") if t.runs and t.probe else "")
            out.append(f"  {t.task}: {n} run{'s' * (n != 1)}" + (f" ({t.done} complete)" if t.done else "") + each)
            out.append(f"    data   {sp.data.dataset_id}: {_source_text(sp, t.source)}")
            stages = f"V {sp.value.v_steps:,} + α {sp.value.alpha_steps:,} + " if v.alpha == "learned" else ""
            evals, E = t.evaluations(), n_eval_envs(sp)
            each = t.rollouts() // max(evals, 1)
            out.append(f"    train  {stages}policy {sp.train.steps:,} steps, batch {sp.train.batch_size}; "
                       f"{evals} evaluation{'s' * (evals != 1)} × {sp.eval.episodes} episodes"
                       f"{f' × {each} (targets alone, eval.rules)' if each > 1 else ''} "
                       f"(≤ {sp.eval.horizon} steps; {E} envs × {plural(n_candidates(sp), 'candidate')})")
            branches = " + ".join(b for b, on in (("transformer", v.use_global), ("local MLP", v.use_local)) if on)
            size = ""
            if t.probe is not None:
                parts = ", ".join(f"{k} {c:,}" for k, c in t.probe.params.items())
                size = f"; {sum(t.probe.params.values()):,} parameters ({parts})"
            critics = f", critics {m.critic_hidden}×{m.critic_layers}" if v.q_learning else ""
            out.append(f"    model  {branches}: K {m.context_len}, embed {m.embed_dim}, {m.n_layers} layers, "
                       f"{m.n_heads} head{'s' * (m.n_heads != 1)}, MLP {m.mlp_hidden}×{m.mlp_layers}{critics}{size}")
        return out + self.estimate_lines()

    def estimate_lines(self) -> list[str]:
        if not any(t.runs or t.collect_steps for t in self.tasks):
            return ["estimate: nothing to do (every run is complete)"]
        tot, cnt = self.totals, self.counts
        # the collection's lower bound makes the total one only where it is a sizeable part of it
        least = "" if self.collect_stated or tot["collection"] < 60 else " (at least: see collection)"
        load = getattr(self, "load", None)
        under = "" if load is None else (f", measured under a load of {load[0]:.1f} on {load[1]} cores (work that "
                                         "runs beside the job slows it as much)")
        out = [f"estimate: about {duration(self.total_s)} on this {self.device}{least}, from a {self.probe_s:.1f} s "
               f"probe of the real model and env here{under}; the parts:"]

        def rate(k: str):
            r = cnt[k] / tot[k] if tot[k] > 0 else 0.0
            return f"{r:,.0f}/s" if r >= 100 else f"{r:.2g}/s"

        if cnt["collection"]:
            how = ("the suite's stated rate" if self.collect_stated else "the env's own rate with random actions: "
                   "a lower bound, the collector's behaviour policy comes on top")
            out.append(f"  collection  {duration(tot['collection'])}: {cnt['collection']:,} env steps at "
                       f"{rate('collection')} ({how})")
        train = [f"{k} {duration(tot[k])} ({cnt[k]:,} updates at {rate(k)})"
                 for k in ("V", "α", "policy") if cnt[k]]
        out.append("  training    " + ", ".join(train))
        out.append(f"  evaluation  {duration(tot['evaluation'])}: ≤ {cnt['evaluation']:,} steps of the vector env "
                   f"at {rate('evaluation')} (every episode counted at the full horizon)")
        out.append(f"  other       {duration(tot['other'])} (checkpoints, building envs and networks, plots); not "
                   "counted: reading the data, behaviour-policy scores, what other processes take of this machine")
        if self.device == "cpu" and self.preset == "paper" and self.total_s > GPU_SCALE_S:
            small = [p for p in ("smoke", "cpu") if p in self.suite.presets()]
            alt = (" On a CPU, run " + " or ".join(f"--preset {p}" for p in small) + " instead"
                   + (" (smoke: an end-to-end check in minutes)" if "smoke" in small else "") + ";") if small else ""
            out.append(f"note: this is a GPU-scale job: the paper's settings, about {duration(self.total_s)} on this "
                       f"CPU.{alt} on a machine with a CUDA GPU, --device auto (the default) uses it.")
        return out


def _load() -> tuple[float, int] | None:
    """(the 1-minute load average, the cores this process may use), where the OS says; None otherwise."""
    try:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        return os.getloadavg()[0], cores
    except OSError:
        return None


def _source_text(spec: TaskSpec, status: str) -> str:
    did = spec.data.dataset_id
    if status == "minari":
        meta_file = minari_io.local_path(did) / "data" / "metadata.json"
        try:
            meta = json.loads(meta_file.read_text())
            prov = json.loads(meta.get(minari_io.META_KEY, "{}"))
            steps = f", {int(meta['total_steps']):,} steps"
        except (OSError, ValueError, KeyError, TypeError):
            prov, steps = {}, ""
        kind = ("a locally generated stand-in, not a published dataset" if prov.get("stand_in")
                else "not marked a stand-in")
        return f"in the local store ({minari_io.local_path(did)}){steps}, {kind}"
    if status == "hdf5":
        return f"the D4RL-format HDF5 file {Path(spec.data.hdf5_path).expanduser()} (your data)"
    if status == "collect":
        return (f"not in the local store: to collect here, {spec.data.collect_steps:,} env steps by the suite's "
                "collector: a locally generated stand-in, not a published dataset")
    if status == "collect-off":
        return "missing: not in the local store, and --no-collect; these runs will stop"
    if status == "missing":
        return "missing: no source present; these runs will stop (the run says why)"
    return f"the suite's own source '{status}'"


def make_plan(suite: Suite, cells: list[tuple[str, TaskSpec, Path]], variant: str, preset: str, device: str,
              allow_collect: bool) -> Plan:
    """The plan of ``cells`` [(task, spec, run directory)]; reads only what exists (no probe yet)."""
    by_task: dict[str, TaskPlan] = {}
    collecting: set[str] = set()
    for task, spec, run_dir in cells:
        if task not in by_task:
            status = dataset_status(spec, suite)
            if status == "collect" and not allow_collect:
                status = "collect-off"
            did = spec.data.dataset_id
            steps = spec.data.collect_steps if status == "collect" and did not in collecting else None
            if status == "collect":
                collecting.add(did)
            by_task[task] = TaskPlan(task, spec, 0, 0, status, steps)
        t = by_task[task]
        if runs.RunDir(run_dir, spec=spec).done:
            t.done += 1
        else:
            t.runs += 1
    for t in by_task.values():  # data that cannot be had: refused now, before the probe and before any run is made
        if t.runs and t.source in ("missing", "collect-off"):
            from ..data.sources import refuse_missing

            refuse_missing(t.spec, suite, allow_collect)
    return Plan(suite, variant, preset, device, list(by_task.values()))
