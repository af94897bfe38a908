"""Scores of the evaluation protocol (Table 2 caption, docs/design.md §2.9).

- ``normalized``: 100 · (return − ref_min) / (ref_max − ref_min) — D4RL; with random/gamer
  references this is Atari's gamer-normalised score;
- ``success``: 100 · 1[episode succeeded] (the toy's Table 1).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

    from ..specs.schema import EvalSpec


def normalized_score(returns: ArrayLike, ref_min: float, ref_max: float) -> np.ndarray:
    return 100.0 * (np.asarray(returns, dtype=np.float64) - ref_min) / (ref_max - ref_min)


def episode_scores(returns: ArrayLike, successes: ArrayLike, eval_spec: EvalSpec) -> np.ndarray:
    if eval_spec.score == "success":
        return 100.0 * np.asarray(successes, dtype=np.float64)
    return normalized_score(returns, eval_spec.ref_min, eval_spec.ref_max)


def mean_std(values: ArrayLike) -> tuple[float, float]:
    """Mean and *sample* std over seeds (ddof = 1, docs/design.md §2.9; 0 for one seed). Tables before 2026-12-17 showed
    the population std (ddof = 0), √((n − 1)/n) of this: 0.82× at 3 seeds."""
    v = np.asarray(values, dtype=np.float64)
    return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0


def seed_spread(values: Sequence[float | None]) -> tuple[float | None, float | None]:
    """Mean and sample std over the seeds that have a score (a missing score, None, is left out, never read as
    0 or NaN): (None, None) when none has, std None below two (a spread of one seed is undefined)."""
    xs = [float(v) for v in values if v is not None and np.isfinite(v)]
    if not xs:
        return None, None
    m, s = mean_std(xs)
    return m, s if len(xs) > 1 else None


def seeds_cell(values: Sequence[float | None], digits: int = 1) -> str:
    """``mean ± std`` over seeds for a table: "—" with no score, ``mean (1 seed)`` with one (no ± of one seed),
    and ``(k of n seeds)`` appended where some seeds have no score."""
    m, s = seed_spread(values)
    if m is None:
        return "—"
    k = sum(v is not None and bool(np.isfinite(v)) for v in values)
    text = f"{m:.{digits}f} ± {s:.{digits}f}" if s is not None else f"{m:.{digits}f} (1 seed)"
    return text + (f" ({k} of {len(values)} seeds)" if k < len(values) else "")
