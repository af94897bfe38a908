"""summary.json, the record of one finished run, as a typed, versioned model read and written in one place.

``api`` writes it (``RunDir.write_summary``, through :func:`check`), and everything that reads runs —
``report``, ``sweep``, ``run`` skipping a finished run, the toy's probe — reads it through
``runs.read_summary`` (:func:`parse`), so a field's name and type are defined once.

Versions: 1 (no ``version`` key) held α̂'s mean twice (``alpha_hat_mean`` and ``alpha_hat.mean``); 2 keeps
``alpha_hat`` only. A version-1 file is read as version 2. Reading keeps keys it does not know (a file written
by a later version) but checks the types of those it does; writing accepts exactly the fields below.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal, NamedTuple

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, model_validator

from ..util.errors import BenchError
from ..util.files import NAME_MAX_BYTES, plain_name  # noqa: F401 - the summary's Name rule

VERSION = 2


class AlphaHat(BaseModel):
    """α̂(s) = α_min + (1 − α_min)·α_ω(s) over the dataset's states (Eq. 3); 1.0 everywhere for DT variants."""

    model_config = ConfigDict(extra="allow", populate_by_name=True)
    mean: float
    std: float
    min: float
    max: float
    quantiles: dict[str, float]
    frac_below_0_9: float = Field(alias="frac_below_0.9")


Name = Annotated[str, AfterValidator(plain_name)]


class RunSummary(BaseModel):
    model_config = ConfigDict(extra="allow")
    version: int = VERSION
    suite: Name
    task: Name
    variant: Name
    seed: int
    label: Name | None = None
    """The run directory's parent: variant and overrides (``runs.run_label``)."""
    spec_hash: str | None = None
    metric: str | None = None
    """``normalized`` (D4RL's 100 × (R − min) / (max − min)) or ``success`` (100 × success rate)."""
    final_score: float | None = None
    final_return: float | None = None
    final_per_target: list[dict[str, Any]] | None = None
    """Variants without Q: one ``{"target", "score_mean", "return_mean", ...}`` per ``eval.targets`` entry (the
    headline score is the first's)."""
    final_success_rate: float | None = None
    """The env's own success flag at the end of each final episode, as a fraction."""
    final_rules: dict[str, dict[str, Any]] | None = None
    """``eval.rules``: the final evaluation's ``score_mean`` / ``return_mean`` (and ``per_target``) under each
    further rule, the same weights and env seeds as the headline."""
    paper: dict[str, str | bool] | None = None
    """The suite's names for the paper's tables (``dataset``, ``domain``, ``in_table2``): report reads them here."""
    data_return_quantiles: dict[str, float] | None = None
    """The dataset's episode returns at eval.target_quantiles (``q1``: the best episode), in the agent's reward
    units: rule data_targets' targets, and where eval.targets lie against the data."""
    best_score_during_training: float | None = None
    best_step: int | None = None
    steps: int | None = None
    episodes: int | None = None
    data_score_mean: float | None = None
    data_score_max: float | None = None
    dataset_id: str | None = None
    stand_in: bool | None = None
    alpha_hat: AlphaHat | None = None
    behavior: dict[str, float | None] | None = {}
    """Scores of our own behaviour controllers on the eval env (the stand-in's behaviour policy), never a real
    dataset's."""
    precision: dict[str, str] | None = None
    train_wall_s: float | None = None
    total_wall_s: float | None = None


# ------------------------------------------------------------------------------ the summary's fields as columns
# Every table that shows runs — report.md / report.csv, the paper layouts, the CLI's run table and `run`'s lines —
# names a summary field by its column declared here, beside the field, so a field and its columns change together.
class Column(NamedTuple):
    field: str
    """The RunSummary field the column reads."""
    header: str
    """Its name in a Markdown table, a layout's CSV and the CLI's lines."""
    key: str
    """report.csv's name for it (``key``, and for a score over seeds ``key_mean`` / ``key_std`` too)."""


FINAL = Column("final_score", "final score", "final")
BEST = Column("best_score_during_training", "best during training", "best")
SEEDS = Column("seed", "seeds", "seeds")  # a cell's count of runs
DATA_SCORE = Column("data_score_mean", "data score", "data_score")
BEHAVIOR = Column("behavior", "our behaviour controller", "behavior_score")
STEPS = Column("steps", "steps", "steps")
EPISODES = Column("episodes", "evaluation episodes", "episodes")
STAND_IN = Column("stand_in", "data", "stand_in")
METRIC = Column("metric", "metric", "metric")
COLUMNS = (FINAL, BEST, SEEDS, DATA_SCORE, BEHAVIOR, STEPS, EPISODES, STAND_IN, METRIC)

METRICS = {"normalized": "normalized score", "success": "success rate"}
"""``metric``'s values as a table names them (a success rate is in %)."""
DATA_KINDS = {True: "local stand-in", False: "Minari/D4RL", None: "source not recorded"}
"""``stand_in``'s values as a table names them: our generated stand-in, or a user's Minari / D4RL file."""


def behavior_of(summary: dict[str, Any]) -> float | None:
    """The behaviour score a table shows: ``behavior``'s "behavior" (the stand-in's behaviour policy itself) where
    the suite has one, else its first (Kitchen's demonstrator_to_targets, Atari's tiers)."""
    scores = summary.get(BEHAVIOR.field) or {}
    return scores["behavior"] if "behavior" in scores else next(iter(scores.values()), None)


def _one_line(path: Any, exc: ValidationError, then: str = "delete the run directory to start over") -> BenchError:
    """A model's first validation error as one line naming the file (or file and line), field and value."""
    e = exc.errors()[0]
    where = ".".join(str(x) for x in e["loc"]) or "(top level)"
    return BenchError(f"{path}: field {where}: {e['msg']} (got {str(e.get('input'))[:60]!r}); {then}")


def parse(d: dict[str, Any], path: Path) -> dict[str, Any]:
    """A summary read from ``path`` as a dict of the current version (a version-1 one migrated), or one line
    naming the file and the field that is wrong."""
    if d.get("version", 1) == 1:
        d = {k: v for k, v in d.items() if k != "alpha_hat_mean"}
        d["version"] = VERSION
    try:
        return RunSummary.model_validate(d).model_dump(by_alias=True)
    except ValidationError as exc:
        raise _one_line(path, exc) from None


def check(summary: dict[str, Any], path: Path) -> dict[str, Any]:
    """``summary`` as it is to be written to ``path``: exactly the model's fields, each of its type."""
    try:
        m = RunSummary.model_validate(summary)
    except ValidationError as exc:
        raise _one_line(path, exc) from None
    if m.model_extra:
        raise BenchError(f"{path}: summary fields {sorted(m.model_extra)} are not in RunSummary (version "
                         f"{VERSION}); add them to qdffdt_bench/summary.py")
    return m.model_dump(by_alias=True)


# ------------------------------------------------------------------------------ evaluations → the summary
# An evaluation's numbers take their summary names here and nowhere else: the trainer keeps each evaluation as
# :func:`evaluation_record` makes it (in its checkpoint's state, so a resumed run's summary counts every one),
# and the run's summary takes its score fields from those records through :func:`evaluation_fields`.
def evaluation_record(step: int, result: dict[str, Any]) -> dict[str, Any]:
    """What the run keeps of one evaluation (``run.evaluate.evaluate``'s result at policy step ``step``)."""
    successes = result.get("successes") or []
    return {"step": step, "score": result["score_mean"], "return": result["return_mean"],
            "success_rate": sum(successes) / max(len(successes), 1),
            **({"per_target": result["per_target"]} if "per_target" in result else {}),
            **({"rules": result["rules"]} if "rules" in result else {})}


def evaluation_fields(records: list[dict[str, Any]]) -> dict[str, Any]:
    """The summary's score fields from the run's evaluation records: the final evaluation's score, return,
    per-target scores, further rules and success rate, and the best score during training and its step."""
    final, best = records[-1], max(records, key=lambda e: e["score"])
    return {"final_score": final["score"], "final_return": final["return"],
            "best_score_during_training": best["score"], "best_step": best["step"],
            "final_per_target": final.get("per_target"), "final_rules": final.get("rules"),
            "final_success_rate": final.get("success_rate")}


# ------------------------------------------------------------------------------ the run's other records
# Every record a run writes is read back through a model: a malformed row or checkpoint field
# is one line naming the file, the line or field and the value, not a traceback wherever it is first used.
class _Row(BaseModel):
    model_config = ConfigDict(extra="allow")


class EvalRow(_Row):
    """A row of eval.jsonl: one evaluation (evaluate.py's result at ``step``)."""

    step: int = Field(ge=0)
    score_mean: float
    return_mean: float
    returns: list[float]
    scores: list[float]
    successes: list[bool | float] = []
    per_target: list[dict[str, Any]] | None = None
    rules: dict[str, dict[str, Any]] | None = None


class MetricsRow(_Row):
    """A row of metrics.jsonl: the policy stage's losses and statistics at ``step`` (every other field a number)."""

    step: int = Field(ge=0)

    @model_validator(mode="after")
    def _numbers(self) -> MetricsRow:
        for k, v in (self.model_extra or {}).items():
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise ValueError(f"field {k} is {type(v).__name__}, not a number")
        return self


class ValueRow(_Row):
    """A row of value.jsonl: stage 1's or 2's loss at ``step``."""

    stage: Literal["v", "alpha"]
    step: int = Field(ge=0)
    loss: float


class RescoreRow(_Row):
    """A row of rescore.jsonl: a kept checkpoint scored again (``qdffdt-bench rescore``) under further rules."""

    step: int = Field(ge=0)
    score_mean: float
    return_mean: float
    rules: dict[str, dict[str, Any]]


ROWS: dict[str, type[_Row]] = {"eval.jsonl": EvalRow, "metrics.jsonl": MetricsRow, "value.jsonl": ValueRow,
                               "rescore.jsonl": RescoreRow}


def check_row(row: Any, name: str, where: str) -> dict[str, Any]:
    """``row`` (a parsed JSONL line of the file called ``name``) as it is, if it is a JSON object that fits the
    file's row model; else a one-line error naming ``where`` (file and line) and the field."""
    if not isinstance(row, dict):
        raise BenchError(f"{where}: holds a JSON {type(row).__name__}, not an object; delete the file (or the run "
                         "directory) to start over")
    model = ROWS.get(name)
    return row if model is None else fits(model, row, where, "delete the file (or the run directory) to start over")


def fits(model: type[BaseModel], obj: Any, where: Any, then: str = "delete the run directory to start over") -> Any:
    """``obj`` as it is, if it fits ``model``; else its first error as one line (:func:`_one_line`)."""
    try:
        model.model_validate(obj)
    except ValidationError as exc:
        raise _one_line(where, exc, then) from None
    return obj


class StateEval(_Row):
    step: int = Field(ge=0)
    score: float
    return_: float = Field(alias="return")


class RunState(BaseModel):
    """The trainer's state in a checkpoint: where the run is and its evaluations so far."""

    model_config = ConfigDict(extra="allow")
    stage: Literal["v", "alpha", "policy"]
    step: int = Field(ge=0)
    evals: list[StateEval]
    wall_s: float = Field(ge=0)
    eval_due: int | None = Field(default=None, ge=1)
    """An evaluation at this step was started and did not finish (the suite's env raised): a resume runs it
    first, so the run's evaluations are those of an uninterrupted run."""


MAX_OBS_ELEMENTS = 1 << 24  # an observation of 16M numbers: far past any suite's (Atari's 4 x 84 x 84 = 28,224)


class LearnerInit(BaseModel):
    """What a checkpoint says the networks were built for; sizes bounded before anything is allocated."""

    model_config = ConfigDict(extra="allow")
    obs_shape: list[Annotated[int, Field(ge=1, le=MAX_OBS_ELEMENTS)]] = Field(min_length=1, max_length=4)
    action_dim: int = Field(ge=1, le=1 << 16)
    discrete: bool
    action_low: list[float] | None = None
    action_high: list[float] | None = None

    @model_validator(mode="after")
    def _bounded(self) -> LearnerInit:
        n = 1
        for d in self.obs_shape:
            n *= d
        if n > MAX_OBS_ELEMENTS:
            raise ValueError(f"obs_shape {self.obs_shape} has {n} elements, more than {MAX_OBS_ELEMENTS}")
        return self


class CheckpointParts(BaseModel):
    """The plain parts of a checkpoint.pt (the tensors' own shapes are checked as they are loaded)."""

    model_config = ConfigDict(extra="allow", arbitrary_types_allowed=True)
    learner: dict[str, Any]
    learner_init: LearnerInit | None = None
    normalizer: dict[str, Any]
    rng: dict[str, Any]
    state: RunState
    spec_hash: str | None


def check_checkpoint(ck: dict[str, Any], path: Path) -> dict[str, Any]:
    """``ck`` as it is, if its plain parts fit :class:`CheckpointParts`; else one line naming the field."""
    return fits(CheckpointParts, ck, path, "delete it to restart the run from its beginning")


class Provenance(BaseModel):
    """provenance.json: where a run came from (the first session's record) and every session since."""

    model_config = ConfigDict(extra="allow")
    spec_hash: str | None = None
    sessions: list[dict[str, Any]] = []


def check_provenance(d: dict[str, Any], path: Path) -> dict[str, Any]:
    return fits(Provenance, d, path)
