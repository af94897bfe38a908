"""The statistics of Agarwal et al. (2021) that docs/design.md §2.9 asks for, with rliable (the ``stats`` extra;
docs/statistics.md): the mean and the IQM of the final scores with stratified-bootstrap 95 % CIs, per task and
over all tasks, the probability of improvement of one label over another, and their tables and plots."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from ..store.summary import FINAL
from ..util import files
from ..util.errors import BenchError, UnknownNameError
from ..util.plots import png as _png
from ..util.plots import pyplot as _pyplot
from .names import namer
from .tables import to_csv

STATS_EXTRA = 'pip install -e ".[stats]"'
REPS = 2000  # bootstrap resamples per CI (rliable's default for performance profiles; --reps to change)
BOOTSTRAP_SEED = 0  # every CI's resampling starts from this seed: a cell's CI does not depend on the rest of the tree


def rliable_modules():
    """rliable's ``library`` and ``metrics``, or a one-line error naming the extra that installs them."""
    try:
        from rliable import library, metrics
    except ImportError as exc:
        raise BenchError(f"rliable is not installed, so no bootstrap CIs or P(X > Y): {STATS_EXTRA}") from exc
    return library, metrics


def _bootstrap(library: ModuleType, scores: np.ndarray | list[np.ndarray], func: Callable[..., Any], reps: int):
    """rliable's point estimate of ``func(scores)`` and its 95 % stratified-bootstrap CI (percentile method):
    ``scores`` is a (runs × tasks) matrix whose runs are resampled with replacement within each task; a list of
    such matrices is resampled each on its own (the two sides of P(X > Y)). Returns (point, [lower, upper]).

    rliable 1.2 draws its resamples from numpy's global generator (``np.random.choice``), whatever
    ``random_state`` it is given; so that generator is seeded here with :data:`BOOTSTRAP_SEED` for the call and
    given back its state afterwards."""
    state = np.random.get_state()
    np.random.seed(BOOTSTRAP_SEED)
    try:
        point, ci = library.get_interval_estimates({"x": scores}, func, reps=reps)
    finally:
        np.random.set_state(state)
    return point["x"], ci["x"]


def ci_cell(x: np.ndarray) -> str:
    """The 95 % stratified-bootstrap CI of the mean of ``x`` (runs × datasets: seeds resampled within each
    dataset, as ``report``'s CIs are; rliable, :data:`REPS` resamples) as ``[low, high]``; "—" for fewer than two
    runs per dataset or without rliable (the ``stats`` extra)."""
    if x.ndim != 2 or x.shape[0] < 2:
        return "—"
    try:
        library, metrics = rliable_modules()
    except BenchError:
        return "—"
    _, ci = _bootstrap(library, x, lambda m: np.array([metrics.aggregate_mean(m)]), REPS)
    return f"[{float(ci[0, 0]):.1f}, {float(ci[1, 0]):.1f}]"


def seed_ci(values: list[float]) -> str:
    return ci_cell(np.asarray(values, float)[:, None])


def scores_by_label(summaries: list[dict]) -> dict[str, dict[tuple[str, str], list[float]]]:
    """label → (suite, task) → the final scores of its runs, in seed order."""
    out: dict[str, dict[tuple[str, str], list[float]]] = defaultdict(dict)
    for s in sorted(summaries, key=lambda s: s["seed"]):
        out[s["label"]].setdefault((s["suite"], s["task"]), []).append(s[FINAL.field])
    return out


def score_matrix(per_task: dict[tuple[str, str], list[float]], tasks: list[tuple[str, str]]) -> np.ndarray:
    """One label's (runs × tasks) matrix over ``tasks``, as rliable takes it. It needs as many runs on every task,
    so each task keeps its first n seeds, n the fewest any of them has."""
    n = min(len(per_task[t]) for t in tasks)
    return np.array([per_task[t][:n] for t in tasks], dtype=np.float64).T


def interval_rows(summaries: list[dict], reps: int = REPS) -> list[dict]:
    """The mean and the IQM of the final scores with their 95 % CIs (:func:`_bootstrap`), per (suite, task) and
    label, then per label over all the tasks it ran (``task`` ""). Of R runs × M tasks of scores x_rm:
    mean = (1/RM) Σ_rm x_rm; IQM = the mean of the middle half of the RM scores pooled, ⌊RM/4⌋ cut at each end
    (rliable's aggregate_iqm: scipy's trim_mean(x, 0.25))."""
    library, metrics = rliable_modules()

    def mean_iqm(x: np.ndarray):
        return np.array([metrics.aggregate_mean(x), metrics.aggregate_iqm(x)])

    metric = {(s["suite"], s["task"]): s.get("metric", "normalized") for s in summaries}

    def row(label: str, by_task: dict, scope: list[tuple[str, str]], one_task: bool) -> dict:
        x = score_matrix(by_task, scope)
        (mean, iqm), ci = _bootstrap(library, x, mean_iqm, reps)
        return {"suite": scope[0][0] if one_task else "", "task": scope[0][1] if one_task else "", "variant": label,
                "metric": metric[scope[0]], "scope": " ".join(f"{s}/{t}" for s, t in scope),
                "tasks": len(scope), "runs_per_task": x.shape[0], "mean": float(mean), "mean_ci_low": float(ci[0, 0]),
                "mean_ci_high": float(ci[1, 0]), "iqm": float(iqm), "iqm_ci_low": float(ci[0, 1]),
                "iqm_ci_high": float(ci[1, 1]), "reps": reps}

    by_label = sorted(scores_by_label(summaries).items())
    per_task = [row(label, by_task, [t], True) for label, by_task in by_label for t in by_task]
    # over several tasks only in one unit: never a mean of success rates, normalised scores and raw returns
    overall = [row(label, by_task, scope, False) for label, by_task in by_label
               for unit in sorted({metric[t] for t in by_task})
               for scope in [sorted(t for t in by_task if metric[t] == unit)] if len(scope) > 1]
    return sorted(per_task, key=lambda r: (r["suite"], r["task"], r["variant"])) + overall


def resolve_label(name: str, summaries: list[dict]) -> str:
    """A label named by ``--compare``: a run label itself, or a variant name all of whose runs share one label."""
    labels = {s["label"] for s in summaries}
    if name in labels:
        return name
    of_variant = sorted({s["label"] for s in summaries if s["variant"] == name})
    if len(of_variant) == 1:
        return of_variant[0]
    if of_variant:
        raise BenchError(f"--compare: variant '{name}' ran under several labels here ({', '.join(of_variant)}); "
                         "name one of them")
    raise UnknownNameError("run label or variant", name, labels | {s["variant"] for s in summaries})


def compare_pair(text: str, summaries: list[dict]) -> tuple[str, str]:
    """``X,Y`` as two labels (:func:`resolve_label`). A label may hold commas of its own (a list override such as
    ``eval.targets=[1,2]``), so each comma is tried; when none splits it into two known names, the first comma's
    split says what is wrong."""
    cuts = [i for i, c in enumerate(text) if c == ","]
    if not cuts:
        raise BenchError(f"--compare '{text}': expected two labels or variants as X,Y")
    errors = []
    for i in cuts:
        try:
            return resolve_label(text[:i], summaries), resolve_label(text[i + 1:], summaries)
        except BenchError as exc:
            errors.append(exc)
    raise errors[0]


def improvement_rows(summaries: list[dict], pairs: list[tuple[str, str]], reps: int = REPS) -> list[dict]:
    """P(X > Y) for each pair of labels, with its 95 % CI (:func:`_bootstrap`, X's and Y's runs resampled each on
    their own), per task both ran and over all of them (``task`` ""):
    P(X > Y) = (1/M) Σ_m (1/(N_x N_y)) Σ_i Σ_j S(x_im, y_jm), S(a, b) = 1 if a > b, ½ if a = b, 0 otherwise —
    the chance that a run of X beats a run of Y on a task (rliable's probability_of_improvement: Mann-Whitney U
    per task)."""
    library, metrics = rliable_modules()
    by_label = scores_by_label(summaries)
    rows = []
    for x, y in pairs:
        common = sorted(set(by_label[x]) & set(by_label[y]))
        if not common:
            raise BenchError(f"--compare {x},{y}: the two ran no task in common")
        for scope, one_task in [([t], True) for t in common] + [(common, False)]:
            sx, sy = score_matrix(by_label[x], scope), score_matrix(by_label[y], scope)
            p, ci = _bootstrap(library, [sx, sy], metrics.probability_of_improvement, reps)
            rows.append({"x": x, "y": y, "suite": scope[0][0] if one_task else "",
                         "task": scope[0][1] if one_task else "", "tasks": len(scope),
                         "runs_per_task_x": sx.shape[0], "runs_per_task_y": sy.shape[0], "p": float(p),
                         "p_ci_low": float(np.ravel(ci)[0]), "p_ci_high": float(np.ravel(ci)[1]), "reps": reps})
    return rows


def _short(label: str, width: int = 48) -> str:
    return label if len(label) <= width else label[:width - 1] + "…"


def _ci(point: float, low: float, high: float, digits: int = 1, runs: int = 2) -> str:
    """``point [low, high]``; with fewer than two runs the point and "(1 seed)": no interval of one value."""
    if runs < 2:
        return f"{point:.{digits}f} (1 seed)"
    return f"{point:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def plot_intervals(rows: list[dict], path: Path, names: dict[str, str] | None = None) -> Path | None:
    """intervals.png: per label over all its tasks of one unit (else per task), the mean and the IQM (black ticks)
    with their 95 % CIs (bars); rows of one seed have no interval and are left out (None if none is left). ``names``:
    label → the name shown (``names.display_names``)."""
    show = namer(names)
    plt = _pyplot()
    rows = [r for r in rows if r["task"] == ""] or rows
    rows = [r for r in rows if r["runs_per_task"] > 1]
    if not rows:
        return None
    fig, axes = plt.subplots(1, 2, figsize=(9, 1.2 + 0.4 * len(rows)), sharey=True, squeeze=False)
    for ax, (key, title) in zip(axes[0], (("mean", "mean"), ("iqm", "IQM")), strict=True):
        for i, r in enumerate(rows):
            low, high = r[f"{key}_ci_low"], r[f"{key}_ci_high"]
            ax.barh(i, max(high - low, 1e-9), left=low, height=0.6, alpha=0.6, color=f"C{i % 10}")
            ax.vlines(r[key], i - 0.3, i + 0.3, color="black")
        ax.set(title=title, xlabel="final score")
        ax.grid(True, axis="x", alpha=0.3)
    axes[0][0].set_yticks(range(len(rows)), [f"{_short(show(r['variant']))} ({r['tasks']} × {r['runs_per_task']})"
                                             for r in rows], fontsize=7)
    axes[0][0].invert_yaxis()  # the table's order, top down
    scope = "over all tasks of one unit" if rows[0]["task"] == "" else "per task"
    fig.suptitle(f"{scope} (tasks × runs): 95 % stratified-bootstrap CIs, {rows[0]['reps']} resamples", fontsize=9)
    fig.tight_layout()
    files.atomic_write_bytes(path, _png(fig, 110))
    return path


def plot_profiles(summaries: list[dict], path: Path, reps: int = REPS, names: dict[str, str] | None = None) -> Path:
    """profiles.png: per label over all its tasks, the score distribution (rliable's performance profile)
    F(τ) = (1/RM) Σ_rm 1[x_rm > τ], the fraction of runs whose final score exceeds τ, with 95 %
    stratified-bootstrap bands."""
    show = namer(names)
    library, _ = rliable_modules()
    plt = _pyplot()
    mats = {label: score_matrix(by_task, sorted(by_task)) for label, by_task in scores_by_label(summaries).items()}
    pooled = np.concatenate([m.ravel() for m in mats.values()])
    taus = np.linspace(pooled.min() - 1.0, pooled.max() + 1.0, 101)
    fig, ax = plt.subplots(figsize=(7, 4))
    for i, (label, m) in enumerate(sorted(mats.items())):
        profile, ci = _bootstrap(library, m, lambda x: (x.reshape(-1, 1) > taus).mean(0), reps)
        ax.plot(taus, profile, color=f"C{i % 10}", label=_short(show(label)))
        ax.fill_between(taus, ci[0], ci[1], color=f"C{i % 10}", alpha=0.15)
    ax.set(xlabel="final score τ", ylabel="fraction of runs with score > τ",
           title=f"score distributions over all tasks (95 % bootstrap bands, {reps} resamples)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    files.atomic_write_bytes(path, _png(fig, 110))
    return path


def plot_improvement(rows: list[dict], path: Path, names: dict[str, str] | None = None) -> Path:
    """improvement.png: P(X > Y) over the tasks both ran (black ticks) with its 95 % CI (bars), one row per pair."""
    show = namer(names)
    plt = _pyplot()
    rows = [r for r in rows if r["task"] == ""]
    fig, ax = plt.subplots(figsize=(7, 1.2 + 0.45 * len(rows)))
    for i, r in enumerate(rows):
        ax.barh(i, max(r["p_ci_high"] - r["p_ci_low"], 1e-9), left=r["p_ci_low"], height=0.6, alpha=0.6,
                color=f"C{i % 10}")
        ax.vlines(r["p"], i - 0.3, i + 0.3, color="black")
    ax.axvline(0.5, color="grey", linestyle="--", linewidth=0.8)
    ax.set_yticks(range(len(rows)), [f"{_short(show(r['x']), 30)} > {_short(show(r['y']), 30)} ({r['tasks']} tasks)"
                                     for r in rows], fontsize=7)
    ax.set(xlim=(0, 1), xlabel="P(X > Y)", title="probability of improvement, 95 % stratified-bootstrap CIs")
    ax.invert_yaxis()
    fig.tight_layout()
    files.atomic_write_bytes(path, _png(fig, 110))
    return path


UNITS = {"normalized": "normalised scores", "success": "success rates"}


def stats_markdown(rows: list[dict], poi: list[dict], last: int, short_runs: int,
                   names: dict[str, str] | None = None) -> str:
    """The report's statistics section: the CIs' method, then a table of mean and IQM per task and over all tasks
    (that one only where the runs span several tasks), then P(X > Y) per pair; ``names``: label → the name shown."""
    show = namer(names)
    final = "the last evaluation of each run (`--last 1`)" if last == 1 else \
        f"the mean of each run's last {last} evaluations (`--last {last}`" + \
        (f"; runs with fewer average all theirs: {short_runs})" if short_runs else ")")
    lines = ["", "## Reliable statistics (rliable)", "",
             f"Final score: {final}. 95 % CIs: stratified bootstrap (each task's runs resampled with replacement, "
             f"{rows[0]['reps']} resamples, percentile intervals, seed {BOOTSTRAP_SEED}). Over all tasks, each task "
             "keeps its first n seeds, n the fewest any of that variant's tasks has, and only tasks scored in one unit "
             "are pooled (named in the row). A cell of one seed has no interval. IQM: the mean of the middle 50 % "
             "of the scores.", "",
             "| suite | task | variant | tasks | runs per task | mean [95 % CI] | IQM [95 % CI] |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        task = r["task"] or f"all {UNITS.get(r['metric'], r['metric'])} ({r['scope']})"
        n = r["runs_per_task"]
        lines.append(f"| {r['suite'] or 'all'} | {task} | {show(r['variant'])} | {r['tasks']} | "
                     f"{n} | {_ci(r['mean'], r['mean_ci_low'], r['mean_ci_high'], runs=n)} | "
                     f"{_ci(r['iqm'], r['iqm_ci_low'], r['iqm_ci_high'], runs=n)} |")
    if poi:
        lines += ["", "### Probability of improvement", "",
                  "P(X > Y): the chance that a run of X scores higher than a run of Y on the same task (ties count "
                  "½), averaged over tasks; 0.5 is no difference, and a CI that holds 0.5 is not significant.", "",
                  "| X | Y | suite | task | tasks | runs per task (X / Y) | P(X > Y) [95 % CI] |",
                  "|---|---|---|---|---|---|---|"]
        for r in poi:
            if r["task"] == "" and r["tasks"] == 1:
                continue
            lines.append(f"| {show(r['x'])} | {show(r['y'])} | {r['suite'] or 'all'} | {r['task'] or 'all'} | "
                         f"{r['tasks']} | "
                         f"{r['runs_per_task_x']} / {r['runs_per_task_y']} | "
                         f"{_ci(r['p'], r['p_ci_low'], r['p_ci_high'], 2)} |")
    return "\n".join(lines) + "\n"


def write_stats(summaries: list[dict], root: Path, pairs: list[tuple[str, str]], reps: int,
                last: int, names: dict[str, str] | None = None) -> tuple[str, list[Path]]:
    """The statistics section of report.md, stats.csv (and improvement.csv with ``pairs``) and their plots."""
    rows = interval_rows(summaries, reps)
    poi = improvement_rows(summaries, pairs, reps) if pairs else []
    short_runs = sum(1 for s in summaries if s.get("final_evals", last) < last)
    root = Path(root)
    files.atomic_write_text(root / "stats.csv", to_csv(rows))
    intervals = plot_intervals(rows, root / "intervals.png", names)
    paths = [root / "stats.csv", *([intervals] if intervals else []),
             plot_profiles(summaries, root / "profiles.png", reps, names)]
    if poi:
        files.atomic_write_text(root / "improvement.csv", to_csv(poi))
        paths += [root / "improvement.csv", plot_improvement(poi, root / "improvement.png", names)]
    return stats_markdown(rows, poi, last, short_runs, names), paths

