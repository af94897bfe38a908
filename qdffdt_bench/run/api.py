"""The Python API, and the one path every run takes (the CLI is a thin door onto it).

    from qdffdt_bench import train, load
    summaries = train(suite="toy", task="stitch", variant="qdffdt", seeds=2, preset="smoke", out="runs")
    agent = load("runs/toy/stitch/qdffdt_preset=smoke/seed0")
    agent.evaluate(episodes=10)                  # the run's evaluation protocol
    agent.reset(); action = agent.predict(obs)   # or act in an env yourself, one step at a time

The flow of one run (docs/design.md §5): spec → dataset (``data.sources``) → sampler → learner → Trainer →
RunDir → report.
"""

from __future__ import annotations

import datetime
import platform
import time
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import torch
from rich.console import Console

from ..algo.learner import Learner, build_learner  # noqa: F401 - build_learner: part of the API
from ..contract.registry import Registry, default_registry
from ..data.sources import dataset_location, dataset_record, load_dataset
from ..specs import deep_merge, flatten, nest, parse_set
from ..store import runs
from ..store import summary as run_summary
from ..util import precision
from ..util.errors import BenchError
from .build import build_run
from .evaluate import Contexts, data_targets, evaluate, n_candidates
from .loggers import Loggers
from .scores import episode_scores
from .trainer import Trainer, eval_seed, set_seed

if TYPE_CHECKING:
    from ..contract.suite import Suite
    from ..data.normalizers import Normalizer
    from ..data.trajectories import Dataset
    from ..specs.schema import TaskSpec
    from ..util.progress import ProgressDisplay


def resolve_device(device: str) -> str:
    if device not in ("cpu", "cuda", "auto"):
        raise BenchError(f"--device: expected cpu, cuda or auto (got {device!r})")
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise BenchError("--device cuda: no CUDA device is available (torch.cuda.is_available() is False)")
    return device


def _overrides(overrides: Mapping[str, Any] | Iterable[str] | None) -> dict[str, Any]:
    """``{"train.steps": 5}``, ``{"train": {"steps": 5}}`` or ``["train.steps=5"]`` → a nested dict."""
    if overrides is None:
        return {}
    return nest(dict(overrides)) if isinstance(overrides, Mapping) else parse_set(list(overrides))


def resolve(suite: Suite, task: str, variant: str = "qdffdt", preset: str = "paper",
            overrides: Mapping[str, Any] | Iterable[str] | None = None, alpha_fixed: float | None = None):
    """(spec, run label) of one task: the label names the variant, ``alpha=X``, every override by its
    whole dotted key and a non-default preset, e.g. ``qdffdt_model.fusion=cat_preset=smoke``. A spec the
    suite's own checks (``Suite.check``) refuse is an error here, before anything runs."""
    nested = _overrides(overrides)
    spec = suite.spec(task, variant, preset, nested, alpha_fixed)
    if spec.eval.protocol == "dataset":  # the dataset's own eval env, as its metadata declares it
        from ..data.task_check import dataset_protocol

        spec = suite.spec(task, variant, preset, deep_merge(nested, dataset_protocol(spec, suite)), alpha_fixed)
    problems = suite.check(spec)
    if problems:
        raise BenchError(f"{suite.spec_path}: tasks.{task}: {problems[0]}")
    extra: dict[str, Any] = dict(flatten(nested))
    if alpha_fixed is not None:
        extra["alpha"] = alpha_fixed
    if preset != "paper":
        extra["preset"] = preset
    return spec, runs.run_label(variant, extra)


def episode_returns(dataset: Dataset) -> np.ndarray:
    """Each episode's sum of rewards in the agent's units (its start state's RTG): what rule data_targets'
    quantiles are taken of."""
    return np.array([float(np.sum(t.rewards)) for t in dataset.trajectories])


def data_score(spec: TaskSpec, suite: Suite, dataset: Dataset) -> tuple[float | None, float | None]:
    """Mean and max over the dataset's trajectories of the evaluation's own score: normalised returns, or
    for ``score = "success"`` the suite's verdict on each trajectory (None, None when it has none)."""
    successes = np.zeros(len(dataset.trajectories), bool)
    if spec.eval.score == "success":
        successes = suite.episode_successes(spec, dataset)
        if successes is None:
            return None, None
    scores = episode_scores(dataset.score_returns(), successes, spec.eval)
    return float(np.mean(scores)), float(np.max(scores))


def steps_record(suite: Suite, stored: int | None, used: int) -> dict:
    """provenance.json's word on ``dataset_steps`` (the transitions training uses) where the store holds
    another number: the suite's ``postprocess`` changed them (AntMaze cuts episodes into goal segments and
    drops the steps spent inside the goal), said in the suite's own words (its docstring's first sentence)."""
    if stored is None or stored == used:
        return {}
    doc = " ".join((type(suite).postprocess.__doc__ or "").split())
    why = doc.split(". ")[0].rstrip(".") or "no reason given"
    return {"dataset_steps_stored": stored,
            "dataset_steps_note": f"dataset_steps counts the transitions training uses: {used} of the {stored} "
                                  f"the dataset stores, after suite '{suite.name}''s postprocess: {why}"}


def train_one(spec: TaskSpec, suite: Suite, registry: Registry, out_dir: Path, seed: int, device: str = "cpu",
              progress: ProgressDisplay | None = None, console: Console | None = None, allow_collect: bool = True,
              loggers: tuple[str, ...] = ("csv",)) -> dict:
    """Train and evaluate one (suite, task, variant, seed) into ``out_dir``; resume or skip if the run exists.
    ``loggers``: metric sinks besides the JSONL files (:mod:`qdffdt_bench.run.loggers`). Returns the run's
    summary (also in summary.json)."""
    console = console or Console()
    run = runs.RunDir(out_dir, spec=spec)
    if run.done:
        console.print(f"[dim]{run.path}: already complete, skipping[/dim]", highlight=False, soft_wrap=True)
        return run.summary()
    with run.writer():  # one writer per run directory
        return _train_one(spec, suite, registry, run, seed, device, progress, console, allow_collect, loggers)


def _train_one(spec: TaskSpec, suite: Suite, registry: Registry, run: runs.RunDir, seed: int, device: str,
               progress: ProgressDisplay | None, console: Console, allow_collect: bool,
               loggers: tuple[str, ...]) -> dict:
    if spec.train.threads:
        torch.set_num_threads(spec.train.threads)
    t_start = time.time()
    set_seed(seed)
    console.print(f"run directory: {run.path}", highlight=False, soft_wrap=True)
    spaces = suite.env_spaces(spec)  # once: the dataset's checks and the policy's action bounds
    ds = load_dataset(spec, suite, allow_collect=allow_collect, progress=progress, spaces=spaces)
    where = "collected, written to" if ds.info.source == "collected" else f"{ds.info.source},"
    console.print(f"dataset {ds.info.dataset_id}: {where} {dataset_location(ds.info)}", highlight=False,
                  soft_wrap=True)
    warnings = ds.info.metadata.get("collector_warnings") or []
    made_steps = ds.info.metadata.get("provenance", {}).get("steps")
    if ds.info.metadata.get("collector") is None and made_steps is not None and made_steps != spec.data.collect_steps:
        # a stand-in collected before the collector's record was kept: its provenance block says the steps
        warnings.append(f"{ds.info.dataset_id} was collected with {made_steps} steps, the spec asks for "
                        f"{spec.data.collect_steps}; `qdffdt-bench collect --force` regenerates it")
    for line in warnings:
        console.print(f"[yellow]warning: {line}[/yellow]", highlight=False, soft_wrap=True)
    # what the summary and provenance need of the trajectories, before FlatData consumes them
    data_mean, data_max = data_score(spec, suite, ds)
    n_steps, n_episodes = ds.n_steps, len(ds.trajectories)
    from_data = data_targets(spec, episode_returns(ds))
    built = build_run(spec, suite, ds, registry, device, spaces[1], consume=True)
    learner = built.learner
    if "auto" in (spec.train.precision, spec.eval.precision):  # say what it resolved to
        console.print(f"precision (auto): training {learner.precision['train']}, inference "
                      f"{learner.precision['eval']} on {device}", highlight=False)
    trainer = Trainer(spec, suite, learner, built.sampler, built.normalizer, run, seed, progress, console, loggers,
                      targets_from_data=from_data)
    resumed = trainer.resume()
    commit = runs.git_commit()
    run.begin(spec, provenance={
        "git_commit": commit, "spec_hash": spec.hash(), "seed": seed, "device": device,
        "dataset_id": ds.info.dataset_id, "dataset_source": ds.info.source, "stand_in": ds.info.stand_in,
        "dataset_provenance": ds.info.metadata.get("provenance", {}), "dataset_steps": n_steps,
        **steps_record(suite, ds.info.metadata.get("total_steps"), n_steps),
        "dataset_episodes": n_episodes, "torch": torch.__version__, "dataset": dataset_record(spec, ds.info),
    }, session={
        "git_commit": commit, "started": datetime.datetime.now(datetime.UTC).isoformat(
            timespec="seconds"), "host": platform.node(), "device": device, "torch": torch.__version__,
        "precision": learner.precision,  # as resolved on this machine
        "kernels": precision.kernels(),  # the CPU's kernel level: the same spec rounds differently at another
        "resumed_from": {"stage": trainer.state["stage"], "step": trainer.state["step"]} if resumed else None,
    })
    result = trainer.fit()
    summary = {
        "suite": spec.suite, "task": spec.task, "variant": spec.variant.name, "label": run.path.parent.name,
        "seed": seed, "spec_hash": spec.hash(), "steps": spec.train.steps,
        **run_summary.evaluation_fields(result["evals"]),  # final, best, per target, further rules, success rate
        "episodes": spec.eval.episodes, "metric": spec.eval.score, "data_score_mean": data_mean,
        "data_score_max": data_max, "dataset_id": ds.info.dataset_id,
        "stand_in": ds.info.stand_in,
        # what the paper calls this dataset and its domain, so report lays the run out without its plugin
        "paper": {"dataset": suite.paper_dataset_name(spec.task), "domain": suite.paper_domain,
                  "in_table2": suite.in_table2},
        # the data's returns at eval.target_quantiles (rule data_targets'), beside the spec's eval.targets
        "data_return_quantiles": dict(zip([f"q{q:g}" for q in sorted(spec.eval.target_quantiles, reverse=True)],
                                          from_data, strict=True)),
        "alpha_hat": {k: result["alpha"][k] for k in ("mean", "std", "min", "max", "quantiles", "frac_below_0.9")},
        "train_wall_s": result["wall_s"], "precision": learner.precision,
        "behavior": suite.behavior_score(spec) or {},
        "total_wall_s": time.time() - t_start,
    }
    return run.write_summary(summary)


MAX_SEEDS = 10_000  # as TaskSpec.seeds: a run per seed is made before the first one starts


def train(suite: str, task: str | None = None, variant: str = "qdffdt", seeds: int | None = None, preset: str = "paper",
          out: str | Path = "runs", overrides: Mapping[str, Any] | Iterable[str] | None = None, *,
          alpha_fixed: float | None = None, device: str = "cpu", allow_collect: bool = True,
          registry: Registry | None = None, console: Console | None = None,
          on_result: Callable[[dict, Path], object] | None = None, loggers: tuple[str, ...] = ("csv",),
          plan: bool = False, dry_run: bool = False, seed: int | None = None) -> list[dict]:
    """Train ``variant`` on every task (``task`` or the suite's ``default_tasks``) × seed 0..seeds−1 (default:
    the spec's ``seeds``; ``seed``: that one seed only, e.g. one seed of a set rerun, or seeds run side by side
    by separate processes) under ``out/<suite>/<task>/<label>/seed<k>``; finished runs are skipped, killed ones
    resume. ``overrides``: spec keys, as ``{"train.steps": 500}``, a nested dict or ``["train.steps=500"]``.
    ``on_result(summary, run_dir)`` is called after each run; ``loggers``: ``("csv",)`` or
    ``("csv", "tensorboard")``. ``plan``: first print the plan and its estimated time on this device
    (:mod:`qdffdt_bench.run.plan`: a probe of a few seconds, nothing written); ``dry_run``: only that, then return
    ``[]``. Returns every run's summary."""
    from ..util.progress import make_progress, num

    registry = registry or default_registry()
    console = console or Console()
    if seeds is not None and not 1 <= seeds <= MAX_SEEDS:  # the spec's own seeds field has the same bound
        raise BenchError(f"--seeds: expected a number of seeds from 1 to {MAX_SEEDS} (got {seeds})")
    if seed is not None and not 0 <= seed < 2**32:  # numpy's and torch's seeds are 32-bit here
        raise BenchError(f"--seed: expected a seed from 0 to 2**32 - 1 (got {seed})")
    if seed is not None and (seed < 0 or seeds is not None):
        raise BenchError(f"--seed: expected one seed >= 0, without --seeds (got --seed {seed}"
                         + (f" --seeds {seeds})" if seeds is not None else ")"))
    dev = resolve_device(device)
    Loggers.check(loggers)
    s = registry.suite(suite)
    tasks = [task] if task else s.default_tasks()
    resolved = [(t, *resolve(s, t, variant, preset, overrides, alpha_fixed)) for t in tasks]
    for t, spec, _ in resolved:  # a precision this device cannot run fails now, not after a dataset is collected
        try:
            precision.of_spec(spec, dev)
        except BenchError as exc:
            raise BenchError(f"{s.spec_path} (task {t}, preset {preset}): {exc}") from None
    cells = [(t, spec, label, k) for t, spec, label in resolved
             for k in ([seed] if seed is not None else range(seeds or spec.seeds))]
    if plan or dry_run:  # before any collection or training: what will run, from which data, at what cost
        from .plan import make_plan

        p = make_plan(s, [(t, spec, runs.run_dir(out, suite, t, label, k)) for t, spec, label, k in cells],
                      variant, preset, dev, allow_collect)
        console.print(p.header(), highlight=False, soft_wrap=True, markup=False)
        p.estimate(registry)
        for line in p.lines():
            console.print(line, highlight=False, soft_wrap=True, markup=False)
        if dry_run:
            return []
    summaries = []
    with make_progress(console) as progress:
        overall = progress.add_task(f"{suite} {variant}: runs", total=len(cells), info="") if len(cells) > 1 else None
        for t, spec, label, k in cells:
            d = runs.run_dir(out, suite, t, label, k)
            summary = train_one(spec, s, registry, d, k, dev, progress, console, allow_collect, loggers)
            summaries.append(summary)
            if on_result is not None:
                on_result(summary, d)
            if overall is not None:
                progress.update(overall, advance=1, info=f"last: {t} seed {k} score {num(summary['final_score'])}")
        if overall is not None:
            progress.remove_task(overall)
    return summaries


class Agent:
    """A trained run that acts. ``predict(obs, reward)`` one env step at a time (it keeps the K-step context
    and the M RTG candidates of Algorithm 1, decremented by ``reward``, the reward received on arriving at
    ``obs``); ``reset()`` before each episode; ``evaluate()`` runs the run's evaluation protocol."""

    def __init__(self, path: Path, spec: TaskSpec, suite: Suite, learner: Learner, normalizer: Normalizer,
                 seed: int = 0, trained: tuple[str, int] | None = None):
        self.path, self.spec, self.suite, self.learner, self.normalizer = Path(path), spec, suite, learner, normalizer
        self.seed = seed
        # (stage, policy step) of the checkpoint these weights are: a score is always said to be of that step
        self.stage, self.step = trained if trained is not None else ("policy", spec.train.steps)
        self.finished = self.stage == "policy" and self.step >= spec.train.steps
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Forget the context; the next ``predict`` starts an episode (``seed`` draws the candidate noise)."""
        self._gen = torch.Generator().manual_seed(self.seed if seed is None else seed)
        self._ctx: Contexts | None = None
        self._last: torch.Tensor | None = None

    def make_env(self, render_mode: str | None = None):
        """The run's evaluation env with its time limit."""
        import gymnasium as gym

        env = self.suite.make_env(self.spec, render_mode=render_mode) if render_mode else self.suite.make_env(self.spec)
        return gym.wrappers.TimeLimit(env, self.spec.eval.horizon)

    def predict(self, obs: np.ndarray | int, reward: float = 0.0):
        """The action for raw observation ``obs`` (a numpy array, or an int for discrete actions)."""
        o = torch.as_tensor(self.normalizer.apply(np.asarray(obs)[None]), device=self.learner.device)
        if self._ctx is None:
            self._ctx = Contexts(self.learner, self.spec, 1, n_candidates(self.spec), o[0], self._gen)
            self._ctx.start(0, o[0])
        else:
            units = self.suite.reward_units(self.spec, np.asarray([reward], dtype=np.float64))
            last = cast(torch.Tensor, self._last)  # the action of the step before, set with the context
            self._ctx.push(last, units, o, np.array([False]))
        self._last = self._ctx.act()
        a = self._last[0].cpu().numpy()
        return int(a) if self.learner.discrete else a

    def evaluate(self, episodes: int | None = None, seed: int = 0, video_dir: Path | None = None,
                 progress: ProgressDisplay | None = None) -> dict:
        """``episodes`` episodes (default: the spec's) of the run's evaluation; ``video_dir``: MP4s there."""
        return evaluate(self.learner, self.suite, self.spec, self.normalizer, seed=seed, episodes=episodes,
                        progress=progress, video_dir=video_dir)


def load(run_dir: str | Path, device: str = "cpu", registry: Registry | None = None) -> Agent:
    """The policy of a finished or checkpointed run directory, ready to act (see :class:`Agent`)."""
    registry = registry or default_registry()
    learner, ck = Learner.load(run_dir, registry, resolve_device(device))
    spec = learner.spec
    suite = registry.suite(spec.suite)
    spec.with_options_model(suite.options_model)
    normalizer = registry.normalizers.get(spec.data.obs_normalizer)()
    with runs.restoring(Path(run_dir) / "checkpoint.pt", "normalizer"):
        normalizer.load_state_dict(ck["normalizer"])
    state = ck["state"]
    return Agent(Path(run_dir), spec, suite, learner, normalizer, trained=(state["stage"], state["step"]))


def rescore(run_dir: str | Path, rules: Iterable[str], episodes: int | None = None, device: str = "cpu",
            registry: Registry | None = None, progress: ProgressDisplay | None = None,
            steps: Iterable[int] | None = None) -> list[dict]:
    """Score a run's kept checkpoints (``train.keep_checkpoints``) under further evaluation ``rules`` without
    retraining: each with the env seeds its original evaluation used (:func:`eval_seed`), so the
    run's own rule reproduces eval.jsonl's score. Appends ``{"step", "score_mean", "return_mean", "rules"}``
    rows (the headline: the run's own rule) to the run's ``rescore.jsonl`` and returns them. ``steps``: only the
    checkpoints kept at these policy steps (default: every one)."""
    from ..specs.schema import RULES

    registry = registry or default_registry()
    run = runs.RunDir(run_dir)
    kept = run.kept()
    if not kept:
        raise BenchError(f"{run.path}: keeps no checkpoints to rescore; train it with `--set "
                         "train.keep_checkpoints=true`")
    if steps is not None:
        want, have = set(steps), {run.kept_step(p) for p in kept}
        if want - have:
            raise BenchError(f"--steps: {', '.join(map(str, sorted(want - have)))} not kept in {run.path} (kept: "
                             f"{', '.join(map(str, sorted(have)))})")
        kept = [p for p in kept if run.kept_step(p) in want]
    rules = list(rules)
    bad = [r for r in rules if r not in RULES]
    if bad or not rules:
        raise BenchError(f"--rules: {bad[0] if bad else '(none)'!r} is not a rule (known: {', '.join(RULES)})")
    seed = run.provenance().get("seed")
    if not isinstance(seed, int):
        raise BenchError(f"{run.file(run.PROVENANCE)}: field seed: missing, so the evaluations' seeds are unknown")
    from_data = None
    if "data_targets" in rules:  # the dataset's returns, read once: the same quantiles training used
        spec0 = run.read_spec()
        suite0 = registry.suite(spec0.suite)
        spec0.with_options_model(suite0.options_model)
        from_data = data_targets(spec0, episode_returns(load_dataset(spec0, suite0, allow_collect=False)))
    rows = []
    for path in kept:
        learner, ck = Learner.load(run_dir, registry, resolve_device(device), checkpoint=path)
        spec = learner.spec
        suite = registry.suite(spec.suite)
        spec.with_options_model(suite.options_model)
        normalizer = registry.normalizers.get(spec.data.obs_normalizer)()
        with runs.restoring(path, "normalizer"):
            normalizer.load_state_dict(ck["normalizer"])
        step = ck["state"]["step"]
        scored = spec.model_copy(update={"eval": spec.eval.model_copy(update={"rules": rules})})
        res = evaluate(learner, suite, scored, normalizer, seed=eval_seed(seed, step), episodes=episodes,
                       progress=progress, targets_from_data=from_data)
        rows.append({"step": step, "score_mean": res["score_mean"], "return_mean": res["return_mean"],
                     "rules": res.get("rules", {}), "episodes": len(res["scores"])})
    run.append("rescore.jsonl", rows)
    return rows
