"""Rollouts with multi-candidate RTG inference (Algorithm 1, end; docs/design.md §2.7).

Each of E parallel environments (a gymnasium ``SyncVectorEnv``, same-step autoreset) carries M
RTG candidates, each with its own RTG history, decremented by the reward each step (in the
units the agent trained on: ``Suite.reward_units``). Every step the learner's ``act`` runs the
policy once on all E·M rows, scores each candidate's action with min_i Q'_i(s_t, ã^i) and acts with
the argmax per environment. Variants without Q use the first target only (M = 1).

Contexts (:class:`Contexts`) are right-padded buffers of K positions, read at each row's last valid
position — the same layout training uses, so the causal mask hides the padding. The same class
serves a loaded run acting one step at a time (:class:`qdffdt_bench.run.api.Agent`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import gymnasium as gym
import numpy as np
import torch

from ..util.errors import BenchError
from .scores import episode_scores

if TYPE_CHECKING:
    from ..algo.learner import Learner
    from ..contract.suite import Suite
    from ..data.normalizers import Normalizer
    from ..specs.schema import EvalSpec, TaskSpec
    from ..util.progress import ProgressDisplay


def candidate_rtgs(eval_spec: EvalSpec, rtg_scale: float, m: int, gen: torch.Generator) -> torch.Tensor:
    """M initial RTGs (scaled): the targets tiled, with N(0, noise²) on rows beyond len(targets)."""
    targets = torch.tensor(eval_spec.targets, dtype=torch.float32) / rtg_scale
    rows = targets.repeat(m // len(targets) + 1)[:m].clone()
    if m > len(targets) and eval_spec.candidate_noise > 0:
        rows[len(targets):] += eval_spec.candidate_noise * torch.randn(m - len(targets), generator=gen)
    return rows


def qt_candidate_rows(hist: torch.Tensor, length: torch.Tensor, m: int, gen: torch.Generator,
                      critic_rtg: torch.Tensor | None = None, has_prev: torch.Tensor | None = None) -> torch.Tensor:
    """QT's candidate set at one step (``eval.candidates = "qt"``), (E, m, K) scaled RTG histories from the T
    targets' histories ``hist`` (E, T, K), read at position ``length − 1``:

        rows 0 … T⌊m/T⌋−1   target j's history, ⌊m/T⌋ times each (target-major)
        rows T⌊m/T⌋ … m−1    histories drawn afresh from N(0, 1)
        every row ≥ T        N(0, 0.1²) added to its current RTG
        row m−1              current RTG = ``critic_rtg`` (min-Q'(s_{t−1}, a_{t−1}) − r_{t−1}, scaled) where
                             ``has_prev`` (the episode has a previous step)

    As QT's code builds them; QT takes the critic's row at t = 0 too, from its zero padding, where we keep the
    row as drawn (a deviation: there is no previous step to read)."""
    E, T, K = hist.shape
    rep = m // T
    rows = hist.repeat_interleave(rep, dim=1)
    if m > T * rep:
        rows = torch.cat([rows, torch.randn((E, m - T * rep, K), generator=gen).to(hist.device)], 1)
    else:
        rows = rows.clone()
    e, last = torch.arange(E, device=hist.device), length - 1
    if m > T:
        cols = torch.arange(T, m, device=hist.device)
        rows[e[:, None], cols[None, :], last[:, None]] += 0.1 * torch.randn((E, m - T), generator=gen).to(hist.device)
    if critic_rtg is not None and has_prev is not None and has_prev.any():
        rows[e[has_prev], m - 1, last[has_prev]] = critic_rtg[has_prev].to(rows.dtype)
    return rows


def n_eval_envs(spec: TaskSpec, episodes: int | None = None) -> int:
    """The vector env's width for an evaluation of ``episodes`` (default ``eval.episodes``): no more envs than
    episodes. The one place this is decided; the plan's probe and estimate ask it too."""
    return min(spec.eval.n_envs, spec.eval.episodes if episodes is None else episodes)


def rollouts_per_evaluation(spec: TaskSpec) -> int:
    """How many sets of ``eval.episodes`` one evaluation plays (what :func:`evaluate` runs): the headline (each
    target alone for a variant without Q and several targets), then each further rule of ``eval.rules`` that is
    not the headline's own and applies to the variant. The plan's estimate counts evaluations by it."""
    es, q = spec.eval, spec.variant.q_learning
    n = 1 if q or len(es.targets) == 1 else len(es.targets)
    own = es.selection if q else "first"
    for rule in es.rules:
        if rule == "data_targets":
            n += 1 if q else len(es.target_quantiles)
        elif rule == "per_target":
            n += len(es.targets) if q else 0
        elif rule != own and q:
            n += 1
    return n


def n_candidates(spec: TaskSpec) -> int:
    """m of Algorithm 1 for this variant: the spec's for Q-augmented variants, else 1 (the first target)."""
    return spec.eval.n_candidates if spec.variant.q_learning else 1


class Contexts:
    """Algorithm 1's inference state for E environments: right-padded K-step contexts of (normalised)
    observations, timesteps and past actions, and M RTG histories (the candidates) per environment."""

    def __init__(self, learner: Learner, spec: TaskSpec, n_envs: int, n_cand: int, obs_example: torch.Tensor,
                 generator: torch.Generator):
        E, M, K, dev = n_envs, n_cand, learner.K, learner.device
        self.learner, self.spec, self.gen, self.K, self.M = learner, spec, generator, K, M
        # QT's set keeps only the targets' histories and rebuilds its M rows at every step (qt_candidate_rows),
        # with the step before's state, action and reward for its critic row
        self.qt = spec.eval.candidates == "qt" and M > 1
        H = len(spec.eval.targets) if self.qt else M
        self.obs = torch.zeros((E, K, *obs_example.shape), dtype=obs_example.dtype, device=dev)
        self.rtg = torch.zeros((E, H, K), device=dev)
        if self.qt:
            self.prev_obs = torch.zeros((E, *obs_example.shape), dtype=obs_example.dtype, device=dev)
            self.prev_action = torch.zeros((E,), dtype=torch.long, device=dev) if learner.discrete else \
                torch.zeros((E, learner.action_dim), device=dev)
            self.prev_reward = torch.zeros(E, device=dev)
            self.has_prev = torch.zeros(E, dtype=torch.bool, device=dev)
        self.timestep = torch.zeros((E, K), dtype=torch.long, device=dev)
        self.actions = torch.zeros((E, K), dtype=torch.long, device=dev) if learner.discrete else \
            torch.zeros((E, K, learner.action_dim), device=dev)
        self.length = torch.ones(E, dtype=torch.long, device=dev)
        self.t = torch.zeros(E, dtype=torch.long, device=dev)
        self.rows = torch.arange(E, device=dev)

    def start(self, i: int, obs: torch.Tensor) -> None:
        """A new episode in environment ``i`` from its first (normalised) observation."""
        for buf in (self.obs, self.rtg, self.timestep, self.actions):
            buf[i].zero_()
        self.obs[i, 0] = obs
        # the paper's M candidates, or QT's T target histories (candidate_rtgs of T rows: the targets, no noise)
        self.rtg[i, :, 0] = candidate_rtgs(self.spec.eval, self.spec.data.rtg_scale, self.rtg.shape[1],
                                           self.gen).to(obs.device)
        if self.qt:
            self.has_prev[i] = False
        self.length[i], self.t[i] = 1, 0

    def act(self) -> torch.Tensor:
        """(E, ...) actions for the current contexts (see ``Learner.act``)."""
        es = self.spec.eval
        rtg = self.rtg
        if self.qt:
            critic = None
            if self.has_prev.any():
                q = self.learner.candidate_values(self.prev_obs, self.prev_action)
                critic = (q / self.spec.data.reward_scale - self.prev_reward) / self.spec.data.rtg_scale
            rtg = qt_candidate_rows(self.rtg, self.length, self.M, self.gen, critic, self.has_prev)
        return self.learner.act(self.obs, rtg, self.timestep, self.actions, self.length,
                                sample=es.sample_discrete, generator=self.gen, selection=es.selection,
                                temperature=es.softmax_temperature)

    def push(self, action: torch.Tensor, reward: np.ndarray, obs: torch.Tensor, ended: np.ndarray) -> None:
        """After a step: environments that ended start anew from ``obs`` (same-step autoreset); the others
        append (s_{t+1}, R̂ − r_t/rtg_scale, t + 1) and remember the action they took."""
        for i in np.flatnonzero(ended):
            self.start(int(i), obs[i])
        live = torch.as_tensor(~ended, device=self.obs.device)
        if not live.any():
            return
        K, rows, last = self.K, self.rows, self.length - 1
        self.actions[rows[live], last[live]] = action[live].to(self.actions.dtype)
        spent = torch.as_tensor(reward, dtype=torch.float32, device=self.obs.device)
        if self.qt:
            r = rows[live]
            self.prev_obs[r] = self.obs[r, last[live]]
            self.prev_action[r] = action[live].to(self.prev_action.dtype)
            self.prev_reward[r] = spent[live]
            self.has_prev[r] = True
        new_rtg = self.rtg[rows, :, last] - spent[:, None] / self.spec.data.rtg_scale
        slide = live & (self.length == K)
        if slide.any():
            for buf in (self.obs, self.timestep, self.actions):
                buf[slide] = torch.roll(buf[slide], -1, 1)
            self.rtg[slide] = torch.roll(self.rtg[slide], -1, 2)
        self.length = torch.where(live & (self.length < K), self.length + 1, self.length)
        self.t[live] += 1
        r, j = rows[live], (self.length - 1)[live]
        self.obs[r, j] = obs[live]
        self.rtg[r, :, j] = new_rtg[live]
        self.timestep[r, j] = self.t.clamp(max=self.spec.model.max_timestep)[live]
        self.actions[r, j] = 0


class VideoRecorder(gym.Wrapper):
    """Writes each of the first ``max_episodes`` episodes of one env as ``<dir>/<prefix>-episode<k>.mp4``.

    imageio (with imageio-ffmpeg's bundled ffmpeg) rather than gymnasium's RecordVideo: RecordVideo
    needs moviepy and its dependencies for the same ffmpeg call; the final frame of each episode is
    kept even under the vector env's same-step autoreset, because frames are taken inside ``step``."""

    def __init__(self, env: gym.Env, out_dir: Path, prefix: str, max_episodes: int):
        super().__init__(env)
        self.out_dir, self.prefix, self.max_episodes = Path(out_dir), prefix, max_episodes
        self.episode = 0
        self.frames: list[Any] = []  # rgb_array frames (gymnasium types render()'s result loosely)
        self.fps = int(env.metadata.get("render_fps") or 30)

    def reset(self, **kw: Any):
        out = self.env.reset(**kw)
        self.frames = [self.env.render()] if self.episode < self.max_episodes else []
        return out

    def step(self, action: Any):
        out = self.env.step(action)
        if self.episode < self.max_episodes:
            self.frames.append(self.env.render())
            if out[2] or out[3]:
                self._write()
        if out[2] or out[3]:
            self.episode += 1
        return out

    def _write(self) -> None:
        import imageio.v2 as imageio

        from ..util.files import atomic_save

        path = self.out_dir / f"{self.prefix}-episode{self.episode}.mp4"
        atomic_save(path, lambda tmp: imageio.mimwrite(tmp, self.frames, fps=self.fps, format="FFMPEG"))
        self.frames = []


def make_vector_env(suite: Suite, spec: TaskSpec, n_envs: int, video_dir: Path | None = None,
                    quota: list[int] | None = None,
                    say: Callable[[str], object] = print) -> gym.vector.SyncVectorEnv | gym.vector.AsyncVectorEnv:
    """``say``: where the one line naming a headless OpenGL backend goes (video of a MuJoCo env, no display)."""
    from ..util.headless import use_headless_gl, uses_mujoco

    def make(i: int):
        def thunk():
            if video_dir is None:
                return _time_limited_env(suite, spec)
            try:
                env = suite.make_env(spec, render_mode="rgb_array")
            except TypeError as exc:
                raise BenchError(f"suite '{spec.suite}' cannot record video: its make_env takes no render_mode "
                                 f"({exc})") from exc
            if uses_mujoco(env):  # before its first frame: MuJoCo's OpenGL context is made then
                try:
                    use_headless_gl(say)
                except BenchError:
                    env.close()
                    raise
            episodes = cast(list[int], quota)[i]  # given with video_dir (evaluate's quota per env)
            return VideoRecorder(gym.wrappers.TimeLimit(env, spec.eval.horizon), video_dir, f"env{i}", episodes)
        return thunk

    if spec.eval.vector == "async" and n_envs > 1 and video_dir is None:  # video frames stay in this process
        # each worker gets (suite, spec) alone: a closure would carry ``say`` and with it the console's lock,
        # which cannot be pickled (a sweep's evaluations print through one)
        thunks = [functools.partial(_time_limited_env, suite, spec) for _ in range(n_envs)]
        return gym.vector.AsyncVectorEnv(thunks, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    return gym.vector.SyncVectorEnv([make(i) for i in range(n_envs)],
                                    autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)


def _time_limited_env(suite: Suite, spec: TaskSpec) -> gym.Env:
    return gym.wrappers.TimeLimit(suite.make_env(spec), spec.eval.horizon)


def data_targets(spec: TaskSpec, episode_returns: np.ndarray) -> list[float]:
    """Rule ``data_targets``' targets: the ``eval.target_quantiles`` of the dataset's episode returns (each
    episode's sum of rewards in the agent's units: the RTG of its start state), highest quantile first."""
    qs = sorted(spec.eval.target_quantiles, reverse=True)
    return [float(x) for x in np.quantile(np.asarray(episode_returns, np.float64), qs)]


def evaluate(learner: Learner, suite: Suite, spec: TaskSpec, normalizer: Normalizer, seed: int,
             episodes: int | None = None, progress: ProgressDisplay | None = None,
             video_dir: Path | None = None, targets_from_data: list[float] | None = None) -> dict:
    """Run ``episodes`` episodes; returns per-episode returns, successes and scores. ``video_dir``: also
    write every episode there as an MP4 (needs the ``video`` extra).

    Variants without Q have no candidates to choose among, so, as DT's own evaluation does, they are
    evaluated once per target of ``eval.targets`` (same seeds): ``per_target`` holds each target's
    ``score_mean`` and ``return_mean``; the top-level numbers are the first target's (the spec's primary
    one), so they mean the same for every variant. ``targets_from_data``: rule ``data_targets``' targets
    (:func:`data_targets`); that rule is left out without them."""
    res = _headline(learner, suite, spec, normalizer, seed, episodes, progress, video_dir)
    if spec.eval.rules:
        res["rules"] = _rules(learner, suite, spec, normalizer, seed, episodes, progress, res, targets_from_data)
    return res


def _with_eval(spec: TaskSpec, **update: Any) -> TaskSpec:
    return spec.model_copy(update={"eval": spec.eval.model_copy(update=update)})


def _headline(learner: Learner, suite: Suite, spec: TaskSpec, normalizer: Normalizer, seed: int, episodes: int | None,
              progress: ProgressDisplay | None, video_dir: Path | None) -> dict:
    targets = spec.eval.targets
    if spec.variant.q_learning or len(targets) == 1:
        return _evaluate(learner, suite, spec, normalizer, seed, episodes, progress, video_dir)
    per = _per_target(learner, suite, spec, normalizer, seed, episodes, progress, video_dir)
    return {**per[0][1], "per_target": [row for row, _ in per]}


def _per_target(learner: Learner, suite: Suite, spec: TaskSpec, normalizer: Normalizer, seed: int,
                episodes: int | None, progress: ProgressDisplay | None, video_dir: Path | None = None
                ) -> list[tuple[dict, dict]]:
    """Each target of ``eval.targets`` alone (one candidate, same seeds): its row and its whole result."""
    out = []
    for i, target in enumerate(spec.eval.targets):
        r = _evaluate(learner, suite, _with_eval(spec, targets=[target], n_candidates=1), normalizer, seed,
                      episodes, progress, video_dir if i == 0 else None)
        out.append(({"target": target, "score_mean": r["score_mean"], "return_mean": r["return_mean"]}, r))
    return out


def _rules(learner: Learner, suite: Suite, spec: TaskSpec, normalizer: Normalizer, seed: int, episodes: int | None,
           progress: ProgressDisplay | None, headline: dict, targets_from_data: list[float] | None = None
           ) -> dict[str, dict]:
    """``eval.rules``: the same weights under each further rule, with the headline's env seeds. A rule that is
    the headline's own is not run again; rules that need Q are left out for variants without it."""
    es, q = spec.eval, spec.variant.q_learning
    own = es.selection if q else "first"
    out: dict[str, dict] = {}
    for rule in es.rules:
        if rule == "data_targets":
            if targets_from_data is None:
                continue
            data_spec = _with_eval(spec, targets=targets_from_data)
            r = _headline(learner, suite, data_spec, normalizer, seed, episodes, progress, None)
            out[rule] = {"score_mean": r["score_mean"], "return_mean": r["return_mean"], "targets": targets_from_data,
                         **({"per_target": r["per_target"]} if "per_target" in r else {})}
        elif rule == "per_target":
            rows = headline.get("per_target") if not q else None
            if rows is None:
                rows = [row for row, _ in _per_target(learner, suite, spec, normalizer, seed, episodes, progress)]
            out[rule] = {"score_mean": float(np.mean([r["score_mean"] for r in rows])),
                         "return_mean": float(np.mean([r["return_mean"] for r in rows])), "per_target": rows}
        elif rule == "qt":
            if q:
                qt = _with_eval(spec, candidates="qt", n_candidates=max(es.qt_candidates, len(es.targets)),
                                selection="softmax")
                r = _evaluate(learner, suite, qt, normalizer, seed, episodes, progress, None)
                out[rule] = {"score_mean": r["score_mean"], "return_mean": r["return_mean"]}
        elif rule == own:
            out[rule] = {"score_mean": headline["score_mean"], "return_mean": headline["return_mean"]}
        elif q:
            r = _evaluate(learner, suite, _with_eval(spec, selection=rule), normalizer, seed, episodes, progress, None)
            out[rule] = {"score_mean": r["score_mean"], "return_mean": r["return_mean"]}
    return out


@torch.no_grad()
def _evaluate(learner: Learner, suite: Suite, spec: TaskSpec, normalizer: Normalizer, seed: int, episodes: int | None,
              progress: ProgressDisplay | None, video_dir: Path | None) -> dict:
    es = spec.eval
    episodes = es.episodes if episodes is None else episodes
    if episodes < 1:
        raise BenchError(f"episodes: expected a number of episodes >= 1 (got {episodes})")
    E, M = n_eval_envs(spec, episodes), n_candidates(spec)
    quota = np.array([episodes // E + (i < episodes % E) for i in range(E)])
    dev = learner.device
    gen = torch.Generator().manual_seed(seed)
    console = getattr(progress, "console", None)
    say = print if console is None else (lambda line: console.print(line, highlight=False, soft_wrap=True))
    env = make_vector_env(suite, spec, E, video_dir, quota.tolist(), say)
    obs_np, _ = env.reset(seed=[seed * 1000 + i for i in range(E)])

    def norm(o: np.ndarray):
        return torch.as_tensor(normalizer.apply(np.asarray(o)), device=dev)

    first = norm(obs_np)
    ctx = Contexts(learner, spec, E, M, first[0], gen)
    for i in range(E):
        ctx.start(i, first[i])
    ep_ret = np.zeros(E)
    done = np.zeros(E, dtype=np.int64)
    returns: list[float] = []
    successes: list[bool] = []
    diag = CriticDiagnostics(M, spec.train.gamma, spec.data.reward_scale, E) \
        if spec.variant.q_learning and M > 1 and es.selection != "first" else None
    task = None if progress is None else progress.add_task(f"eval {spec.suite}/{spec.task}", total=episodes, info="",
                                                           quiet=True)
    try:  # the envs are closed however the loop ends (async workers are processes)
        while (done < quota).any():
            action = ctx.act()
            if diag is not None and learner.last_pick is not None:
                diag.step(learner.last_pick, ctx.t.cpu().numpy() == 0, done < quota)
            obs_np, rew, term, trunc, info = env.step(action.cpu().numpy())
            ended = term | trunc
            if diag is not None:
                diag.rewards(suite.reward_units(spec, np.asarray(rew)), ended, done < quota)
            final_info = info.get("final_info", {})
            ep_ret += rew
            for i in np.flatnonzero(ended):
                if done[i] < quota[i]:
                    returns.append(float(ep_ret[i]))
                    ok = "success" in final_info and final_info.get("_success", np.ones(E, bool))[i]
                    successes.append(bool(final_info["success"][i]) if ok else False)
                    if progress is not None and task is not None:
                        progress.update(task, advance=1, info=f"last return {returns[-1]:.1f}")
                done[i] += 1
                ep_ret[i] = 0.0
            ctx.push(action, suite.reward_units(spec, np.asarray(rew)), norm(obs_np), ended)
    finally:
        env.close()
    if progress is not None and task is not None:
        progress.remove_task(task)
    scores = episode_scores(returns, successes, es)
    out = {
        "returns": [float(x) for x in returns],
        "successes": successes,
        "scores": [float(x) for x in scores],
        "score_mean": float(np.mean(scores)),
        "return_mean": float(np.mean(returns)),
    }
    if diag is not None:
        out["critic"] = diag.summary()
    return out


class CriticDiagnostics:
    """What the critic did in a Q variant's evaluation: how often each candidate was picked,
    how far apart the candidates' min-Q′ were (to set beside the critic's TD error, √critic_loss in
    metrics.jsonl), and the calibration at the start states: min-Q′(s₀, a₀) of the action taken against the
    discounted return the episode then collected (Σ γᵗ rₜ · reward_scale: the units the critic learned in)."""

    def __init__(self, m: int, gamma: float, reward_scale: float, n_envs: int):
        self.gamma, self.scale = gamma, reward_scale
        self.picks = np.zeros(m, dtype=np.int64)
        self.spread_sum, self.spread_n = 0.0, 0
        self.q_start: list[float] = []
        self.disc, self.discount = np.zeros(n_envs), np.ones(n_envs)
        self.disc_returns: list[float] = []

    def step(self, last_pick: tuple[torch.Tensor, torch.Tensor | None], first: np.ndarray, counted: np.ndarray) -> None:
        best, q = last_pick
        if q is None:
            return
        idx, qv = best.cpu().numpy(), q.float().cpu().numpy()
        self.picks += np.bincount(idx[counted], minlength=len(self.picks))
        spread = (qv.max(1) - qv.min(1))[counted]
        self.spread_sum, self.spread_n = self.spread_sum + float(spread.sum()), self.spread_n + len(spread)
        starts = first & counted
        self.q_start += qv[np.flatnonzero(starts), idx[starts]].tolist()

    def rewards(self, rew: np.ndarray, ended: np.ndarray, counted: np.ndarray) -> None:
        self.disc += self.discount * np.asarray(rew, dtype=np.float64) * self.scale
        self.discount *= self.gamma
        for i in np.flatnonzero(ended):
            if counted[i]:
                self.disc_returns.append(float(self.disc[i]))
            self.disc[i], self.discount[i] = 0.0, 1.0

    def summary(self) -> dict:
        def mean(xs: list[float]) -> float | None:
            return float(np.mean(xs)) if xs else None

        spread = self.spread_sum / self.spread_n if self.spread_n else None
        return {"picks": self.picks.tolist(), "steps": self.spread_n, "q_spread_mean": spread,
                "q_start_mean": mean(self.q_start), "starts": len(self.q_start),
                "return_discounted_mean": mean(self.disc_returns)}
