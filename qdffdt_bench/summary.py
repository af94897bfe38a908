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
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from .errors import BenchError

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


class RunSummary(BaseModel):
    model_config = ConfigDict(extra="allow")
    version: int = VERSION
    suite: str
    task: str
    variant: str
    seed: int
    label: str | None = None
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


def _one_line(path: Path, exc: ValidationError) -> BenchError:
    e = exc.errors()[0]
    where = ".".join(str(x) for x in e["loc"]) or "(top level)"
    return BenchError(f"{path}: field {where}: {e['msg']} (got {e.get('input')!r}); delete the run directory to "
                      "start over")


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
