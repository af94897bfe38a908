"""Drawing shared by training (α̂'s histogram in every run directory) and ``report`` (curves, tables' figures):
matplotlib on the Agg backend, figures to PNG bytes. It imports nothing of the package, so the trainer can
draw without depending on ``report`` (which reads finished runs through ``api``)."""

from __future__ import annotations

import io
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def png(fig: Figure, dpi: int) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    pyplot().close(fig)
    return buf.getvalue()


def alpha_histogram(values: np.ndarray, title: str) -> tuple[dict, bytes]:
    """α̂ over the dataset's states: (numbers for alpha_hist.json, the PNG's bytes)."""
    counts, edges = np.histogram(values, bins=20, range=(0.0, 1.0))
    q = np.quantile(values, [0.05, 0.25, 0.5, 0.75, 0.95])
    stats = {"bin_edges": edges.tolist(), "counts": counts.tolist(), "mean": float(values.mean()),
             "std": float(values.std()), "min": float(values.min()), "max": float(values.max()),
             "quantiles": dict(zip(["q05", "q25", "q50", "q75", "q95"], q.tolist(), strict=True)),
             "frac_below_0.9": float((values < 0.9).mean())}
    fig, ax = pyplot().subplots(figsize=(5, 3))
    ax.bar(edges[:-1], counts, width=np.diff(edges), align="edge", edgecolor="black")
    ax.set(xlabel="α̂(s) (weight of the sequence branch)", ylabel="dataset states", title=title)
    fig.tight_layout()
    return stats, png(fig, 100)


MARKED_UP_TO = 50  # a curve of at most this many points marks each one (a loss logged every step is a line)


def draw_curve(ax: Axes, steps: Sequence[float] | np.ndarray, values: Sequence[float] | np.ndarray,
               std: Sequence[float] | np.ndarray | None = None, label: str | None = None):
    """One curve of a report figure: a line through (steps, values), each point marked where there are few
    (``MARKED_UP_TO``), so a curve of one evaluation is a dot rather than an empty plot; with ``std``, the
    ± band around it, an error bar where there is one point (a band needs two). Returns the line (Line2D)."""
    values = np.asarray(values, dtype=float)
    (line,) = ax.plot(steps, values, marker="o" if len(steps) <= MARKED_UP_TO else None, markersize=3.5,
                      label=label)
    if std is not None:
        std = np.asarray(std, dtype=float)
        if len(steps) == 1:
            ax.errorbar(steps, values, yerr=std, fmt="none", ecolor=line.get_color(), alpha=0.5, capsize=3)
        else:
            ax.fill_between(steps, values - std, values + std, color=line.get_color(), alpha=0.15)
    return line
