"""Tables and plots generated from run outputs, never typed by hand (docs/design.md §6.8).

``report DIR`` finds every ``summary.json`` under DIR and renders, per (suite, task, label),
mean ± sample std over seeds of the final score and of the best-during-training score (labelled as
such), as Markdown and CSV, plus per (suite, task) one learning-curve plot (score against
training steps) and one loss plot (BC, critic, q_mean from metrics.jsonl; V and alpha losses from
value.jsonl). The per-run α̂ histogram (alpha_hist.json / .png) is drawn in training, by :mod:`qdffdt_bench.util.plots`.

The final score of a run is its last evaluation (summary.json), or with ``last=N`` the mean of its last N
evaluations (eval.jsonl). With rliable installed (the ``stats`` extra), the report adds the statistics of
Agarwal et al. (2021) that docs/design.md §2.9 asks for: per task and over all tasks, the mean and the IQM of the final
scores with stratified-bootstrap 95 % CIs, the probability of improvement of one label over another, and their
plots (stats.csv, improvement.csv, intervals.png, profiles.png, improvement.png).

The package, by job (each module imports only those before it, so the graph stays acyclic):

- :mod:`.tables`: the runs under a directory (:func:`collect_summaries`) and the plain tables of them;
- :mod:`.stats`: rliable's CIs and P(X > Y), their tables and plots;
- :mod:`.analysis`: Fig. 7's α̂-against-RTG view of a trained run (:func:`alpha_rtg_view`, :func:`spearman`);
- :mod:`.layouts`: the paper's layouts (``--layout table2/3/8/9``, ``fig4/5/7``); the paper's names and domain
  headings for our tasks come from each suite (:meth:`qdffdt_bench.contract.suite.Suite.paper_dataset_name`,
  ``Suite.paper_domain``, ``Suite.in_table2``), never from a list of suites here;
- this module: ``report DIR`` itself (:func:`write_report`) with its curve and loss plots, and every public name
  of the package, so ``from qdffdt_bench.report import X`` works whichever module holds X. The plots that
  ``report DIR`` draws live here, beside the ``_png`` they call, so that the one name ``report._png`` is the one
  they use (tests capture the figures by replacing it).
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

from ..run.scores import mean_std
from ..store import runs
from ..util import files
from ..util.errors import BenchError
from ..util.plots import MARKED_UP_TO, alpha_histogram, draw_curve
from ..util.plots import png as _png
from ..util.plots import pyplot as _pyplot
from .analysis import alpha_rtg_view, fig7_rows, spearman
from .layouts import (
    FIG4_VARIANTS,
    FIG5_VARIANTS,
    FIGURES,
    LAYOUTS,
    PAPER_DIR,
    bar_figure,
    paper_dataset_name,
    paper_rows,
    setting_rows,
    suite_of,
    table2_rows,
    variant_rows,
    write_layout,
)
from .names import FIG_NAMES, RECORD_KEYS, display_names, label_keys, label_parts, method_label
from .stats import (
    BOOTSTRAP_SEED,
    REPS,
    STATS_EXTRA,
    _bootstrap,  # noqa: F401 - benchmarks/alpha_study_plot.py imports it from here
    compare_pair,
    improvement_rows,
    interval_rows,
    plot_improvement,
    plot_intervals,
    plot_profiles,
    resolve_label,
    rliable_modules,
    score_matrix,
    scores_by_label,
    stats_markdown,
    write_stats,
)
from .tables import (
    aggregate,
    collect_summaries,
    markdown_table,
    mean_of_last,
    provenance,
    to_csv,
    to_markdown,
    unfinished_runs,
)

__all__ = [
    "BOOTSTRAP_SEED", "FIG4_VARIANTS", "FIG5_VARIANTS", "FIGURES", "FIG_NAMES", "LAYOUTS", "LOSS_PANELS",
    "MARKED_UP_TO", "PAPER_DIR", "RECORD_KEYS", "REPS", "STATS_EXTRA", "aggregate", "alpha_histogram",
    "alpha_rtg_view", "bar_figure", "collect_summaries", "compare_pair", "display_names", "draw_curve", "fig7_rows",
    "improvement_rows", "interval_rows", "label_keys", "label_parts", "markdown_table", "mean_of_last",
    "method_label", "paper_dataset_name", "paper_rows", "plot_curves", "plot_improvement", "plot_intervals",
    "plot_losses", "plot_profiles", "provenance", "resolve_label", "rliable_modules", "score_matrix",
    "scores_by_label", "setting_rows", "spearman", "stats_markdown", "suite_of", "table2_rows", "to_csv",
    "to_markdown", "variant_rows", "write_layout", "write_report", "write_stats",
]


def plot_curves(summaries: list[dict], out_dir: Path) -> list[Path]:
    """One PNG per (suite, task): mean eval score vs training step per variant (± sample std band)."""
    plt = _pyplot()
    by_task: dict[tuple, dict[str, list[list[dict]]]] = defaultdict(lambda: defaultdict(list))
    metrics = {(s["suite"], s["task"]): s.get("metric", "normalized") for s in summaries}
    for s in summaries:
        by_task[(s["suite"], s["task"])][s["label"]].append(runs.read_jsonl(Path(s["_dir"]) / "eval.jsonl"))
    paths = []
    for (suite, task), labels in sorted(by_task.items()):
        fig, ax = plt.subplots(figsize=(7, 4))
        for label, seed_curves in sorted(labels.items()):
            per_step: dict[int, list[float]] = defaultdict(list)
            for curve in seed_curves:
                for e in curve:
                    per_step[e["step"]].append(e["score_mean"])
            steps = sorted(per_step)
            if not steps:  # no evaluation recorded (an emptied eval.jsonl): nothing to draw for this label
                continue
            mean, std = np.array([mean_std(per_step[st]) for st in steps]).T  # sample std, as every ± here
            draw_curve(ax, steps, mean, std, label=f"{label} (n={len(seed_curves)})")
        ylabel = "success rate (%)" if metrics.get((suite, task)) == "success" else "normalised score"
        ax.set(xlabel="training step", ylabel=ylabel, title=f"{suite}/{task}: score vs training steps")
        ax.legend(fontsize=7)
        fig.tight_layout()
        path = files.under(out_dir, f"curves_{suite}_{task}.png", what="plot name (from summary.json's suite/task)")
        files.atomic_write_bytes(path, _png(fig, 110))
        paths.append(path)
    return paths


LOSS_PANELS = [("metrics.jsonl", "bc_loss", "BC loss (Eq. 6)"), ("metrics.jsonl", "critic_loss", "critic loss (Eq. 7)"),
               ("metrics.jsonl", "q_mean", "mean Q"), ("value.jsonl", "v", "V loss (Eq. 2)"),
               ("value.jsonl", "alpha", "alpha loss (Eq. 3)")]


def _mean_curve(curves: list[list[tuple[int, float]]]) -> tuple[list[int], np.ndarray]:
    per_step: dict[int, list[float]] = defaultdict(list)
    for curve in curves:
        for step, value in curve:
            per_step[step].append(value)
    steps = sorted(per_step)
    return steps, np.array([np.mean(per_step[st]) for st in steps])


def plot_losses(summaries: list[dict], out_dir: Path) -> list[Path]:
    """One PNG per (suite, task): a panel per loss, mean over seeds per variant. Panels no run logged
    (critic loss of variants without Q, V/alpha of fixed-α̂ variants) are left out."""
    plt = _pyplot()
    by_task: dict[tuple, dict[str, list[str]]] = defaultdict(lambda: defaultdict(list))
    for s in summaries:
        by_task[(s["suite"], s["task"])][s["label"]].append(s["_dir"])
    paths = []
    for (suite, task), labels in sorted(by_task.items()):
        series = {}  # (panel, label) -> (steps, mean)
        for label, dirs in labels.items():
            for fname, key, title in LOSS_PANELS:
                rows = [runs.read_jsonl(Path(d) / fname) for d in dirs]
                if fname == "value.jsonl":
                    curves = [[(r["step"], r["loss"]) for r in rr if r["stage"] == key] for rr in rows]
                else:
                    curves = [[(r["step"], r[key]) for r in rr if key in r] for rr in rows]
                if any(curves):
                    series[(title, label)] = _mean_curve(curves)
        panels = [title for _, _, title in LOSS_PANELS if any(t == title for t, _ in series)]
        if not panels:
            continue
        fig, axes = plt.subplots(1, len(panels), figsize=(4 * len(panels), 3.2), squeeze=False)
        for ax, title in zip(axes[0], panels, strict=True):
            for (t, label), (steps, mean) in sorted(series.items()):
                if t == title:
                    draw_curve(ax, steps, mean, label=label)
            xlabel = "update (stage 1-2)" if title.startswith(("V", "alpha")) else "training step"
            ax.set(title=title, xlabel=xlabel)
        axes[0][0].legend(fontsize=6)
        fig.suptitle(f"{suite}/{task}: losses (mean over seeds)")
        fig.tight_layout()
        path = files.under(out_dir, f"losses_{suite}_{task}.png", what="plot name (from summary.json's suite/task)")
        files.atomic_write_bytes(path, _png(fig, 100))
        paths.append(path)
    return paths


def write_report(root: Path, last: int = 1, stats: bool | None = None, compare: tuple[str, ...] = (),
                 reps: int | None = None, out: Path | None = None,
                 command: str | None = None) -> tuple[str, list[Path]]:
    """report.md and report.csv (mean ± sample std per suite, task and label), curve and loss plots, and the
    statistics of :func:`write_stats`. ``last``: the final score is the mean of each run's last ``last``
    evaluations (1: its last, as summary.json has it). ``stats``: None computes the statistics when rliable is
    installed and says in one line of report.md when it is not; True requires rliable (a one-line error without
    it); False leaves them out. ``compare``: "X,Y" pairs of labels (or variants) for P(X > Y); asks for rliable.
    ``reps``: bootstrap resamples per CI (default :data:`REPS`). ``out``: where every file goes (default ``root``;
    a results folder such as docs/results/<name>, so the run tree stays as the runs left it). ``command``: what
    report.md's first line says made it (:func:`provenance`, with the runs' budgets and data)."""
    reps = reps or REPS
    if compare and stats is False:
        raise BenchError("--compare needs the statistics: drop --no-stats")
    summaries = collect_summaries(root, last)
    pairs = [compare_pair(c, summaries) for c in compare]  # a wrong name fails before any work
    rows = aggregate(summaries)
    names = display_names(summaries)
    md = provenance(summaries, command, last) + to_markdown(rows, last, names)
    unfinished = unfinished_runs(Path(root))
    if unfinished:  # partial runs are in no table: say so, and where each stopped
        md += f"\n{len(unfinished)} unfinished run{'s' * (len(unfinished) != 1)} (no summary.json), not in the " \
              "tables above:\n\n" + "".join(f"- {line}\n" for line in unfinished)
    out = files.make_dir(Path(out or root))
    paths: list[Path] = []
    if summaries and stats is not False:
        try:
            rliable_modules()
        except BenchError as exc:
            if stats or compare:
                raise
            md += f"\n{exc}\n"
        else:
            section, paths = write_stats(summaries, out, pairs, reps, last, names)
            md += section
    files.atomic_write_text(out / "report.md", md)
    files.atomic_write_text(out / "report.csv", to_csv(rows))
    if not summaries:
        return md, []
    return md, paths + plot_curves(summaries, out) + plot_losses(summaries, out)
