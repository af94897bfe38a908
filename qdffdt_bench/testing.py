"""A plugin's conformance checker, after gymnasium's ``check_env``: :func:`check_suite` exercises the contract
of :class:`qdffdt_bench.contract.suite.Suite` (docs/plugins.md) the way the core uses it, and names every breach in one
line, all of them at once.

    from qdffdt_bench.testing import check_suite
    check_suite(CorridorSuite())                  # raises SuiteCheckError listing every failure
    check_suite("toy", train=False)               # a registered suite by name; the cheap checks only

What it checks, in order (a phase whose inputs failed is skipped, and the message says so):

1. **spec**: the spec file loads and every task × variant × preset resolves and validates
   (:func:`qdffdt_bench.specs.validate_file`, with the suite's options model); its ``suite`` key is
   ``Suite.name``; a ``paper`` preset and the checked preset exist; ``Suite.check`` is clean for every task ×
   preset; every encoder and normalizer a spec names is registered; the suite's class attributes have their
   types.
2. **env** (one task: ``task``, else the first default task): ``env_spaces(spec)`` are the spaces of
   ``make_env(spec)``'s env, a ``Box`` of observations and a ``Discrete`` (from 0) or finite ``Box`` of
   actions; ``make_env`` takes ``render_mode``; ``reset``/``step`` return gymnasium's tuples with observations
   of the space's shape and dtype, real rewards and bool flags, for a few random actions.
3. **data**, in a temporary Minari store (``$MINARI_DATASETS_PATH`` points there for the duration, and is
   restored after): a tiny dataset (``collect_steps``) collects, or loads from the first source present; its
   observations (after ``obs_transform``) have the env's per-step shape (stacked ``data.frame_stack`` deep)
   and dtype, its actions fit the action space; what it declares passes the suite's own
   ``declared_fields`` (a dataset the suite collects must pass its own task check, as
   :func:`qdffdt_bench.data.task_check.check_task` applies it); ``postprocess`` keeps the shapes and dtypes;
   ``reward_units`` keeps the shape, gives finite real numbers and leaves its argument alone (the core
   scores the data from the rewards it was given); ``episode_successes`` gives one bool per episode
   (``eval.score = "success"``); then the core's own :func:`~qdffdt_bench.data.sources.load_dataset` with
   its validation against ``env_spaces`` (finite values, action bounds, episode ends).
4. **train** (``train=True``): :func:`qdffdt_bench.run.api.train` at the preset with tiny overrides (``steps``
   updates of each stage, one evaluation episode of at most ``horizon`` steps, one env) gives a finite
   score, and the run loads back (:func:`qdffdt_bench.run.api.load`) and acts in its env.

The checks use the suite as the core does, through its public members only; they prove the contract, not
the suite's numbers (a smoke preset that learns is the plugin author's check, docs/plugins.md §4).
"""

from __future__ import annotations

import contextlib
import inspect
import io
import json
import math
import shutil
import tempfile
import time
import traceback
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from .contract.suite import Suite
from .util.errors import BenchError, SpecError, UnknownNameError

if TYPE_CHECKING:
    import gymnasium as gym

    from .contract.registry import Registry
    from .data.trajectories import Dataset
    from .specs.schema import TaskSpec

ENV_STEPS = 5
"""Random-action steps taken in the evaluation env (fewer when an episode ends)."""
LABELS = {"obs": "observations", "act": "actions", "rew": "rewards"}
BATCH = 16
"""The training check's batch size at most (a few updates prove the path, not the numbers)."""


class SuiteCheckError(BenchError, AssertionError):
    """:func:`check_suite` found failures: ``failures`` holds one line per problem (``"<phase>: <what>"``)
    and the message lists them all. An ``AssertionError`` too, so a plugin's pytest test shows it as one."""

    def __init__(self, header: str, failures: list[str], skipped: list[str]):
        self.failures, self.skipped = failures, skipped
        lines = [f"{header}: {len(failures)} failure{'s' if len(failures) != 1 else ''}",
                 *(f"  {line}" for line in failures)]
        if skipped:
            lines.append(f"  (not run, as their inputs failed: {', '.join(skipped)})")
        super().__init__("\n".join(lines))


def check_suite(suite: Suite | type[Suite] | str, task: str | None = None, *, registry: Registry | None = None,
                store: str | Path | None = None, variant: str = "qdffdt", preset: str = "smoke",
                collect_steps: int | None = 500, steps: int = 4, horizon: int | None = 50, train: bool = True,
                overrides: Mapping[str, Any] | None = None) -> dict[str, float]:
    """Check ``suite`` against the plugin contract (this module's docstring lists what is checked); raise
    :class:`SuiteCheckError` listing every failure, one line each, after running every check whose inputs
    are sound. Returns the seconds each phase took (``{"spec": ..., "env": ..., "data": ..., "train": ...}``).

    Args:
        suite: a suite object, a ``Suite`` subclass (built with no arguments, as the registry does) or the
            name of a registered suite (looked up in ``registry``).
        task: the task the env, data and training checks use (default: the first of ``default_tasks``); the
            spec checks cover every task.
        registry: where a suite name, and the encoders and normalizers its specs name, are looked up (default:
            :func:`~qdffdt_bench.contract.registry.default_registry` for a name, the built-ins for a suite object).
        store: the Minari store the tiny dataset goes to and is read from (default: a temporary one, removed
            afterwards). Give a scratch directory to reuse a collection between checks; never a store of real
            data, where a tiny dataset would take the preset's id.
        variant, preset: what the dynamic checks resolve (the preset must be a small one).
        collect_steps: ``data.collect_steps`` of the tiny dataset (None: the preset's).
        steps: ``train.steps`` (and ``value.v_steps``, ``value.alpha_steps``) of the training check.
        horizon: the evaluation horizon is cut to this many steps (None: the preset's ``eval.horizon``).
        train: run the training check (the expensive one); False checks spec, env and data only.
        overrides: further spec overrides for the dynamic checks (dotted keys, e.g.
            ``{"options.behavior_episodes": 1}``), applied after the checker's own.
    """
    from .contract.registry import Registry, default_registry

    if isinstance(suite, str):
        source_registry = registry or default_registry()
        suite = source_registry.suite(suite)
    else:
        source_registry = registry or Registry()
        if isinstance(suite, type):
            suite = suite()
    run = _Check(suite, source_registry, task)
    with _store(store):
        run.phase("spec", check_specs, preset)
        spec = run.phase("setup", tiny_spec, variant, preset, collect_steps, steps, horizon, overrides)
        run.phase("env", check_env, spec, needs=("setup",))
        run.phase("data", check_data, spec, needs=("setup", "spaces"))
        if train:
            run.phase("train", check_training, spec, variant, preset,
                      needs=("spec", "setup", "env", "data", "declared"))
    if run.failures:
        raise SuiteCheckError(f"check_suite({suite.name!r}, task {run.task!r}, preset {preset!r})", run.failures,
                              run.skipped)
    return {k: v for k, v in run.seconds.items() if k != "setup"}


@contextlib.contextmanager
def _store(store: str | Path | None) -> Iterator[Path]:
    """``$MINARI_DATASETS_PATH`` at ``store`` (a temporary directory when None) for the duration."""
    from .data.minari_io import store_at

    path = Path(store) if store is not None else Path(tempfile.mkdtemp(prefix="qdffdt-check-store-"))
    path.mkdir(parents=True, exist_ok=True)
    try:
        with store_at(path):
            yield path
    finally:
        if store is None:
            shutil.rmtree(path, ignore_errors=True)


def _one_line(exc: BaseException) -> str:
    """An exception in one line: a harness error is its message (it names file, field and value); anything
    else gets its type and the place it was raised (the plugin's code, usually)."""
    if isinstance(exc, SpecError):
        return "; ".join(exc.lines)
    text = " ".join(str(exc).split())
    if isinstance(exc, BenchError):
        return text
    frames = traceback.extract_tb(exc.__traceback__)
    where = f" (at {Path(frames[-1].filename).name}:{frames[-1].lineno} in {frames[-1].name})" if frames else ""
    return f"{type(exc).__name__}: {text}{where}"


def _space(space: gym.Space) -> str:
    return " ".join(repr(space).split())


class _Failed(Exception):
    """A phase cannot go on (its failure is already recorded)."""


class _Check:
    """What a check_suite run has found so far: its failures and skipped phases, the phases broken (so those that
    need them are skipped), each phase's seconds. Each phase is a function of it below (``check_specs``,
    ``tiny_spec``, ``check_env``, ``check_data``, ``check_training``), as gymnasium's env checker's are."""

    def __init__(self, suite: Suite, registry: Registry, task: str | None) -> None:
        self.suite, self.registry, self.task = suite, registry, task
        self.failures: list[str] = []
        self.skipped: list[str] = []
        self.seconds: dict[str, float] = {}
        # phases that failed, and "spaces" until env_spaces gave a pair (later phases that need them are skipped)
        self.broken: set[str] = {"spaces"}
        self.spaces: tuple | None = None
        self.overrides: dict[str, Any] = {}
        self.check_problems: dict[tuple[str, str], list[str]] = {}  # (task, preset) -> Suite.check's lines

    def fail(self, phase: str, message: str) -> None:
        line = f"{phase}: {message}"
        if line not in self.failures:
            self.failures.append(line)
            self.broken.add(phase)

    def phase(self, name: str, fn: Callable[..., Any], *args: Any, needs: tuple[str, ...] = ()):
        """``fn(self, *args)`` as phase ``name``, unless a phase it ``needs`` is broken; a failure is recorded."""
        if any(n in self.broken for n in needs):
            if name != "setup":
                self.skipped.append(name)
            self.broken.add(name)
            return None
        t0 = time.perf_counter()
        n_before = len(self.failures)
        try:
            return fn(self, *args)
        except _Failed:
            self.broken.add(name)
            return None
        except Exception as exc:  # noqa: BLE001 - a plugin's exception is a failure to report, not a crash
            self.fail(name, _one_line(exc))
            return None
        finally:
            self.seconds[name] = time.perf_counter() - t0
            if len(self.failures) > n_before:
                self.broken.add(name)


# ------------------------------------------------------------------ spec
def check_specs(chk: _Check, preset: str) -> None:
    from .specs import load_suite_file, validate_file
    from .specs.variants import all_structures

    s = chk.suite
    if not isinstance(s.name, str) or not s.name:
        chk.fail("spec", f"Suite.name: expected the suite's name, a non-empty string (got {s.name!r})")
    for attr, ok, want in (
        ("collect_chunk_steps", lambda v: v is None or (isinstance(v, int) and v > 0), "None or an int > 0"),
        ("collect_steps_per_s", lambda v: v is None or (isinstance(v, (int, float)) and v > 0),
         "None or a number > 0"),
        ("hdf5_terminals_end_episodes", lambda v: isinstance(v, bool), "a bool"),
        ("options_model", lambda v: v is None or (isinstance(v, type) and hasattr(v, "model_validate")),
         "None or a pydantic model class"),
    ):
        value = getattr(s, attr, None)
        if not ok(value):
            chk.fail("spec", f"Suite.{attr}: expected {want} (got {value!r})")
    path = getattr(s, "spec_path", None)
    if path is None:
        chk.fail("spec", "Suite.spec_path: not set (the suite's TOML spec file, a pathlib.Path)")
        raise _Failed
    try:
        sf = load_suite_file(path)
    except SpecError as exc:
        for line in exc.lines:
            chk.fail("spec", line)
        raise _Failed from None
    if sf.suite != s.name:
        chk.fail("spec", f"{path}: suite = {sf.suite!r}, but Suite.name is {s.name!r} (one name: the entry "
                          "point's, Suite.name and the spec file's)")
    chk.task = chk.task or sf.default_tasks[0]
    if chk.task not in sf.tasks:
        chk.fail("spec", f"task {chk.task!r}: not a task of {path} (tasks: {', '.join(sf.tasks)})")
    for needed in dict.fromkeys(("paper", preset)):
        if needed not in sf.presets:
            chk.fail("spec", f"{path}: no [presets.{needed}] (presets: {', '.join(sf.presets) or 'none'})")
    for line in validate_file(path, all_structures(), s.options_model):
        chk.fail("spec", line)
    where: dict[str, dict[str, list[str]]] = {}  # problem -> task -> presets, so each problem is one line
    for t in sf.tasks:
        for p in sf.presets:
            try:
                spec = s.spec(t, "qdffdt", p)
            except SpecError:
                continue  # validate_file named it
            chk.check_problems[(t, p)] = s.check(spec)
            found = [f"Suite.check: {problem}" for problem in chk.check_problems[(t, p)]]
            found += _unregistered(chk, spec)
            for problem in found:
                where.setdefault(problem, {}).setdefault(t, []).append(p)
    for problem, tasks in where.items():
        chk.fail("spec", f"{path}: {_places(tasks)}: {problem}")


def _unregistered(chk: _Check, spec: TaskSpec) -> list[str]:
    """The spec's encoder and normaliser, where the registry has no such name."""
    out = []
    for kind, table, name, key in (("encoder", chk.registry.encoders, spec.model.encoder, "model.encoder"),
                                   ("normalizer", chk.registry.normalizers, spec.data.obs_normalizer,
                                    "data.obs_normalizer")):
        if name not in table:
            out.append(f"{key} = {name!r} is not a registered {kind} (known: {', '.join(table.names())}; a "
                       "plugin's own: pass check_suite its registry)")
    return out


def tiny_spec(chk: _Check, variant: str, preset: str, collect_steps: int | None, steps: int, horizon: int | None,
              overrides: Mapping[str, Any] | None):
    from .specs import nest

    if chk.task is None:
        raise _Failed  # the spec phase said why
    try:
        base = chk.suite.spec(chk.task, variant, preset)
    except (SpecError, UnknownNameError):
        if "spec" in chk.broken:
            raise _Failed from None  # the spec phase named it
        raise
    tiny: dict[str, Any] = {
        "train.steps": steps, "train.eval_every": steps, "train.checkpoint_every": steps,
        "train.log_every": steps, "value.v_steps": steps, "value.alpha_steps": steps,
        "eval.episodes": 1, "eval.n_envs": 1, "seeds": 1, "train.batch_size": min(BATCH, base.train.batch_size),
        "value.batch_size": min(BATCH, base.value.batch_size),
    }
    if collect_steps is not None:
        tiny["data.collect_steps"] = collect_steps
    if horizon is not None:
        tiny["eval.horizon"] = min(horizon, base.eval.horizon)
    tiny.update(overrides or {})
    chk.overrides = tiny
    spec = chk.suite.spec(chk.task, variant, preset, nest(dict(tiny)))
    problems = chk.suite.check(spec)
    for problem in (p for p in problems if p not in chk.check_problems.get((chk.task, preset), [])):
        chk.fail("spec", f"tasks.{chk.task} with the checker's overrides {tiny}: Suite.check: {problem}")
    if problems:
        raise _Failed
    return spec


# ------------------------------------------------------------------ env
def check_env(chk: _Check, spec: TaskSpec):
    import gymnasium as gym

    s = chk.suite
    try:
        spaces = s.env_spaces(spec)
        obs_space, act_space = spaces
    except Exception as exc:  # noqa: BLE001
        chk.fail("env", f"env_spaces(spec): {_one_line(exc)} (expected (observation space, action space))")
        raise _Failed from None
    chk.spaces = (obs_space, act_space)
    ok = True
    if not isinstance(obs_space, gym.spaces.Box):
        chk.fail("env", f"observation space {_space(obs_space)}: the core reads arrays, expected a Box "
                         "(make_env returns what the agent sees; stored dicts go through obs_transform)")
        ok = False
    if isinstance(act_space, gym.spaces.Discrete):
        if int(act_space.start) != 0:
            chk.fail("env", f"action space {_space(act_space)}: discrete actions start at 0 in the core")
    elif isinstance(act_space, gym.spaces.Box):
        if not (np.all(np.isfinite(act_space.low)) and np.all(np.isfinite(act_space.high))):
            chk.fail("env", f"action space {_space(act_space)}: bounds must be finite (the policy's tanh head "
                             "is scaled to them)")
    else:
        chk.fail("env", f"action space {_space(act_space)}: expected Discrete or Box")
        ok = False
    if ok:  # the data can be checked against them
        chk.broken.discard("spaces")
    params = inspect.signature(s.make_env).parameters
    if "render_mode" not in params and not any(p.kind is p.VAR_KEYWORD for p in params.values()):
        chk.fail("env", "make_env(spec, render_mode=None): takes no render_mode, so `evaluate --video` cannot "
                         "film it (pass it on to the env: 'rgb_array' is asked for only when filming)")
    env = s.make_env(spec)
    try:
        if not isinstance(env, gym.Env):
            chk.fail("env", f"make_env(spec): returned {type(env).__name__}, expected a gymnasium.Env")
            raise _Failed
        for what, mine, theirs in (("observation", env.observation_space, obs_space),
                                   ("action", env.action_space, act_space)):
            if mine != theirs:
                chk.fail("env", f"env_spaces(spec)'s {what} space {_space(theirs)} is not make_env(spec)'s "
                                 f"{_space(mine)}")
        if isinstance(env.observation_space, gym.spaces.Box) and isinstance(
                env.action_space, (gym.spaces.Box, gym.spaces.Discrete)):
            check_rollout(chk, env)
    finally:
        env.close()
    if spec.eval.vector == "async":
        why = _make_env_in_a_worker(s, spec)
        if why:
            chk.fail("env", f"make_env(spec) in an async evaluation's worker (a fresh process that receives the "
                             f"suite pickled, its __init__ not run): {why}; make the env's own needs (e.g. "
                             "gym.register_envs) part of make_env")


def _make_env_in_a_worker(suite: Suite, spec: TaskSpec) -> str | None:
    """What ``eval.vector = "async"`` asks of a suite: (suite, spec) sent to a spawned process as gymnasium's
    AsyncVectorEnv sends its env functions (cloudpickle), and an env made and reset there. None if it works, else
    the one line it failed with."""
    import multiprocessing

    import cloudpickle

    try:
        payload = cloudpickle.dumps((suite, spec))
    except Exception as exc:  # noqa: BLE001
        return f"the suite cannot be pickled ({_one_line(exc)})"
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        return pool.apply(_make_and_reset, (payload,))


def _make_and_reset(payload: bytes) -> str | None:
    import cloudpickle

    try:
        suite, spec = cloudpickle.loads(payload)
        env = suite.make_env(spec)
        try:
            env.reset(seed=0)
        finally:
            env.close()
    except Exception as exc:  # noqa: BLE001 - a plugin's exception is a failure to report
        return _one_line(exc)
    return None


def check_rollout(chk: _Check, env: gym.Env) -> None:
    """Reset and a few random steps, checked against the env's own spaces (whether those are ``env_spaces``'
    is its own line)."""
    space, act_space = env.observation_space, env.action_space

    def bad_obs(obs: Any, where: str) -> str | None:
        a = np.asarray(obs)
        if a.shape != space.shape:
            return f"{where} returns an observation of shape {a.shape}; its observation space's is {space.shape}"
        if a.dtype != space.dtype:
            return f"{where} returns an observation of dtype {a.dtype}; its observation space's is {space.dtype}"
        return None

    out = env.reset(seed=0)
    if not (isinstance(out, tuple) and len(out) == 2 and isinstance(out[1], dict)):
        chk.fail("env", f"reset(seed=0): expected (observation, info dict), got {type(out).__name__} "
                         f"{_short(out)}")
        return
    obs_problem = bad_obs(out[0], "reset()")
    act_space.seed(0)
    for _ in range(ENV_STEPS):
        out = env.step(act_space.sample())
        if not (isinstance(out, tuple) and len(out) == 5):
            chk.fail("env", f"step(action): expected (observation, reward, terminated, truncated, info), got "
                             f"{_short(out)}")
            return
        obs, reward, terminated, truncated, info = out
        obs_problem = obs_problem or bad_obs(obs, "step()")
        # numpy's stubs take no SupportsFloat (gymnasium's reward type); np.ndim takes any object
        if not (np.ndim(reward) == 0  # pyright: ignore[reportArgumentType]
                and np.issubdtype(np.asarray(reward).dtype, np.number) and math.isfinite(float(reward))):
            chk.fail("env", f"step(): reward {reward!r}: expected a finite real number")
        for flag, v in (("terminated", terminated), ("truncated", truncated)):
            if not isinstance(v, (bool, np.bool_)):
                chk.fail("env", f"step(): {flag} {v!r}: expected a bool")
        if not isinstance(info, dict):
            chk.fail("env", f"step(): info {type(info).__name__}: expected a dict")
        if terminated or truncated:
            break
    if obs_problem:
        chk.fail("env", obs_problem)


# ------------------------------------------------------------------ data
def check_data(chk: _Check, spec: TaskSpec) -> None:
    from .data.sources import dataset_status, load_dataset, prepare_dataset, source_chain
    from .data.trajectories import Dataset

    s = chk.suite
    transform = s.obs_transform(spec)
    if transform is not None and not callable(transform):
        chk.fail("data", f"obs_transform(spec): returned {type(transform).__name__}, expected None or a function")
        raise _Failed
    try:
        made = prepare_dataset(spec, s) == "collect"
    except Exception as exc:  # noqa: BLE001
        chk.fail("data", f"collect/find {spec.data.dataset_id}: {_one_line(exc)}")
        raise _Failed from None
    name = dataset_status(spec, s)
    src = next((x for x in source_chain(spec, s, allow_collect=False) if x.name == name), None)
    if src is None:
        chk.fail("data", f"{spec.data.dataset_id}: no source holds it after collection (status {name!r})")
        raise _Failed
    raw = src.load()
    if not isinstance(raw, Dataset) or not raw.trajectories:
        chk.fail("data", f"source {name!r}: loaded {type(raw).__name__} with no episodes; expected a Dataset")
        raise _Failed
    what = "the collected dataset" if made else f"the {name} dataset"
    before = _data_shapes(chk, raw, f"{what} (after obs_transform)")
    if before is None:
        raise _Failed
    obs_space, act_space = spaces = cast(tuple, chk.spaces)  # set by env_phase (this phase needs "spaces")
    stacked = (spec.data.frame_stack, *before["obs"][0]) if spec.data.frame_stack > 1 else before["obs"][0]
    if stacked != tuple(obs_space.shape):
        stack = f" stacked {spec.data.frame_stack} deep" if spec.data.frame_stack > 1 else ""
        chk.fail("data", f"{what}: observations {before['obs'][0]} per step{stack} (after obs_transform), but "
                          f"the env's observation space is {obs_space.shape}")
    elif before["obs"][1] != obs_space.dtype and not all(np.issubdtype(d, np.floating)
                                                         for d in (before["obs"][1], obs_space.dtype)):
        # floats of another width are the normaliser's to convert (D4RL stores float32 of float64 envs)
        chk.fail("data", f"{what}: observations of dtype {before['obs'][1]} (after obs_transform), the env's are "
                          f"{obs_space.dtype}")
    _actions_fit(chk, raw, act_space, what)
    check_metadata(chk, spec, raw, what, made)
    if not _data_broken(chk):
        ds = s.postprocess(spec, raw)
        if not isinstance(ds, Dataset) or not ds.trajectories:
            chk.fail("data", f"postprocess(spec, dataset): returned {type(ds).__name__} with no episodes; "
                              "expected a Dataset")
            raise _Failed
        after = _data_shapes(chk, ds, "postprocess's dataset")
        if after is not None:
            for key, label in LABELS.items():
                if after[key] != before[key]:
                    chk.fail("data", f"postprocess changes the {label} from {_fmt(before[key])} per step to "
                                      f"{_fmt(after[key])}")
            if (ds.discrete, ds.action_dim) != (raw.discrete, raw.action_dim):
                chk.fail("data", "postprocess changes (discrete, action_dim) from "
                                  f"{(raw.discrete, raw.action_dim)} to {(ds.discrete, ds.action_dim)}")
        check_reward_units(chk, spec, ds)
        check_successes(chk, spec, ds)
    if not _data_broken(chk):  # the core's own path: source, postprocess, reward units, validation
        load_dataset(spec, s, allow_collect=False, spaces=spaces)


def _data_broken(chk: _Check) -> bool:
    return "data" in chk.broken or "declared" in chk.broken


def _data_shapes(chk: _Check, ds: Dataset, what: str) -> dict | None:
    """Per-step (shape, dtype) of observations, actions and rewards, the same in every episode."""
    found: dict[str, tuple] = {}
    for e, t in enumerate(ds.trajectories):
        if isinstance(t.observations, dict):
            chk.fail("data", f"{what}: observations are a dict (keys {sorted(t.observations)}): "
                              "obs_transform(spec) must give the array the agent sees")
            return None
        T = len(t.actions)
        if len(t.observations) != T + 1 or np.shape(t.rewards) != (T,):
            chk.fail("data", f"{what}: episode {e}: {len(t.observations)} observations, {np.shape(t.rewards)} "
                              f"rewards for {T} actions (expected T+1 and (T,))")
            return None
        here = {"obs": (tuple(t.observations.shape[1:]), t.observations.dtype),
                "act": (tuple(np.shape(t.actions)[1:]), np.asarray(t.actions).dtype),
                "rew": ((), np.asarray(t.rewards).dtype)}
        for key, value in here.items():
            if found.setdefault(key, value) != value:
                chk.fail("data", f"{what}: episode {e}'s {LABELS[key]} are {_fmt(value)} per step, episode 0's "
                                  f"{_fmt(found[key])}")
                return None
    return found


def _actions_fit(chk: _Check, ds: Dataset, act_space: gym.Space, what: str) -> None:
    import gymnasium as gym

    kinds = np.asarray(ds.trajectories[0].actions)
    if isinstance(act_space, gym.spaces.Discrete):
        if not ds.discrete or not np.issubdtype(kinds.dtype, np.integer) or kinds.ndim != 1:
            chk.fail("data", f"{what}: actions of shape {kinds.shape[1:]} and dtype {kinds.dtype} (discrete "
                              f"{ds.discrete}), but the env's action space is {_space(act_space)}: expected (T,) "
                              "integers")
    elif isinstance(act_space, gym.spaces.Box):
        if ds.discrete or kinds.shape[1:] != act_space.shape or ds.action_dim != int(np.prod(act_space.shape)):
            chk.fail("data", f"{what}: actions of shape {kinds.shape[1:]} per step (discrete {ds.discrete}, "
                              f"action_dim {ds.action_dim}), but the env's action space is {_space(act_space)}")


def check_metadata(chk: _Check, spec: TaskSpec, raw: Dataset, what: str, made: bool) -> None:
    decl = raw.info.metadata.get("declared")
    if not decl or not decl.get("env_spec"):
        if made:
            chk.fail("declared", f"{what} declares no env_spec: write it with write_minari and an env made by "
                                  "gym.make of a registered id")
        return
    fields = chk.suite.declared_fields(spec, decl)
    if not isinstance(fields, list) or not all(isinstance(f, tuple) and len(f) == 3 and isinstance(f[0], str)
                                               for f in fields):
        chk.fail("declared", f"declared_fields(spec, declared): expected a list of (field, dataset's, task's) "
                              f"tuples, got {_short(fields)}")
        return
    for name, got, want in fields:
        try:
            json.dumps([got, want])
        except (TypeError, ValueError):
            chk.fail("declared", f"declared_fields: {name}: ({_short(got)}, {_short(want)}) are not plain values "
                                  "(lists, numbers, strings: they go to provenance.json)")
            continue
        if got != want:
            chk.suite.declared_hint(spec, decl, name)  # run as the core runs it on a mismatch (its words are
            # for a user holding other data; a collector's own data must simply match)
            whose = "the suite's own collected dataset" if made else what
            chk.fail("declared", f"{whose} declares {name} = {_short(got)}, but task {spec.suite}/{spec.task} "
                                  f"evaluates {_short(want)}; a dataset the suite collects must pass its own task "
                                  "check")


def check_reward_units(chk: _Check, spec: TaskSpec, ds: Dataset) -> None:
    env_like = np.array([1.0, -2.5, 0.0], np.float64)  # one reward per env at evaluation
    for label, r in (("a trajectory's rewards", ds.trajectories[0].rewards), ("the envs' rewards", env_like)):
        r = np.asarray(r)
        kept = r.copy()
        out = np.asarray(chk.suite.reward_units(spec, r))
        if out.shape != kept.shape:
            chk.fail("data", f"reward_units(spec, reward): shape {out.shape} for {label} of shape {kept.shape}; "
                              "expected the same shape")
            return
        if not (np.issubdtype(out.dtype, np.number) and np.all(np.isfinite(out))):
            chk.fail("data", f"reward_units(spec, reward): {label} gave non-finite or non-real values "
                              f"({out.dtype})")
            return
        if not np.array_equal(r, kept):
            chk.fail("data", "reward_units(spec, reward) modifies reward in place; return a new array (the core "
                              "scores the data from the rewards it passed)")
            return


def check_successes(chk: _Check, spec: TaskSpec, ds: Dataset) -> None:
    if spec.eval.score != "success":
        return
    got = chk.suite.episode_successes(spec, ds)
    if got is None:
        return
    a = np.asarray(got)
    if a.shape != (len(ds.trajectories),) or a.dtype.kind not in "bui":
        chk.fail("data", f"episode_successes(spec, dataset): shape {a.shape} dtype {a.dtype} for "
                          f"{len(ds.trajectories)} episodes; expected one bool per episode")


# ------------------------------------------------------------------ train
def check_training(chk: _Check, spec: TaskSpec, variant: str, preset: str) -> None:
    import torch
    from rich.console import Console

    from .contract.registry import Registry
    from .run.api import load
    from .run.api import train as run_train

    reg = Registry()
    for table, name in ((reg.encoders, spec.model.encoder), (reg.normalizers, spec.data.obs_normalizer)):
        source = getattr(chk.registry, table.kind + "s")
        if name not in table:
            table.add(name, source.get(name))
    reg.suites.add(chk.suite.name, lambda: chk.suite)
    out = Path(tempfile.mkdtemp(prefix="qdffdt-check-runs-"))
    threads = torch.get_num_threads()
    log = io.StringIO()
    try:
        dirs: list[Path] = []
        (result,) = run_train(chk.suite.name, chk.task, variant, seeds=1, preset=preset, out=out,
                               overrides=chk.overrides, allow_collect=False, registry=reg,
                               console=Console(file=log, width=200), on_result=lambda s, d: dirs.append(d))
        summary = result if isinstance(result, Mapping) else result.model_dump(by_alias=True)
        score = summary.get("final_score")
        if not (isinstance(score, (int, float)) and math.isfinite(score)):
            chk.fail("train", f"final_score {score!r} after {spec.train.steps} steps and one evaluation: expected "
                               "a finite number")
        want = (spec.eval.episodes, spec.train.steps)
        if (summary.get("episodes"), summary.get("steps")) != want:
            chk.fail("train", f"the run evaluated {summary.get('episodes')} episodes after {summary.get('steps')}"
                               f" steps; the checker asked for {want[0]} after {want[1]}")
        agent = load(dirs[0], registry=reg)
        env = agent.make_env()
        try:
            obs, _ = env.reset(seed=0)
            agent.reset()
            action = agent.predict(obs)
            if not env.action_space.contains(np.asarray(action, dtype=env.action_space.dtype)
                                             if not isinstance(action, int) else action):
                chk.fail("train", f"the loaded agent's action {_short(action)} is not in "
                                   f"{_space(env.action_space)}")
            env.step(action)
        finally:
            env.close()
    finally:
        torch.set_num_threads(threads)
        shutil.rmtree(out, ignore_errors=True)


def _places(tasks: dict[str, list[str]]) -> str:
    """``tasks.a, tasks.b (presets paper, smoke)``, or each task with its own presets where they differ."""
    def presets(ps: list[str]) -> str:
        return f"preset{'s' if len(ps) > 1 else ''} {', '.join(ps)}"

    if len({tuple(ps) for ps in tasks.values()}) == 1:
        return f"{', '.join(f'tasks.{t}' for t in tasks)} ({presets(next(iter(tasks.values())))})"
    return ", ".join(f"tasks.{t} ({presets(ps)})" for t, ps in tasks.items())


def _fmt(value: tuple) -> str:
    shape, dtype = value
    return f"{shape} {dtype}"


def _short(v: Any) -> str:
    s = " ".join(repr(v).split())
    return s if len(s) <= 120 else s[:117] + "..."
