"""The spec schema: frozen pydantic models with ``extra="forbid"`` and no defaults (docs/design.md §4), except for the
fields added after run directories existed: each defaults to the value every spec before it meant, only so that
those run directories keep their spec hash (their spec.json still loads; :data:`HASH_STABLE_DEFAULTS` leaves a
field at that default out of the hash). tests/unit/test_docs_contract.py keeps the docs' list of them in step.

A resolved :class:`TaskSpec` has every key, from the suite's spec file merged over the core's defaults
(``specs/defaults.toml``); how the layers are merged lives in :mod:`.loader`, how errors are rendered in
:mod:`.render`.
"""

from __future__ import annotations

import hashlib
import json
from typing import Annotated, Any, Literal, get_args

from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, model_validator

# Minari's own id grammar (minari.dataset.minari_dataset.DATASET_ID_RE), restricted to ASCII and with the version
# required: "/"-separated segments of letters, digits, "_" and "-". No "." at all, so no "." or ".." segment.
# data.minari_io checks every id it turns into a path against the same pattern.
DATASET_ID_PATTERN = r"^([A-Za-z0-9_\-]+/)*[A-Za-z0-9_\-]+-v\d+$"


class _Spec(BaseModel):
    # no float field takes inf or NaN: `eval.targets=[inf]` or `data.rtg_scale=inf` would pass
    # every bound and fail at the first evaluation, and again on every re-run
    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True, allow_inf_nan=False)


class DataSpec(_Spec):
    dataset_id: str = Field(pattern=DATASET_ID_PATTERN)
    """Minari dataset id ``namespace/name-vN``, looked up in the local store ($MINARI_DATASETS_PATH);
    ``{task}`` is replaced by the task's name (so a preset can give every task its own smaller dataset)."""
    hdf5_path: str
    """A D4RL-format HDF5 file to use instead ("" = none)."""
    collect: bool
    """Generate the dataset with the suite's own collector when no other source exists."""
    check_task: bool
    """Refuse a dataset whose own metadata (Minari's env spec: maze map and goal, kitchen targets, env name)
    describes another task than this one (``Suite.declared_fields``); false trains on it anyway, recorded in
    provenance.json (``dataset.task_check``)."""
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
    # Upper bounds (here and below): far above the paper's settings (K ≤ 50, embed ≤ 512, 3 layers, batch ≤ 256),
    # low enough that a typo (1e6) is a one-line error rather than a machine out of memory; qdffdt_bench/memory.py
    # estimates what a spec within them needs before anything is allocated.
    context_len: int = Field(ge=1, le=1024)
    """K, the number of (R̂, s) steps the global branch sees."""
    embed_dim: int = Field(ge=1, le=8192)
    n_layers: int = Field(ge=1, le=64)
    n_heads: int = Field(ge=1, le=64)
    dropout: float = Field(ge=0, lt=1)
    activation: Literal["gelu", "relu"]
    """Nonlinearity of the transformer and local branch (GeLU in Table 4, ReLU in Table 6)."""
    mlp_hidden: int = Field(ge=1, le=16384)
    """Width of the local (Markovian) MLP branch."""
    mlp_layers: int = Field(ge=1, le=64)
    fusion: Literal["add", "cat"]
    """Eq. 5 (add) or Eq. 9 (cat)."""
    max_timestep: int = Field(ge=1, le=10_000_000)
    """Size of the timestep embedding table (episode horizon)."""
    critic_hidden: int = Field(ge=1, le=16384)
    critic_layers: int = Field(ge=2, le=64)
    value_hidden: int = Field(ge=1, le=16384)
    alpha_hidden: int = Field(ge=1, le=16384)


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
    batch_size: int = Field(gt=0, le=1_048_576)
    lr: float = Field(gt=0)


class TrainSpec(_Spec):
    steps: int = Field(ge=1)
    batch_size: int = Field(gt=0, le=65_536)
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
    q_warmup_steps: int = Field(0, ge=0)
    """Deviation, off by default (the critic-maturity hypothesis): for the first N policy-stage steps the
    critics train and the policy's loss is λ·BC alone; the paper applies the Q term from step 0."""
    q_ramp_steps: int = Field(0, ge=0)
    """Deviation, off by default: after ``q_warmup_steps`` the Q term's weight rises linearly from 0 to 1 over N
    steps (``losses.q_weight``); 0 = at full weight at once, as the paper."""
    gamma: float = Field(gt=0, le=1)
    bellman: Literal["nstep", "1step"]
    q_source: Literal["learned", "exact"] = "learned"
    """Where the Q of Eq. 8 comes from for Q-augmented variants: the twin critics (Eq. 7), or ``exact``:
    the suite's own Q* (``Suite.exact_q``, the toy's dynamic programming, as the paper's QT rows of
    Table 1 did: "we omit the value learning process and instead directly assign action values")."""
    window_start: Literal["anywhere", "full"] = "anywhere"
    """Where training windows start: at any step (right-padded past the end, CORL; windows near the end
    hold little history) or only where all K steps lie inside the trajectory (``full``; trajectories
    shorter than K start at 0)."""
    target_rho: float = Field(ge=0, lt=1)
    """Polyak factor: θ' ← ρθ' + (1 − ρ)θ every step."""
    precision: Literal["fp32", "bf16", "auto"]
    """bf16 autocast (AMX / AVX-512 CPUs, GPUs); fp32 is the reference; ``auto``: fp32 on every machine until
    bf16 is shown harmless for learning (explicit bf16 where it is not native is refused: precision.py)."""
    threads: int = Field(ge=0)
    """torch threads (0 = leave torch's default)."""
    log_every: int = Field(ge=1)
    eval_every: int = Field(ge=1)
    checkpoint_every: int = Field(ge=1)
    keep_checkpoints: bool = False
    """Also keep the checkpoint of every evaluation (``checkpoints/step_<N>.pt``), so ``qdffdt-bench rescore``
    can score those weights under other evaluation rules without retraining."""


Rule = Literal["argmax", "softmax", "first", "per_target", "data_targets", "qt"]  # eval.rules' names (EvalSpec.rules)
RULES: tuple[str, ...] = get_args(Rule)


class EvalSpec(_Spec):
    episodes: int = Field(ge=1, le=1_000_000)
    n_envs: int = Field(ge=1, le=4096)  # bounded, as every size a spec.json may carry
    """Parallel environments, batched into one policy forward with the candidates."""
    vector: Literal["sync", "async"] = "sync"
    """How the n_envs environments step: in this process one after another (``sync``), or each in a worker
    process (``async``, gymnasium's AsyncVectorEnv; pays off where the env step is slow, e.g. Kitchen).
    Video recording and a single env always step in this process. Episodes are the same either way."""
    precision: Literal["fp32", "bf16", "auto"] = "fp32"
    """Inference arithmetic: fp32 (the reference), or bf16 autocast for the policy forward and the candidates'
    min-Q scoring (AMX / AVX-512 CPUs, GPUs): several times faster per env step, actions within ~1e-2 of fp32's,
    so a near-tie between candidates may resolve differently; ``auto`` as for ``train.precision``."""
    protocol: Literal["task", "dataset"] = "task"
    """Which env scores the run: the task's (``task``: D4RL's protocol as our specs give it), or the one the
    dataset declares for its own evaluation (``dataset``: its Minari ``eval_env_spec``'s maze cells, targets and
    horizon, and its reference scores; ``qdffdt_bench.data.task_check.dataset_protocol``). A default only so that
    older run directories keep their hash (``HASH_STABLE_DEFAULTS``)."""
    compile: bool = False
    """Run the policy's inference forward through ``torch.compile`` (inductor: bias, GELU, LayerNorm and casts
    fused into fewer passes over memory). Compiles once per run (~15 s on 2 cores, needs a C++ compiler); with
    bf16 ~1.26× faster per env step on this CPU, fp32 ~1.04× (matmul-bound); outputs within rounding of
    eager (fp32: 3e-7)."""
    targets: list[float] = Field(min_length=1)
    """Target returns for the RTG candidates, in the agent's reward units (``Suite.reward_units``)."""
    n_candidates: int = Field(ge=1, le=4096)
    """m of Algorithm 1; variants without Q use the first target only."""
    selection: Literal["argmax", "softmax", "first"] = "argmax"
    """How a Q variant picks among its candidates at each step: ``argmax`` of min-Q' (Algorithm 1,
    the paper's), ``softmax``: a draw from softmax(min-Q' / ``softmax_temperature``) (QT's kind of rule), or
    ``first``: the first candidate, no selection. Variants without Q always take the first."""
    softmax_temperature: float = Field(1.0, gt=0)
    """The temperature of ``selection = "softmax"``, in the critic's units (an unscaled Q)."""
    candidates: Literal["paper", "qt"] = "paper"
    """Which candidate set a Q variant selects among (``n_candidates`` rows): ``paper``: the targets tiled, the
    rows beyond them with N(0, ``candidate_noise``²) on their initial RTG, each row its own RTG history for the
    episode (Algorithm 1); ``qt``: QT's official inference, rebuilt at every step from the targets' histories —
    each target ⌊m / T⌋ times, the rest fresh N(0, 1) histories, N(0, 0.1²) on the current RTG of every row past
    the first T, and the last row's current RTG the critic's estimate min-Q'(s_{t-1}, a_{t-1}) − r_{t-1}
    (:func:`qdffdt_bench.run.evaluate.qt_candidate_rows`). Rule ``qt`` scores this set at m = ``qt_candidates``
    with softmax selection, as QT evaluates."""
    qt_candidates: int = Field(50, ge=1, le=4096)
    """m of rule ``qt`` (QT's code: 50), raised to the number of targets where there are more."""
    rules: list[Rule] = []
    """More rules to score the same weights under in the same evaluation (same env seeds), each recorded beside
    the headline score (eval.jsonl's and the summary's ``rules``): a selection rule, or ``per_target``: every
    target of ``targets`` alone (one candidate), which variants without Q are always scored by, or
    ``data_targets``: the targets replaced by quantiles of the dataset's own returns (``target_quantiles``; a Q
    variant selects among them with ``selection``, one without Q takes each alone, its score the first's), or
    ``qt``: QT's whole inference (``candidates = "qt"``, ``qt_candidates`` rows, softmax at
    ``softmax_temperature``). Rules that need Q are left out for variants without it. The headline stays
    ``selection``'s, so a run's score does not change when rules are added."""
    target_quantiles: list[Annotated[float, Field(ge=0, le=1)]] = Field([1.0, 0.9, 0.75, 0.5], min_length=1,
                                                                        max_length=64)
    """The quantiles of the dataset's episode returns (its start states' RTG, in the agent's reward units) that
    rule ``data_targets`` conditions on, highest first (the paper's targets can lie far outside the
    data, e.g. Maze2D's 300…20 against umaze stand-in returns of at most ~50)."""
    candidate_noise: float = Field(ge=0)
    """Std of Gaussian noise on the scaled RTG of candidates beyond len(targets)."""
    horizon: int = Field(ge=1)
    score: Literal["normalized", "success"]
    ref_min: float
    ref_max: float
    sample_discrete: bool
    """Discrete actions: sample from the softmax (True) or take its argmax."""

    @model_validator(mode="after")
    def _qt_candidates_hold_every_target(self) -> EvalSpec:
        if self.candidates == "qt" and self.n_candidates < len(self.targets):
            raise ValueError(f"candidates = 'qt' tiles every target: n_candidates ({self.n_candidates}) must be at "
                             f"least the number of targets ({len(self.targets)})")
        return self

    @model_validator(mode="after")
    def _normalisation_is_defined(self) -> EvalSpec:
        if self.score == "normalized" and self.ref_max == self.ref_min:
            raise ValueError(f"score = 'normalized' needs ref_max != ref_min (both {self.ref_min}): "
                             "100 × (R − ref_min) / (ref_max − ref_min) would divide by zero")
        return self


class VariantSpec(_Spec):
    """Structure of a variant; see :mod:`qdffdt_bench.specs.variants`."""

    name: str
    use_global: bool
    use_local: bool
    action_tokens: bool
    q_learning: bool
    alpha: Literal["learned", "fixed"]
    """learned: α̂(s) = α_min + (1 − α_min)·α_ω(s) (Eq. 3); fixed: α̂ ≡ ``alpha_fixed``."""
    alpha_fixed: float | None = Field(ge=0, le=1)
    """The constant α̂ of a fixed-α̂ variant; None when α̂ is learned."""

    @model_validator(mode="after")
    def _alpha_value_matches_kind(self) -> VariantSpec:
        if (self.alpha == "fixed") != (self.alpha_fixed is not None):
            raise ValueError(f"alpha = {self.alpha!r} needs alpha_fixed "
                             f"{'set' if self.alpha == 'fixed' else 'null'} (got {self.alpha_fixed!r})")
        return self


class TaskSpec(_Spec):
    suite: str
    task: str
    seeds: int = Field(ge=1, le=10_000)
    data: DataSpec
    model: ModelSpec
    value: ValueSpec
    train: TrainSpec
    eval: EvalSpec
    variant: VariantSpec
    options: dict[str, Any]
    """Suite-specific options, validated by the suite's own pydantic model."""
    _options_model: BaseModel | None = PrivateAttr(default=None)

    def hash(self) -> str:
        return spec_hash(self)

    @property
    def suite_options(self) -> Any:
        """``options`` as the suite's validated model (set once, when the spec is resolved), or the raw
        dict for a suite without an options model."""
        return self.options if self._options_model is None else self._options_model

    def with_options_model(self, model: type[BaseModel] | None) -> TaskSpec:
        """Validate ``options`` with the suite's model and keep the result on this spec (raises
        pydantic's ValidationError)."""
        if model is not None:
            self._options_model = model.model_validate(self.options)
        return self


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


# Fields added after run directories existed, left out of the hash while at these defaults: a run whose
# spec predates them keeps its hash, so it still resumes (or is skipped when finished).
HASH_STABLE_DEFAULTS = {("train", "q_source"): "learned", ("train", "window_start"): "anywhere",
                        ("eval", "vector"): "sync", ("eval", "precision"): "fp32", ("eval", "compile"): False,
                        ("data", "check_task"): True, ("eval", "protocol"): "task", ("eval", "selection"): "argmax",
                        ("eval", "softmax_temperature"): 1.0, ("eval", "rules"): [], ("train", "q_warmup_steps"): 0,
                        ("train", "q_ramp_steps"): 0, ("train", "keep_checkpoints"): False,
                        ("eval", "target_quantiles"): [1.0, 0.9, 0.75, 0.5],
                        ("eval", "candidates"): "paper", ("eval", "qt_candidates"): 50}


def spec_hash(spec: BaseModel) -> str:
    d = spec.model_dump(mode="json")
    for (section, key), default in HASH_STABLE_DEFAULTS.items():
        if isinstance(d.get(section), dict) and d[section].get(key) == default:
            del d[section][key]
    blob = json.dumps(d, sort_keys=True).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


