"""Task specs: frozen pydantic models loaded from ``specs/<suite>.toml`` (DESIGN §4).

A suite's spec file has four kinds of tables, merged in this order into one :class:`TaskSpec`:

    [defaults]            every key, written out (no field has a default in code)
    [tasks.<task>]        per-task overrides (λ from Table 5, reference scores, ...)
    [variants.<variant>]  per-variant overrides (e.g. DFFDT's Table 6 hyperparameters)
    [presets.<preset>]    ``paper`` (the paper's values) or ``smoke`` (minutes on 2 CPU cores)

then the CLI's options (``--context``, ``--bellman``, ``--set a.b=c`` ...). A validation error is
reported against the layer that supplied the bad value: ``specs/toy.toml: presets.smoke.train.
batch_size: Input should be greater than 0 (got -1)``.
"""

from __future__ import annotations

import copy
import hashlib
import json
from pathlib import Path
from typing import Any, Literal

import tomllib
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from .errors import SpecError, UnknownNameError


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)


class DataSpec(_Spec):
    dataset_id: str
    """Minari dataset id, looked up in the local store ($MINARI_DATASETS_PATH); ``{task}`` is replaced by
    the task's name (so a preset can give every task its own smaller dataset)."""
    hdf5_path: str
    """A D4RL-format HDF5 file to use instead ("" = none)."""
    collect: bool
    """Generate the dataset with the suite's own collector when no other source exists."""
    collect_steps: int = Field(gt=0)
    """Size of a locally collected dataset (environment steps)."""
    collect_seed: int
    """Seed of the local collector."""
    obs_normalizer: str
    """Registered observation normalizer (standard = dataset mean/std; image255; identity)."""
    rtg_scale: float = Field(gt=0)
    """Returns-to-go are divided by this before they enter the policy / V network."""
    reward_scale: float = Field(gt=0)
    """Rewards are multiplied by this for the critic (1 = raw rewards, as in QT)."""
    frame_stack: int = Field(ge=1)
    """> 1: stored observations are single frames; the sampler stacks the last ``frame_stack`` of them
    (repeating an episode's first frame before its start, as gymnasium's FrameStackObservation does)."""


class ModelSpec(_Spec):
    encoder: str
    """Registered observation encoder: vector or nature_cnn."""
    context_len: int = Field(ge=1)
    """K, the number of (R̂, s) steps the global branch sees."""
    embed_dim: int = Field(ge=1)
    n_layers: int = Field(ge=1)
    n_heads: int = Field(ge=1)
    dropout: float = Field(ge=0, lt=1)
    activation: Literal["gelu", "relu"]
    """Nonlinearity of the transformer and local branch (GeLU in Table 4, ReLU in Table 6)."""
    mlp_hidden: int = Field(ge=1)
    """Width of the local (Markovian) MLP branch."""
    mlp_layers: int = Field(ge=1)
    fusion: Literal["add", "cat"]
    """Eq. 5 (add) or Eq. 9 (cat)."""
    max_timestep: int = Field(ge=1)
    """Size of the timestep embedding table (episode horizon)."""
    critic_hidden: int = Field(ge=1)
    critic_layers: int = Field(ge=2)
    value_hidden: int = Field(ge=1)
    alpha_hidden: int = Field(ge=1)


class ValueSpec(_Spec):
    """Stages 1-2 of Algorithm 1: the expectile V network and the alpha network."""

    sigma: float = Field(gt=0, lt=1)
    """Expectile level σ of Eq. 2."""
    temperature: float = Field(gt=0)
    """T of Eq. 3."""
    alpha_min: float = Field(ge=0, le=1)
    v_steps: int = Field(ge=0)
    """Open in the paper: number of V updates."""
    alpha_steps: int = Field(ge=0)
    """Open in the paper: number of alpha updates (this is what sets α̂; see the histogram)."""
    batch_size: int = Field(gt=0)
    lr: float = Field(gt=0)


class TrainSpec(_Spec):
    steps: int = Field(ge=1)
    batch_size: int = Field(gt=0)
    lr: float = Field(gt=0)
    critic_lr: float = Field(gt=0)
    weight_decay: float = Field(ge=0)
    betas: tuple[float, float]
    grad_clip: float = Field(gt=0)
    lr_schedule: Literal["constant", "cosine"]
    warmup_steps: int = Field(ge=0)
    lr_decay_steps: int = Field(ge=0)
    """Step at which the cosine reaches its floor (Atari, Table 7: 2·500000·K tokens); 0 = train.steps."""
    lr_floor: float = Field(ge=0, le=1)
    """The cosine decays to ``lr_floor · lr`` and stays there (DT: 0.1)."""
    lambda_bc: float = Field(ge=0)
    """λ of Eq. 8 (weights the BC term; Table 5)."""
    gamma: float = Field(gt=0, le=1)
    bellman: Literal["nstep", "1step"]
    target_rho: float = Field(ge=0, lt=1)
    """Polyak factor: θ' ← ρθ' + (1 − ρ)θ every step."""
    precision: Literal["fp32", "bf16"]
    """bf16 autocast (AMX CPUs, GPUs); fp32 is the reference."""
    threads: int = Field(ge=0)
    """torch threads (0 = leave torch's default)."""
    log_every: int = Field(ge=1)
    eval_every: int = Field(ge=1)
    checkpoint_every: int = Field(ge=1)


class EvalSpec(_Spec):
    episodes: int = Field(ge=1)
    n_envs: int = Field(ge=1)
    """Parallel environments, batched into one policy forward with the candidates."""
    targets: list[float] = Field(min_length=1)
    """Target returns (raw reward units) for the RTG candidates."""
    n_candidates: int = Field(ge=1)
    """m of Algorithm 1; variants without Q use the first target only."""
    candidate_noise: float = Field(ge=0)
    """Std of Gaussian noise on the scaled RTG of candidates beyond len(targets)."""
    horizon: int = Field(ge=1)
    score: Literal["normalized", "success"]
    ref_min: float
    ref_max: float
    sample_discrete: bool
    """Discrete actions: sample from the softmax (True) or take its argmax."""


class VariantSpec(_Spec):
    """Structure of a variant; see :mod:`qdffdt_bench.algo.variants`."""

    name: str
    use_global: bool
    use_local: bool
    action_tokens: bool
    q_learning: bool
    alpha: Literal["learned", "fixed"]
    alpha_fixed: float = Field(ge=0, le=1)


class TaskSpec(_Spec):
    suite: str
    task: str
    seeds: int = Field(ge=1)
    data: DataSpec
    model: ModelSpec
    value: ValueSpec
    train: TrainSpec
    eval: EvalSpec
    variant: VariantSpec
    options: dict[str, Any]
    """Suite-specific options, validated by the suite's own pydantic model."""

    def hash(self) -> str:
        return spec_hash(self)


class SuiteFile(_Spec):
    suite: str
    default_tasks: list[str] = Field(min_length=1)
    """Tasks that ``run`` trains when no ``--task`` is given."""
    defaults: dict[str, Any]
    tasks: dict[str, dict[str, Any]] = Field(min_length=1)
    variants: dict[str, dict[str, Any]]
    presets: dict[str, dict[str, Any]]

    @model_validator(mode="after")
    def _known_default_tasks(self) -> SuiteFile:
        unknown = [t for t in self.default_tasks if t not in self.tasks]
        if unknown:
            raise ValueError(f"default_tasks names unknown task(s) {unknown} (tasks: {sorted(self.tasks)})")
        return self


def spec_hash(spec: BaseModel) -> str:
    blob = json.dumps(spec.model_dump(mode="json"), sort_keys=True).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def deep_merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _fmt_value(v: Any) -> str:
    return json.dumps(v) if isinstance(v, (str, int, float, bool, list, type(None))) else repr(v)


def load_suite_file(path: str | Path) -> SuiteFile:
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise SpecError([f"{path}: file not found"]) from None
    except tomllib.TOMLDecodeError as exc:
        raise SpecError([f"{path}: invalid TOML: {exc}"]) from None
    try:
        return SuiteFile.model_validate(raw)
    except ValidationError as exc:
        raise SpecError(_error_lines(path, exc, [("", raw)])) from None


def _has_path(d: Any, loc: tuple) -> bool:
    for part in loc:
        if not isinstance(d, dict) or part not in d:
            return False
        d = d[part]
    return True


def _error_lines(path: Path, exc: ValidationError, layers: list[tuple[str, dict]], prefix=()) -> list[str]:
    """One line per error: ``file: layer.field.path: message (got value)``."""
    lines = []
    for err in exc.errors(include_url=False):
        loc = prefix + tuple(str(p) for p in err["loc"])
        layer = next((name for name, d in reversed(layers) if _has_path(d, loc)), None)
        if layer is None:  # a missing key: it belongs in [defaults]
            layer = layers[0][0] if err["type"] == "missing" else ""
        where = ".".join(x for x in (layer, ".".join(loc)) if x)
        got = "" if err["type"] == "missing" else f" (got {_fmt_value(err.get('input'))})"
        lines.append(f"{path}: {where}: {err['msg']}{got}")
    return lines


def parse_set(items: list[str]) -> dict[str, Any]:
    """``["train.steps=300", "eval.targets=[20, 10]"]`` → nested dict (values parsed as TOML)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, val = item.partition("=")
        if not sep or not key.strip():
            raise SpecError([f"--set: expected KEY=VALUE (got {item!r})"])
        try:
            value = tomllib.loads(f"v = {val.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = val.strip()  # bare strings need no quotes
        node = out
        parts = key.strip().split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
    return out


def _apply_fused_alpha(path: Path, fusion: Any, variant: dict[str, Any]) -> dict[str, Any]:
    """A spec's ``fused_alpha = {alpha = "fixed", alpha_fixed = X}`` table (e.g. Atari's Table 7 α̂ = 0.9)
    sets how fused variants (both branches) get α̂; other variants ignore it, and ``--alpha-fixed``
    (already in ``variant``) wins over it."""
    if fusion is None:
        return variant
    allowed = {"alpha", "alpha_fixed"}
    if not isinstance(fusion, dict) or not set(fusion) <= allowed:
        raise SpecError([f"{path}: fused_alpha: only {sorted(allowed)} may be set (got {fusion!r})"])
    if not (variant["use_global"] and variant["use_local"]) or variant["alpha"] == "fixed":
        return variant
    return {**variant, **fusion}


def resolve_spec(
    path: str | Path,
    task: str,
    variant: dict[str, Any],
    preset: str = "paper",
    overrides: dict[str, Any] | None = None,
    variant_overrides: dict[str, Any] | None = None,
    options_model: type[BaseModel] | None = None,
) -> TaskSpec:
    """Merge defaults ← task ← variant ← preset ← CLI overrides and validate the result.

    Args:
        variant: the variant's structure (``VariantSpec`` fields), from ``algo.variants``.
        variant_overrides: spec overrides the variant itself forces (e.g. ssdt's K = 1).
    """
    path = Path(path)
    sf = load_suite_file(path)
    if task not in sf.tasks:
        raise UnknownNameError(f"task of suite '{sf.suite}'", task, sf.tasks)
    if preset not in sf.presets:
        raise UnknownNameError(f"preset of suite '{sf.suite}'", preset, sf.presets)
    layers = [
        ("defaults", sf.defaults),
        (f"tasks.{task}", sf.tasks[task]),
        (f"variants.{variant['name']}", sf.variants.get(variant["name"], {})),
        (f"variant '{variant['name']}'", variant_overrides or {}),
        (f"presets.{preset}", sf.presets[preset]),
        ("command line", overrides or {}),
    ]
    merged: dict[str, Any] = {}
    for _, layer in layers:
        merged = deep_merge(merged, layer)
    variant = _apply_fused_alpha(path, merged.pop("fused_alpha", None), variant)
    merged.update(suite=sf.suite, task=task, variant=variant)
    if isinstance(merged.get("data", {}).get("dataset_id"), str):
        merged["data"]["dataset_id"] = merged["data"]["dataset_id"].replace("{task}", task)
    try:
        spec = TaskSpec.model_validate(merged)
    except ValidationError as exc:
        raise SpecError(_error_lines(path, exc, layers)) from None
    if options_model is not None:
        try:
            options_model.model_validate(spec.options)
        except ValidationError as exc:
            raise SpecError(_error_lines(path, exc, layers, prefix=("options",))) from None
    return spec


def validate_file(path: str | Path, variants: dict[str, tuple[dict, dict]],
                  options_model: type[BaseModel] | None = None) -> list[str]:
    """Resolve every task × variant × preset of a spec file; return all error lines (empty = valid)."""
    try:
        sf = load_suite_file(path)
    except SpecError as exc:
        return exc.lines
    errors: list[str] = []
    for task in sf.tasks:
        for structure, forced in variants.values():
            for preset in sf.presets:
                try:
                    resolve_spec(path, task, structure, preset, None, forced, options_model)
                except SpecError as exc:
                    errors.extend(line for line in exc.lines if line not in errors)
    unknown = sorted(set(sf.variants) - set(variants))
    errors += [f"{path}: variants.{v}: unknown variant (known: {', '.join(sorted(variants))})" for v in unknown]
    return errors
