"""Scores of the evaluation protocol (Table 2 caption, DESIGN §2.9).

- ``normalized``: 100 · (return − ref_min) / (ref_max − ref_min) — D4RL; with random/gamer
  references this is Atari's gamer-normalised score;
- ``success``: 100 · 1[episode succeeded] (the toy's Table 1).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

    from .specs.schema import EvalSpec


def normalized_score(returns: ArrayLike, ref_min: float, ref_max: float) -> np.ndarray:
    return 100.0 * (np.asarray(returns, dtype=np.float64) - ref_min) / (ref_max - ref_min)


def episode_scores(returns: ArrayLike, successes: ArrayLike, eval_spec: EvalSpec) -> np.ndarray:
    if eval_spec.score == "success":
        return 100.0 * np.asarray(successes, dtype=np.float64)
    return normalized_score(returns, eval_spec.ref_min, eval_spec.ref_max)


def mean_std(values: ArrayLike) -> tuple[float, float]:
    """Mean and *sample* std over seeds (ddof = 1, DESIGN §2.9; 0 for one seed). Tables before 2026-12-17 showed
    the population std (ddof = 0), √((n − 1)/n) of this: 0.82× at 3 seeds."""
    v = np.asarray(values, dtype=np.float64)
    return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0
