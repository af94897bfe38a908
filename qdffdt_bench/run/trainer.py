"""The trainer: *when* each stage runs (docs/design.md §6.2); the learner decides *how*.

    stage 1  V network, value.v_steps updates          (Eq. 2)      — learned-α̂ variants only
    stage 2  alpha network, value.alpha_steps updates  (Eq. 3)      — then frozen
    stage 3  policy (+ critics), train.steps updates   (Eq. 6-8)    — eval every train.eval_every

Between stages 2 and 3 the frozen α̂ of every dataset observation is computed once into a table; stage 3's
batches read it from the sampler. The table is part of every later checkpoint: a resume reads the table the
run trained on, never a recomputation, which on other kernels (another CPU, another chunking) may round
differently in the last bit — so no run mixes two tables.

Checkpoints (every train.checkpoint_every steps and at the end of each stage) hold the learner,
optimisers, the normaliser, the sampler's and torch's RNG states and the eval history, so a killed
run re-run with the same command resumes and ends with the same numbers as an uninterrupted one.
Evaluation uses its own seeded generators and never touches the training RNG streams.
"""

from __future__ import annotations

import contextlib
import math
import random
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from rich.console import Console

from ..store.runs import RunDir, restoring
from ..store.summary import evaluation_record
from ..util import interrupt
from ..util.errors import BenchError, PluginError
from ..util.plots import alpha_histogram
from ..util.progress import hms, make_progress
from .evaluate import evaluate
from .loggers import Loggers

if TYPE_CHECKING:
    from ..algo.learner import Learner
    from ..contract.suite import Suite
    from ..data.normalizers import Normalizer
    from ..data.trajectories import WindowSampler
    from ..specs.schema import TaskSpec, TrainSpec
    from ..util.progress import ProgressDisplay


def set_seed(seed: int) -> None:
    """The one place seeds are set (python, numpy's legacy global, torch)."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


ESTIMATE_AFTER = (3, 20)
"""Time steps 3..23 of a stage (after warm-up: allocator, autocast caches) to estimate its duration."""
ESTIMATE_MIN_S = 120.0
"""Only stages estimated to take longer than this print an estimate (a smoke run stays quiet)."""


def evaluates_at(tr: TrainSpec, step: int) -> bool:
    """Whether the policy stage evaluates after update ``step``: every ``eval_every`` and at the last step."""
    return step % tr.eval_every == 0 or step == tr.steps


def n_evaluations(tr: TrainSpec) -> int:
    """How many evaluations a run makes (:func:`evaluates_at` over steps 1..steps); the plan counts them so."""
    return tr.steps // tr.eval_every + (tr.steps % tr.eval_every != 0)


def has_value_stages(spec: TaskSpec) -> bool:
    """Whether stages 1-2 (V, then α) run: for a learned α̂ only (a fixed α̂ needs neither network)."""
    return spec.variant.alpha == "learned"


@dataclass(frozen=True)
class Schedule:
    """What one run does, in the trainer's own counts (the plan's estimate multiplies its probe by these)."""

    v_steps: int
    alpha_steps: int
    policy_steps: int
    evaluations: int
    checkpoints: int
    """Written: every checkpoint_every policy steps and at the last, one after each value stage, and one kept per
    evaluation with train.keep_checkpoints."""


def schedule(spec: TaskSpec) -> Schedule:
    tr, vs, value = spec.train, spec.value, has_value_stages(spec)
    evals = n_evaluations(tr)
    ckpts = tr.steps // tr.checkpoint_every + (tr.steps % tr.checkpoint_every != 0) + 2 * value
    return Schedule(vs.v_steps * value, vs.alpha_steps * value, tr.steps, evals,
                    ckpts + evals * tr.keep_checkpoints)


class StageClock:
    """Estimates a stage's duration from its first few timed steps, and once more after its first
    evaluation (which the step rate cannot know): prints one line each time when it is long."""

    def __init__(self, console: Console, label: str, stage: str, total: int, done: int):
        self.console, self.label, self.stage, self.total, self.done0 = console, label, stage, total, done
        self.t0: float | None = None
        self.step_s = 0.0
        self.eval_s: float | None = None

    def tick(self, step: int) -> None:
        k = step - self.done0
        if k == ESTIMATE_AFTER[0]:
            self.t0 = time.perf_counter()
        elif k == sum(ESTIMATE_AFTER) and self.t0 is not None:
            self.step_s = (time.perf_counter() - self.t0) / ESTIMATE_AFTER[1]
            self._say(step, "from its first steps; evaluation not included" if self.stage == "train" else
                      "from its first steps")

    def evaluated(self, step: int, seconds: float, n_evals_left: int) -> None:
        if self.eval_s is None and self.step_s:
            self.eval_s = seconds
            self._say(step, f"with {n_evals_left} more evaluations at {hms(seconds)} each", seconds * n_evals_left)

    def _say(self, step: int, how: str, extra: float = 0.0) -> None:
        left = self.step_s * (self.total - step) + extra
        if left >= ESTIMATE_MIN_S:
            self.console.print(f"{self.label} {self.stage}: about {hms(left)} left "
                               f"({1 / self.step_s:.0f} steps/s, {how})")


def eval_seed(seed: int, step: int) -> int:
    """The seed of the evaluation at ``step`` of the run of ``seed``: its own stream, never the training RNG's,
    and the same for ``rescore``, so a stored checkpoint's evaluation can be repeated exactly."""
    return seed * 100_003 + step


class Trainer:
    """Runs the stages of Algorithm 1 for one (spec, seed) into one :class:`RunDir`."""

    def __init__(self, spec: TaskSpec, suite: Suite, learner: Learner, sampler: WindowSampler, normalizer: Normalizer,
                 run: RunDir, seed: int, progress: ProgressDisplay | None = None, console: Console | None = None,
                 loggers: tuple[str, ...] = ("csv",), targets_from_data: list[float] | None = None):
        self.spec, self.suite, self.learner, self.sampler, self.normalizer = spec, suite, learner, sampler, normalizer
        self.targets_from_data = targets_from_data  # rule data_targets' (evaluate.data_targets of the dataset)
        self.run, self.seed, self.logger_names = run, seed, loggers
        self.console = console or Console()
        self.progress = progress
        self.rng = np.random.default_rng(seed)
        self.state = {"stage": "v", "step": 0, "evals": [], "wall_s": 0.0}
        self._t_mark = time.time()
        self._ckpt: tuple[str, int] | None = None  # (stage, step) of the last checkpoint written or resumed
        self._alpha_table: torch.Tensor | None = None  # the frozen α̂ table read from a checkpoint (resume)
        self.label = f"{spec.suite}/{spec.task} {spec.variant.name} seed{seed}"

    # ---------------------------------------------------------------- checkpoints
    def resume(self) -> bool:
        """Restore the run's checkpoint, if any (and drop log rows written after it)."""
        ck = self.run.load_checkpoint()
        if ck is None:
            return False
        path = self.run.file(self.run.CHECKPOINT)
        with restoring(path, "learner"):
            self.learner.load_state_dict(ck["learner"])
        with restoring(path, "normalizer"):
            self.normalizer.load_state_dict(ck["normalizer"])
        with restoring(path, "rng"):
            self.rng.bit_generator.state = ck["rng"]
        with restoring(path, "torch_rng"):
            torch.set_rng_state(ck["torch_rng"])
        if ck.get("cuda_rng") is not None and torch.cuda.is_available():
            with restoring(path, "cuda_rng"):
                torch.cuda.set_rng_state_all(ck["cuda_rng"])
        self.state = ck["state"]
        self._alpha_table = ck.get("alpha_table")
        self._ckpt = (self.state["stage"], self.state["step"])
        self.console.print(f"[yellow]resuming {self.run.path} at stage {self.state['stage']} step "
                           f"{self.state['step']}[/yellow]")
        self.run.truncate_logs(self.state["step"] if self.state["stage"] == "policy" else 0)
        return True

    def diverged(self, stage: str, step: int, values: dict[str, float]) -> None:
        """Stop on the first NaN or inf loss: the run keeps its last good checkpoint (nothing after it is
        written), so a re-run with other settings, or after a fix, resumes from there."""
        bad = [k for k, x in values.items() if not math.isfinite(x)]
        if bad:
            where = f"stage {self._ckpt[0]} step {self._ckpt[1]}" if self._ckpt else "none yet"
            raise BenchError(f"{self.run.path}: training diverged at {stage} step {step}: {bad[0]} = {values[bad[0]]}; "
                             f"the last good checkpoint ({where}) is kept; lower the learning rate or check the data")

    def checkpoint(self, kept: bool = False) -> None:
        """The run's checkpoint.pt; with ``kept``, the same state into ``checkpoints/step_<N>.pt`` instead
        (``train.keep_checkpoints``: the weights of every evaluation, for ``rescore``)."""
        if not kept:
            self._ckpt = (self.state["stage"], self.state["step"])
        now = time.time()
        self.state["wall_s"] += now - self._t_mark
        self._t_mark = now
        state = {
            "learner": self.learner.state_dict(), "learner_init": self.learner.init_args,
            "normalizer": self.normalizer.state_dict(), "rng": self.rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
            "cuda_rng": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None, "state": self.state,
            "spec_hash": self.spec.hash(),  # a resume under any other spec is refused (RunDir.load_checkpoint)
            # the frozen α̂ the policy stage reads (None before it is frozen, and for a constant α̂)
            "alpha_table": None if self.sampler.flat.alpha is None else torch.from_numpy(self.sampler.flat.alpha),
        }
        if kept:
            self.run.save_kept(state, self.state["step"])
        else:
            self.run.save_checkpoint(state)

    # ---------------------------------------------------------------- stages
    def fit(self) -> dict:
        """Run (or finish) every stage; returns the final state (``evals``, ``wall_s``) and α̂'s statistics."""
        self._t_mark = time.time()
        own = None  # the display fit opens and closes, when it was given none
        if self.progress is None:
            own = self.progress = make_progress(self.console)
        progress = self.progress
        self.log = Loggers(self.run, self.logger_names, self.state["step"])
        try:
            with own if own is not None else contextlib.nullcontext(), interrupt.graceful_interrupt(self.console):
                if has_value_stages(self.spec):
                    self._value_stages(progress)
                self.state["stage"] = "policy"
                alpha_stats = self._freeze_alpha()  # after the stages or after resuming past them
                self._policy_stage(progress)
        finally:
            self.log.close()
        return {**self.state, "alpha": alpha_stats}

    def _value_stages(self, progress: ProgressDisplay) -> None:
        """Stages 1-2: V (Eq. 2), then α (Eq. 3) against the frozen V; a checkpoint after each."""
        vs, ln = self.spec.value, self.learner
        for stage, n, update, nxt in (("v", vs.v_steps, ln.update_v, "alpha"),
                                      ("alpha", vs.alpha_steps, ln.update_alpha, "policy")):
            if self.state["stage"] != stage:
                continue
            task = progress.add_task(f"{self.label} {stage}", total=n, info="")
            clock = StageClock(self.console, self.label, stage, n, 0)
            rows = []
            for i in range(1, n + 1):
                if interrupt.requested():  # stages 1-2 checkpoint at their end only: this one reruns on resume
                    interrupt.stop(f"{self.run.path}: stopped in stage {stage}; re-run to resume (stage {stage} "
                                   "starts over)")
                loss = update(self.sampler.sample_states(vs.batch_size, self.rng))
                self.diverged(stage, i, {f"{stage}_loss": loss})
                progress.update(task, advance=1)
                clock.tick(i)
                if i % self.spec.train.log_every == 0 or i == n:
                    rows.append({"stage": stage, "step": i, "loss": float(loss)})  # full precision
                    progress.update(task, info=f"loss {loss:.4g}")
            progress.remove_task(task)
            self.run.write_stage_rows(stage, rows)
            self.log.value(stage, rows)
            self.state["stage"] = nxt
            self.checkpoint()

    def _freeze_alpha(self) -> dict:
        """α̂ is frozen from here on: computed once for every dataset observation and, for a learned α̂, kept in
        the sampler's arrays (``FlatData.alpha``), which the policy stage's batches read instead of running the
        alpha network on B × (K+1) observations each step. A resumed run reads the table of its checkpoint
        instead (one table per run, whatever machine resumes it). Reported over every state that starts a
        transition: alpha_hist.json/.png."""
        flat = self.sampler.flat
        if self._alpha_table is not None:
            table = self._checked_table(self._alpha_table, len(flat.obs))
        else:
            table = self.learner.dataset_alpha_hat(flat)
        if self.spec.variant.alpha == "learned":  # VARIANT: a constant α̂ costs nothing to compute per step
            flat.alpha = table
        values = table[flat.step_index]
        stats, png = alpha_histogram(values, f"α̂ over {self.spec.suite}/{self.spec.task}")
        self.run.write_alpha_hist(stats, png)
        return stats

    def _checked_table(self, table: object, rows: int) -> np.ndarray:
        """A checkpoint's α̂ table, refused in one line unless it is float32 of one value per dataset row, each
        in [α_min, 1] (Eq. 3's range): a checkpoint is a file handed around like any other."""
        where = f"{self.run.file(self.run.CHECKPOINT)}: field alpha_table"
        if not isinstance(table, torch.Tensor) or table.dtype != torch.float32 or tuple(table.shape) != (rows,):
            got = (f"{table.dtype} of shape {tuple(table.shape)}" if isinstance(table, torch.Tensor)
                   else type(table).__name__)
            raise BenchError(f"{where} is {got}, not float32 of shape ({rows},) (one α̂ per dataset row); "
                             "delete the run directory to start over")
        out = table.numpy().copy()
        lo = self.spec.value.alpha_min
        if not (np.isfinite(out).all() and out.min() >= lo - 1e-6 and out.max() <= 1.0 + 1e-6):  # fp32 rounding
            raise BenchError(f"{where} holds values outside [{lo}, 1] (min {np.nanmin(out)}, max {np.nanmax(out)}); "
                             "delete the run directory to start over")
        return out

    def _evaluate(self, progress: ProgressDisplay, task: Any, clock: StageClock, log_rows: list[dict]) -> None:
        """The evaluation due at this step (``state["eval_due"]``). An env of the suite's that raises during it
        (a plugin's bug, a simulator fault) ends the run in one line with a checkpoint at this step, the
        evaluation still due, so nothing trained since the last checkpoint is lost and a resume evaluates first."""
        tr, state, run = self.spec.train, self.state, self.run
        step = state["step"]
        t_eval = time.perf_counter()
        try:
            res = evaluate(self.learner, self.suite, self.spec, self.normalizer, seed=eval_seed(self.seed, step),
                           progress=progress, targets_from_data=self.targets_from_data)
        except (BenchError, KeyboardInterrupt):
            raise
        except Exception as exc:  # noqa: BLE001 - whatever a plugin's env raises, it is reported the same way
            run.append(run.METRICS, log_rows)
            self.log.metrics(log_rows)
            log_rows.clear()
            self.checkpoint()
            first = str(exc).splitlines()[0][:200] if str(exc) else ""
            raise PluginError(f"{self.spec.suite}/{self.spec.task}: the suite's evaluation env raised "
                              f"{type(exc).__name__}: {first} (evaluation at policy step {step}); {run.path}: "
                              f"checkpointed at step {step}, re-run to resume (the evaluation is run again "
                              "first)") from exc
        clock.evaluated(step, time.perf_counter() - t_eval, (tr.steps - 1) // tr.eval_every - step // tr.eval_every + 1)
        state["evals"].append(evaluation_record(step, res))
        state["eval_due"] = None
        run.append(run.EVAL, [{"step": step, **res}])
        if tr.keep_checkpoints:
            self.checkpoint(kept=True)
        self.log.evaluation(step, res["score_mean"], res["return_mean"])
        progress.update(task, info=f"score {res['score_mean']:.1f}")

    def _policy_stage(self, progress: ProgressDisplay) -> None:
        """Stage 3: policy (+ critics) updates, evaluation every eval_every, checkpoints every checkpoint_every."""
        tr, state, run = self.spec.train, self.state, self.run
        task = progress.add_task(f"{self.label} train", total=tr.steps, completed=state["step"], info="")
        clock = StageClock(self.console, self.label, "train", tr.steps, state["step"])
        log_rows: list[dict] = []
        if state.get("eval_due") == state["step"]:  # the evaluation a failed env cut short, run again first
            self._evaluate(progress, task, clock, log_rows)
        while state["step"] < tr.steps:
            if interrupt.requested():  # between two updates: the checkpoint is exact, so the resume is too
                run.append(run.METRICS, log_rows)
                self.log.metrics(log_rows)
                self.checkpoint()
                interrupt.stop(f"{run.path}: stopped at step {state['step']} (checkpointed); re-run to resume")
            logged = (state["step"] + 1) % tr.log_every == 0 or state["step"] + 1 == tr.steps
            metrics = self.learner.update(self.sampler.sample(tr.batch_size, self.rng), diagnose=logged)
            state["step"] += 1
            step = state["step"]
            self.diverged("policy", step, metrics)
            progress.update(task, advance=1)  # before the step's evaluation: the bar shows N/N during it
            clock.tick(step)
            if step % tr.log_every == 0 or step == tr.steps:
                log_rows.append({"step": step, **{k: float(x) for k, x in metrics.items()}})
            if evaluates_at(tr, step):
                state["eval_due"] = step
                self._evaluate(progress, task, clock, log_rows)
            if step % tr.checkpoint_every == 0 or step == tr.steps:
                run.append(run.METRICS, log_rows)
                self.log.metrics(log_rows)
                log_rows = []
                self.checkpoint()
        progress.remove_task(task)
