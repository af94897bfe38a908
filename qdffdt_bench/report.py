"""Tables and plots generated from run outputs, never typed by hand (DESIGN §6.10).

``report DIR`` finds every ``summary.json`` under DIR and renders, per (suite, task, label),
mean ± sample std over seeds of the final score and of the best-during-training score (labelled as
such), as Markdown and CSV, plus per (suite, task) one learning-curve plot (score against
training steps) and one loss plot (BC, critic, q_mean from metrics.jsonl; V and alpha losses from
value.jsonl). The per-run α̂ histogram (alpha_hist.json / .png) is drawn in training, by :mod:`.plots`.

The final score of a run is its last evaluation (summary.json), or with ``last=N`` the mean of its last N
evaluations (eval.jsonl). With rliable installed (the ``stats`` extra), the report adds the statistics of
Agarwal et al. (2021) that DESIGN §2.9 asks for: per task and over all tasks, the mean and the IQM of the final
scores with stratified-bootstrap 95 % CIs, the probability of improvement of one label over another, and their
plots (stats.csv, improvement.csv, intervals.png, profiles.png, improvement.png).
"""

from __future__ import annotations

import csv
import io
import json
import os
from collections import defaultdict
from pathlib import Path

import numpy as np

from . import runs
from .errors import BenchError, UnknownNameError
from .plots import MARKED_UP_TO, alpha_histogram, draw_curve  # noqa: F401 - re-exported
from .plots import png as _png
from .plots import pyplot as _pyplot
from .scores import mean_std


def collect_summaries(root: Path, last: int = 1) -> list[dict]:
    """Every run's summary under ``root``, following symbolic links: a directory of links to several sweeps'
    outputs reports them together (e.g. Table 2 over each suite's cpu sweep). With ``last`` > 1 each summary's
    ``final_score`` becomes :func:`mean_of_last` of its eval.jsonl (``final_evals``: how many it averaged)."""
    found, seen = [], set()
    for d, dirs, files in os.walk(root, followlinks=True):
        real = os.path.realpath(d)
        if real in seen:  # reached again through another link (or a cycle): once is enough
            dirs[:] = []
            continue
        seen.add(real)
        if "summary.json" in files:
            found.append(Path(d) / "summary.json")
    rows, ids = [], set()
    for p in sorted(found):
        s = runs.read_summary(p)
        # one run counts once, however many paths reach it (a run dir copied into two sweeps' outputs): its
        # identity is what it ran, not where it lies
        key = tuple(s.get(k) for k in ("suite", "task", "label", "seed", "spec_hash"))
        if key in ids:
            continue
        ids.add(key)
        s["_dir"] = str(p.parent)
        if last > 1:
            s["final_score"], s["final_evals"] = mean_of_last(p.parent / runs.RunDir.EVAL, last)
        rows.append(s)
    return rows


def mean_of_last(eval_path: Path, n: int) -> tuple[float, int]:
    """A run's final score as the mean of its last ``n`` evaluations, (1/k) Σ_{i=E−k+1..E} score_i with
    k = min(n, E) of its E evaluations (``score_mean`` of each eval.jsonl row, in step order), and k."""
    evals = sorted(runs.read_jsonl(eval_path), key=lambda e: e["step"])
    if not evals:
        raise BenchError(f"{eval_path}: no evaluations to average (--last {n})")
    tail = evals[-n:]
    return float(np.mean([e["score_mean"] for e in tail])), len(tail)


def aggregate(summaries: list[dict]) -> list[dict]:
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for s in summaries:
        groups[(s["suite"], s["task"], s["label"])].append(s)
    out = []
    for (suite, task, label), ss in sorted(groups.items()):
        fm, fs = mean_std([s["final_score"] for s in ss])
        bm, bs = mean_std([s["best_score_during_training"] for s in ss])
        out.append({"suite": suite, "task": task, "variant": label, "seeds": len(ss), "final_mean": fm,
                    "final_std": fs, "best_mean": bm, "best_std": bs, "data_score": ss[0]["data_score_mean"],
                    # the suite's behaviour score: "behavior" where it has one, else its first (kitchen's
                    # demonstrator_to_targets, atari's tiers)
                    "behavior_score": _behavior(ss[0].get("behavior") or {}),
                    "steps": ss[0]["steps"], "episodes": ss[0]["episodes"], "stand_in": ss[0]["stand_in"]})
    return out


def _behavior(scores: dict) -> float | None:
    if "behavior" in scores:
        return scores["behavior"]
    return next(iter(scores.values()), None)


def to_markdown(rows: list[dict], last: int = 1) -> str:
    final = "final score" if last == 1 else f"final score (mean of the last {last} evaluations)"
    lines = [f"| suite | task | variant | seeds | {final} | best during training | our behaviour controller "
             "| data score | steps |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        task = r["task"] + (" (local stand-in data)" if r["stand_in"] else "")
        beh = "—" if r["behavior_score"] is None else f"{r['behavior_score']:.1f}"
        data = "—" if r["data_score"] is None else f"{r['data_score']:.1f}"
        lines.append(f"| {r['suite']} | {task} | {r['variant']} | {r['seeds']} | {r['final_mean']:.1f} ± "
                     f"{r['final_std']:.1f} | {r['best_mean']:.1f} ± {r['best_std']:.1f} | {beh} | "
                     f"{data} | {r['steps']} |")
    return "\n".join(lines) + "\n"


def to_csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return buf.getvalue()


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
            mean, std = np.array([mean_std(per_step[st]) for st in steps]).T  # sample std, as every ± here
            draw_curve(ax, steps, mean, std, label=f"{label} (n={len(seed_curves)})")
        ylabel = "success rate (%)" if metrics.get((suite, task)) == "success" else "normalised score"
        ax.set(xlabel="training step", ylabel=ylabel, title=f"{suite}/{task}: score vs training steps")
        ax.legend(fontsize=7)
        fig.tight_layout()
        path = Path(out_dir) / f"curves_{suite}_{task}.png"
        runs.atomic_write_bytes(path, _png(fig, 110))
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
        path = Path(out_dir) / f"losses_{suite}_{task}.png"
        runs.atomic_write_bytes(path, _png(fig, 100))
        paths.append(path)
    return paths


# ---------------------------------------------------------------------------------------------- reliable statistics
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


def _bootstrap(library, scores, func, reps: int):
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


def scores_by_label(summaries: list[dict]) -> dict[str, dict[tuple[str, str], list[float]]]:
    """label → (suite, task) → the final scores of its runs, in seed order."""
    out: dict[str, dict[tuple[str, str], list[float]]] = defaultdict(dict)
    for s in sorted(summaries, key=lambda s: s["seed"]):
        out[s["label"]].setdefault((s["suite"], s["task"]), []).append(s["final_score"])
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

    def mean_iqm(x):
        return np.array([metrics.aggregate_mean(x), metrics.aggregate_iqm(x)])

    def row(label: str, by_task: dict, scope: list[tuple[str, str]], one_task: bool) -> dict:
        x = score_matrix(by_task, scope)
        (mean, iqm), ci = _bootstrap(library, x, mean_iqm, reps)
        return {"suite": scope[0][0] if one_task else "", "task": scope[0][1] if one_task else "", "variant": label,
                "tasks": len(scope), "runs_per_task": x.shape[0], "mean": float(mean), "mean_ci_low": float(ci[0, 0]),
                "mean_ci_high": float(ci[1, 0]), "iqm": float(iqm), "iqm_ci_low": float(ci[0, 1]),
                "iqm_ci_high": float(ci[1, 1]), "reps": reps}

    by_label = sorted(scores_by_label(summaries).items())
    per_task = [row(label, by_task, [t], True) for label, by_task in by_label for t in by_task]
    overall = [row(label, by_task, sorted(by_task), False) for label, by_task in by_label]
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


def _ci(point: float, low: float, high: float, digits: int = 1) -> str:
    return f"{point:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def plot_intervals(rows: list[dict], path: Path) -> Path:
    """intervals.png: per label over all its tasks, the mean and the IQM (black ticks) with their 95 % CIs (bars)."""
    plt = _pyplot()
    rows = [r for r in rows if r["task"] == ""]
    fig, axes = plt.subplots(1, 2, figsize=(9, 1.2 + 0.4 * len(rows)), sharey=True, squeeze=False)
    for ax, (key, title) in zip(axes[0], (("mean", "mean"), ("iqm", "IQM")), strict=True):
        for i, r in enumerate(rows):
            low, high = r[f"{key}_ci_low"], r[f"{key}_ci_high"]
            ax.barh(i, max(high - low, 1e-9), left=low, height=0.6, alpha=0.6, color=f"C{i % 10}")
            ax.vlines(r[key], i - 0.3, i + 0.3, color="black")
        ax.set(title=title, xlabel="final score")
        ax.grid(True, axis="x", alpha=0.3)
    axes[0][0].set_yticks(range(len(rows)), [f"{_short(r['variant'])} ({r['tasks']} × {r['runs_per_task']})"
                                             for r in rows], fontsize=7)
    axes[0][0].invert_yaxis()  # the table's order, top down
    fig.suptitle(f"over all tasks (tasks × runs): 95 % stratified-bootstrap CIs, {rows[0]['reps']} resamples",
                 fontsize=9)
    fig.tight_layout()
    runs.atomic_write_bytes(path, _png(fig, 110))
    return path


def plot_profiles(summaries: list[dict], path: Path, reps: int = REPS) -> Path:
    """profiles.png: per label over all its tasks, the score distribution (rliable's performance profile)
    F(τ) = (1/RM) Σ_rm 1[x_rm > τ], the fraction of runs whose final score exceeds τ, with 95 %
    stratified-bootstrap bands."""
    library, _ = rliable_modules()
    plt = _pyplot()
    mats = {label: score_matrix(by_task, sorted(by_task)) for label, by_task in scores_by_label(summaries).items()}
    pooled = np.concatenate([m.ravel() for m in mats.values()])
    taus = np.linspace(pooled.min() - 1.0, pooled.max() + 1.0, 101)
    fig, ax = plt.subplots(figsize=(7, 4))
    for i, (label, m) in enumerate(sorted(mats.items())):
        profile, ci = _bootstrap(library, m, lambda x: (x.reshape(-1, 1) > taus).mean(0), reps)
        ax.plot(taus, profile, color=f"C{i % 10}", label=_short(label))
        ax.fill_between(taus, ci[0], ci[1], color=f"C{i % 10}", alpha=0.15)
    ax.set(xlabel="final score τ", ylabel="fraction of runs with score > τ",
           title=f"score distributions over all tasks (95 % bootstrap bands, {reps} resamples)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    runs.atomic_write_bytes(path, _png(fig, 110))
    return path


def plot_improvement(rows: list[dict], path: Path) -> Path:
    """improvement.png: P(X > Y) over the tasks both ran (black ticks) with its 95 % CI (bars), one row per pair."""
    plt = _pyplot()
    rows = [r for r in rows if r["task"] == ""]
    fig, ax = plt.subplots(figsize=(7, 1.2 + 0.45 * len(rows)))
    for i, r in enumerate(rows):
        ax.barh(i, max(r["p_ci_high"] - r["p_ci_low"], 1e-9), left=r["p_ci_low"], height=0.6, alpha=0.6,
                color=f"C{i % 10}")
        ax.vlines(r["p"], i - 0.3, i + 0.3, color="black")
    ax.axvline(0.5, color="grey", linestyle="--", linewidth=0.8)
    ax.set_yticks(range(len(rows)), [f"{_short(r['x'], 30)} > {_short(r['y'], 30)} ({r['tasks']} tasks)"
                                     for r in rows], fontsize=7)
    ax.set(xlim=(0, 1), xlabel="P(X > Y)", title="probability of improvement, 95 % stratified-bootstrap CIs")
    ax.invert_yaxis()
    fig.tight_layout()
    runs.atomic_write_bytes(path, _png(fig, 110))
    return path


def stats_markdown(rows: list[dict], poi: list[dict], last: int, short_runs: int) -> str:
    """The report's statistics section: the CIs' method, then a table of mean and IQM per task and over all tasks
    (that one only where the runs span several tasks), then P(X > Y) per pair."""
    final = "the last evaluation of each run (`--last 1`)" if last == 1 else \
        f"the mean of each run's last {last} evaluations (`--last {last}`" + \
        (f"; runs with fewer average all theirs: {short_runs})" if short_runs else ")")
    several = len({(r["suite"], r["task"]) for r in rows if r["task"]}) > 1
    lines = ["", "## Reliable statistics (rliable)", "",
             f"Final score: {final}. 95 % CIs: stratified bootstrap (each task's runs resampled with replacement, "
             f"{rows[0]['reps']} resamples, percentile intervals, seed {BOOTSTRAP_SEED}). Over all tasks, each task "
             "keeps its first n seeds, n the fewest any of that variant's tasks has. IQM: the mean of the middle 50 % "
             "of the scores.", "",
             "| suite | task | variant | tasks | runs per task | mean [95 % CI] | IQM [95 % CI] |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        if r["task"] == "" and not several:
            continue
        lines.append(f"| {r['suite'] or 'all'} | {r['task'] or 'all'} | {r['variant']} | {r['tasks']} | "
                     f"{r['runs_per_task']} | {_ci(r['mean'], r['mean_ci_low'], r['mean_ci_high'])} | "
                     f"{_ci(r['iqm'], r['iqm_ci_low'], r['iqm_ci_high'])} |")
    if poi:
        lines += ["", "### Probability of improvement", "",
                  "P(X > Y): the chance that a run of X scores higher than a run of Y on the same task (ties count "
                  "½), averaged over tasks; 0.5 is no difference, and a CI that holds 0.5 is not significant.", "",
                  "| X | Y | suite | task | tasks | runs per task (X / Y) | P(X > Y) [95 % CI] |",
                  "|---|---|---|---|---|---|---|"]
        for r in poi:
            if r["task"] == "" and r["tasks"] == 1:
                continue
            lines.append(f"| {r['x']} | {r['y']} | {r['suite'] or 'all'} | {r['task'] or 'all'} | {r['tasks']} | "
                         f"{r['runs_per_task_x']} / {r['runs_per_task_y']} | "
                         f"{_ci(r['p'], r['p_ci_low'], r['p_ci_high'], 2)} |")
    return "\n".join(lines) + "\n"


def write_stats(summaries: list[dict], root: Path, pairs: list[tuple[str, str]], reps: int,
                last: int) -> tuple[str, list[Path]]:
    """The statistics section of report.md, stats.csv (and improvement.csv with ``pairs``) and their plots."""
    rows = interval_rows(summaries, reps)
    poi = improvement_rows(summaries, pairs, reps) if pairs else []
    short_runs = sum(1 for s in summaries if s.get("final_evals", last) < last)
    root = Path(root)
    runs.atomic_write_text(root / "stats.csv", to_csv(rows))
    paths = [root / "stats.csv", plot_intervals(rows, root / "intervals.png"),
             plot_profiles(summaries, root / "profiles.png", reps)]
    if poi:
        runs.atomic_write_text(root / "improvement.csv", to_csv(poi))
        paths += [root / "improvement.csv", plot_improvement(poi, root / "improvement.png")]
    return stats_markdown(rows, poi, last, short_runs), paths


def write_report(root: Path, last: int = 1, stats: bool | None = None, compare: tuple[str, ...] = (),
                 reps: int | None = None) -> tuple[str, list[Path]]:
    """report.md and report.csv (mean ± sample std per suite, task and label), curve and loss plots, and the
    statistics of :func:`write_stats`. ``last``: the final score is the mean of each run's last ``last``
    evaluations (1: its last, as summary.json has it). ``stats``: None computes the statistics when rliable is
    installed and says in one line of report.md when it is not; True requires rliable (a one-line error without
    it); False leaves them out. ``compare``: "X,Y" pairs of labels (or variants) for P(X > Y); asks for rliable.
    ``reps``: bootstrap resamples per CI (default :data:`REPS`)."""
    reps = reps or REPS
    if compare and stats is False:
        raise BenchError("--compare needs the statistics: drop --no-stats")
    summaries = collect_summaries(root, last)
    pairs = [compare_pair(c, summaries) for c in compare]  # a wrong name fails before any work
    rows = aggregate(summaries)
    md = to_markdown(rows, last)
    paths: list[Path] = []
    if summaries and stats is not False:
        try:
            rliable_modules()
        except BenchError as exc:
            if stats or compare:
                raise
            md += f"\n{exc}\n"
        else:
            section, paths = write_stats(summaries, root, pairs, reps, last)
            md += section
    runs.atomic_write_text(Path(root) / "report.md", md)
    runs.atomic_write_text(Path(root) / "report.csv", to_csv(rows))
    if not summaries:
        return md, []
    return md, paths + plot_curves(summaries, root) + plot_losses(summaries, root)


# ---------------------------------------------------------------------------------------------- paper layouts
PAPER_DIR = "specs/paper"
ABBREV = {"medium": "m", "replay": "r", "expert": "e", "umaze": "u", "large": "l", "diverse": "d", "play": "p"}


def paper_dataset_name(suite: str, task: str) -> str:
    """Our (suite, task) as the paper's Table 2 spells it: hopper-medium-replay → hopper-m-r, maze2d umaze →
    maze2d-u, antmaze umaze-diverse → antmaze-u-d, kitchen mixed → kitchen-mixed."""
    if suite == "kitchen":
        return f"kitchen-{task}"
    parts = [ABBREV.get(p, p) for p in task.split("-")]
    name = "-".join(parts)
    return f"{suite}-{name}" if suite in ("maze2d", "antmaze") else name


def paper_rows(table: str) -> list[dict]:
    """The paper's own numbers for ``table`` (``specs/paper/table<N>.csv``, transcribed from the paper)."""
    from .resources import resource

    with open(resource(f"{PAPER_DIR}/table{table}.csv")) as f:
        return [r for r in csv.DictReader(f) if r["table"] == table]


def _cell(mean, std) -> str:
    """``mean ± std``; a missing value is "—", never a zero."""
    if mean in (None, ""):
        return "—"
    return f"{float(mean):.1f}" + ("" if std in (None, "") else f" ± {float(std):.1f}")


# Table 2's domain names, for our datasets the paper's table does not list (e.g. kitchen-complete)
SUITE_DOMAINS = {"mujoco": "Gym", "maze2d": "Maze2D", "antmaze": "AntMaze", "kitchen": "Kitchen", "adroit": "Adroit"}


def table2_rows(summaries: list[dict]) -> list[dict]:
    """Table 2's layout, long form: per dataset (in the paper's order), our variants (final score mean ± std
    over seeds, best during training, seeds, data provenance), then the paper's methods (marked as such). The
    toy's runs are Table 1's, not Table 2's, and are left out."""
    ours = aggregate([s for s in summaries if s["suite"] != "toy"])
    by_dataset: dict[str, list[dict]] = defaultdict(list)
    for r in ours:
        by_dataset[paper_dataset_name(r["suite"], r["task"])].append(r)
    paper = paper_rows("2")
    order = list(dict.fromkeys([p["dataset"] for p in paper] + sorted(by_dataset)))
    rows = []
    for dataset in order:
        domain = next((p["domain"] for p in paper if p["dataset"] == dataset),
                      SUITE_DOMAINS.get(by_dataset[dataset][0]["suite"], "") if by_dataset.get(dataset) else "")
        for r in by_dataset.get(dataset, []):
            rows.append({"dataset": dataset, "domain": domain, "method": r["variant"], "source": "ours",
                         "final score": _cell(r["final_mean"], r["final_std"]),
                         "best during training": _cell(r["best_mean"], r["best_std"]), "seeds": str(r["seeds"]),
                         "data": "local stand-in" if r["stand_in"] else "Minari/D4RL"})
        if dataset in by_dataset:  # the paper's numbers beside ours, for the datasets we ran
            for p in (p for p in paper if p["dataset"] == dataset):
                rows.append({"dataset": dataset, "domain": domain, "method": p["method"], "source": "paper, Table 2",
                             "final score": _cell(p["mean"], p["std"]), "best during training": "—",
                             "seeds": "5" if p["method"] == "QDFFDT" else "—", "data": "D4RL"})
    return rows


def markdown_table(rows: list[dict]) -> str:
    """A Markdown table of string-valued rows (the columns: the first row's keys)."""
    cols = list(rows[0]) if rows else ["dataset"]
    out = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    out += ["| " + " | ".join(r[c] for c in cols) + " |" for r in rows]
    return "\n".join(out) + "\n"


def _latex(rows: list[dict], caption: str) -> str:
    def esc(s: str) -> str:
        return s.replace("\\", "\\textbackslash{}").replace("_", "\\_").replace("%", "\\%").replace("&", "\\&") \
            .replace("#", "\\#").replace("±", "$\\pm$").replace("—", "--").replace("α̂", "$\\hat\\alpha$")

    cols = list(rows[0]) if rows else ["dataset"]
    lines = ["\\begin{table}[t]", "\\centering", f"\\caption{{{esc(caption)}}}",
             "\\begin{tabular}{" + "l" * len(cols) + "}", "\\hline", " & ".join(esc(c) for c in cols) + " \\\\",
             "\\hline"]
    lines += [" & ".join(esc(r[c]) for c in cols) + " \\\\" for r in rows]
    lines += ["\\hline", "\\end{tabular}", "\\end{table}"]
    return "\n".join(lines) + "\n"


def _spec(summary: dict) -> dict:
    """The resolved spec a run was trained from (its ``spec.json``): layouts read structure from it, not labels."""
    return json.loads((Path(summary["_dir"]) / "spec.json").read_text())


def _fmt(x: float) -> str:
    return f"{x:g}"


def label_keys(label: str, variant: str) -> set[str]:
    """The override keys a run label names (``runs.run_label``: ``variant_key=value_key=value``, keys
    sorted, dotted, possibly with underscores, e.g. ``train.lambda_bc``)."""
    import re

    return set(re.findall(r"(?:^|_)([A-Za-z][\w.]*?)=", label[len(variant):]))


def _only(spec: dict, summary: dict, keys: set[str]) -> bool:
    """The run differs from its spec's defaults in ``keys`` (and its preset) at most."""
    return label_keys(summary["label"], spec["variant"]["name"]) <= keys | {"preset"}


def _alpha_setting(spec: dict) -> str | None:
    """Table 3's rows: QDFFDT with a fixed α̂ ("QDFFDT(α̂=0.5)") or learned ("QDFFDT"); other variants: None."""
    v = spec["variant"]
    if v["name"] != "qdffdt":
        return None
    return "QDFFDT" if v["alpha"] == "learned" else f"QDFFDT(α̂={_fmt(v['alpha_fixed'])})"


def _fusion_setting(spec: dict) -> str | None:
    """Table 8's columns: QDFFDT's fusion, add (Eq. 5) or cat (Eq. 9); learned α̂ only."""
    v = spec["variant"]
    return f"QDFFDT({spec['model']['fusion']})" if v["name"] == "qdffdt" and v["alpha"] == "learned" else None


def _bellman_setting(spec: dict) -> str | None:
    """Tables 9-10: QDFFDT at context length K with the n-step or 1-step Bellman target."""
    if spec["variant"]["name"] != "qdffdt":
        return None
    return f"QDFFDT(K={spec['model']['context_len']} {'n-step' if spec['train']['bellman'] == 'nstep' else '1-step'})"


def setting_rows(summaries: list[dict], setting, keys: set[str], table: str) -> list[dict]:
    """A paper ablation table in long form: per dataset (the paper's order first), each setting of ours that
    ``setting(spec)`` names (final score mean ± std over seeds, best during training, seeds, data provenance),
    then the paper's rows of ``table`` for that dataset, marked as the paper's. A run is part of the table
    when ``setting`` names it and its label overrides nothing but ``keys`` (the table's factor) and its
    preset; datasets we did not run are left out."""
    groups: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for sm in summaries:
        spec = _spec(sm)
        name = setting(spec) if _only(spec, sm, keys) else None
        if name is not None:
            groups[(paper_dataset_name(sm["suite"], sm["task"]), name)].append(sm)
    paper = paper_rows(table)
    ours_datasets = {d for d, _ in groups}
    order = list(dict.fromkeys([p["dataset"] for p in paper if p["dataset"] in ours_datasets]
                               + sorted(ours_datasets)))
    rows = []
    for dataset in order:
        domain = next((p["domain"] for p in paper if p["dataset"] == dataset), "")
        paper_names = [p["method"] for p in paper if p["dataset"] == dataset]
        mine = sorted({n for d, n in groups if d == dataset},
                      key=lambda n: (paper_names.index(n) if n in paper_names else len(paper_names), n))
        for name in mine:
            ss = groups[(dataset, name)]
            fm, fs = mean_std([x["final_score"] for x in ss])
            bm, bs = mean_std([x["best_score_during_training"] for x in ss])
            rows.append({"dataset": dataset, "domain": domain, "setting": name, "source": "ours",
                         "final score": _cell(fm, fs), "best during training": _cell(bm, bs), "seeds": str(len(ss)),
                         "data": "local stand-in" if ss[0]["stand_in"] else "Minari/D4RL"})
        for p in (p for p in paper if p["dataset"] == dataset):
            rows.append({"dataset": dataset, "domain": domain, "setting": p["method"],
                         "source": f"paper, Table {table}",
                         "final score": _cell(p["mean"], p["std"]), "best during training": "—", "seeds": "5",
                         "data": "D4RL"})
    return rows


FIG4_VARIANTS = ("dt", "rc-mlp", "dffdt", "qrc-transformer", "qrc-mlp", "qdffdt")
FIG5_VARIANTS = ("dt", "dt-noact", "ssdt")
FIG_NAMES = {"dt": "DT", "rc-mlp": "RC-MLP", "dffdt": "DFFDT", "qrc-transformer": "QRC-Transformer",
             "qrc-mlp": "QRC-MLP", "qdffdt": "QDFFDT", "dt-noact": "DT (remove actions)", "ssdt": "SSDT"}


def variant_rows(summaries: list[dict], variants: tuple[str, ...], group: str) -> list[dict]:
    """Per ``group`` ("suite": Fig. 4's domains, averaged over their datasets; "dataset": Fig. 5's panels) and
    variant at its spec's own settings (a run label of the variant and at most its preset: no ``--set``, no
    ``--alpha-fixed``): the mean over the group's datasets of the per-dataset final mean, the mean of their
    std over seeds, datasets and seeds. Missing cells are "—"."""
    per: dict[tuple[str, str, str], list[float]] = defaultdict(list)
    for sm in summaries:
        spec = _spec(sm)
        name = spec["variant"]["name"]
        if name not in variants or not _only(spec, sm, set()):
            continue
        dataset = paper_dataset_name(sm["suite"], sm["task"])
        per[(sm["suite"] if group == "suite" else dataset, dataset, name)].append(sm["final_score"])
    groups = sorted({g for g, _, _ in per})
    rows = []
    for g in groups:
        for name in variants:
            cells = [(d, xs) for (gg, d, n), xs in per.items() if gg == g and n == name]
            if not cells:
                rows.append({"group": g, "method": FIG_NAMES[name], "score": "—", "datasets": "0", "seeds": "—"})
                continue
            means = [mean_std(xs) for _, xs in cells]
            rows.append({"group": g, "method": FIG_NAMES[name],
                         "score": _cell(float(np.mean([m for m, _ in means])), float(np.mean([sd for _, sd in means]))),
                         "datasets": str(len(cells)), "seeds": "/".join(sorted({str(len(xs)) for _, xs in cells}))})
    return rows


def bar_figure(rows: list[dict], title: str, ylabel: str) -> bytes:
    """Grouped bars (one group per row["group"], one bar per method) with ± std whiskers; "—" cells are left
    out, never drawn as zero."""
    plt = _pyplot()
    groups = list(dict.fromkeys(r["group"] for r in rows))
    methods = list(dict.fromkeys(r["method"] for r in rows))
    fig, ax = plt.subplots(figsize=(1.2 + 0.9 * len(groups) * max(1, len(methods)) / 3, 3.6))
    width = 0.8 / max(1, len(methods))
    for j, m in enumerate(methods):
        xs, ys, es = [], [], []
        for i, g in enumerate(groups):
            r = next((r for r in rows if r["group"] == g and r["method"] == m), None)
            if r is None or r["score"] == "—":
                continue
            mean, _, std = (r["score"] + " ± 0").partition(" ± ")
            xs.append(i + (j - (len(methods) - 1) / 2) * width)
            ys.append(float(mean))
            es.append(float(std.split(" ± ")[0]))
        ax.bar(xs, ys, width, yerr=es, capsize=2, label=m)
    ax.set_xticks(range(len(groups)), groups, rotation=15)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=7, ncol=min(3, len(methods)))
    fig.tight_layout()
    return _png(fig, 120)


def _ranks(x: np.ndarray) -> np.ndarray:
    """Ranks 0..n−1, tied values sharing their average rank."""
    order = np.argsort(x, kind="mergesort")
    ranks = np.empty(len(x))
    ranks[order] = np.arange(len(x))
    _, inv, counts = np.unique(x, return_inverse=True, return_counts=True)
    return (np.bincount(inv, weights=ranks) / counts)[inv]


def spearman(x, y) -> float:
    """Spearman's rank correlation (Pearson's of the tie-averaged ranks); NaN when either side is constant."""
    rx, ry = _ranks(np.asarray(x)), _ranks(np.asarray(y))
    rx, ry = rx - rx.mean(), ry - ry.mean()
    den = np.sqrt((rx * rx).sum() * (ry * ry).sum())
    return float((rx * ry).sum() / den) if den > 0 else float("nan")


def alpha_rtg_view(agent, dataset, n_panels: int = 4, n_anchors: int = 300, k: int = 64, max_states: int = 50_000,
                   seed: int = 0) -> tuple[dict, bytes]:
    """Fig. 7 / App. D.3 for one trained run: α̂ against the RTG distribution around fixed states.

    Around each anchor state s (the ``k`` dataset states nearest to it, normalised), the panels scatter the
    first principal component of the neighbours' actions against their RTG, titled with α̂(s), for
    ``n_panels`` anchors spread over α̂'s range. Over ``n_anchors`` random anchors it measures what the
    paper reads off the figure — lower α̂ where the RTG fluctuates more — as Spearman correlations of α̂(s)
    with the neighbours' RTG std and with their mean R̂ − V(s') (the expectile gap Eq. 3 trains on)."""
    import torch

    from .data.trajectories import FlatData

    spec, ln = agent.spec, agent.learner
    flat = FlatData(dataset, agent.normalizer, spec.data.rtg_scale, spec.data.reward_scale, spec.data.frame_stack)
    rng = np.random.default_rng(seed)
    idx = flat.step_index
    if len(idx) > max_states:
        idx = np.sort(rng.choice(idx, max_states, replace=False))
    obs = flat.observations(idx)
    with torch.no_grad():
        o = torch.as_tensor(obs, device=ln.device)
        alpha = np.concatenate([ln.alpha_hat(o[i:i + 4096]).cpu().numpy() for i in range(0, len(o), 4096)])
        has_v = hasattr(ln, "vnet")
        v = np.concatenate([ln.vnet(o[i:i + 4096]).cpu().numpy().reshape(-1) for i in range(0, len(o), 4096)]) \
            if has_v else None
    rtg = flat.rtg[idx].astype(np.float64)
    act = flat.act[idx].astype(np.float64).reshape(len(idx), -1)
    x = obs.reshape(len(idx), -1).astype(np.float32)

    def neighbours(i: int) -> np.ndarray:
        d = ((x - x[i]) ** 2).sum(1)
        return np.argpartition(d, min(k, len(d) - 1))[:k]

    anchors = rng.choice(len(idx), min(n_anchors, len(idx)), replace=False)
    a_alpha, a_std, a_gap = [], [], []
    for i in anchors:
        nb = neighbours(i)
        a_alpha.append(alpha[i])
        a_std.append(rtg[nb].std())
        if has_v:
            a_gap.append(float(np.mean(rtg[nb] - v[nb])))
    stats = {"anchors": len(anchors), "k": k, "states": len(idx),
             "spearman_alpha_vs_rtg_std": spearman(a_alpha, a_std),
             "spearman_alpha_vs_mean_rtg_minus_v": spearman(a_alpha, a_gap) if has_v else None,
             "alpha_mean": float(alpha.mean()), "alpha_std": float(alpha.std())}
    if has_v:  # per transition: does α̂(s) separate returns below V(s) (suboptimal continuations) from the rest?
        gap = rtg - v
        q = np.quantile(gap, [0.25, 0.5, 0.75])
        bins = np.digitize(gap, q)
        stats.update(spearman_alpha_vs_rtg_minus_v_states=spearman(alpha, gap),
                     alpha_by_gap_quartile=[float(alpha[bins == b].mean()) if (bins == b).any() else float("nan")
                                            for b in range(4)])

    plt = _pyplot()
    order = np.argsort(alpha)
    picks = [order[int(q * (len(order) - 1))] for q in np.linspace(0.02, 0.98, n_panels)]
    fig, axes = plt.subplots(1, n_panels, figsize=(3.0 * n_panels, 2.8), sharey=True)
    for ax, i in zip(np.atleast_1d(axes), picks, strict=True):
        nb = neighbours(i)
        a = act[nb] - act[nb].mean(0)
        pc = np.linalg.svd(a, full_matrices=False)[2][0] if a.shape[1] > 1 else np.ones(1)
        ax.scatter(a @ pc, rtg[nb] * spec.data.rtg_scale, s=8, alpha=0.7)
        ax.set_title(f"α̂ = {alpha[i]:.3f}, RTG std {rtg[nb].std() * spec.data.rtg_scale:.3g}", fontsize=8)
        ax.set_xlabel("actions, 1st principal component", fontsize=8)
    np.atleast_1d(axes)[0].set_ylabel("RTG")
    fig.suptitle(f"{spec.suite}/{spec.task} {spec.variant.name}: α̂ and the RTG around {n_panels} states "
                 f"(Spearman α̂ vs RTG std {stats['spearman_alpha_vs_rtg_std']:.2f})", fontsize=9)
    fig.tight_layout()
    return stats, _png(fig, 120)


def fig7_rows(root: Path, out: Path) -> tuple[list[dict], list[Path]]:
    """Fig. 7 for every run under ``root`` with a learned α̂ (qdffdt, dffdt; one figure per run, from its
    checkpoint and its dataset, which must be present locally): a row of :func:`alpha_rtg_view`'s
    statistics per run and ``fig7_<suite>_<task>_<label>_seed<k>.png``."""
    from .api import load
    from .data.sources import load_dataset

    rows, paths = [], []
    for sm in collect_summaries(root):
        if _spec(sm)["variant"]["alpha"] != "learned":
            continue
        agent = load(sm["_dir"])
        stats, png = alpha_rtg_view(agent, load_dataset(agent.spec, agent.suite, allow_collect=False))
        path = out / f"fig7_{sm['suite']}_{sm['task']}_{sm['label']}_seed{sm['seed']}.png".replace("/", "-")
        runs.atomic_write_bytes(path, png)
        paths.append(path)
        rows.append({"suite": sm["suite"], "task": sm["task"], "run": sm["label"], "seed": str(sm["seed"]),
                     "α̂ mean": f"{stats['alpha_mean']:.4f}", "α̂ std": f"{stats['alpha_std']:.4f}",
                     "Spearman(α̂, RTG std)": f"{stats['spearman_alpha_vs_rtg_std']:.3f}",
                     "Spearman(α̂, R̂ − V)": f"{stats['spearman_alpha_vs_mean_rtg_minus_v']:.3f}",
                     "Spearman(α̂, R̂ − V), states": f"{stats['spearman_alpha_vs_rtg_minus_v_states']:.3f}",
                     "α̂ by R̂ − V quartile (low → high)": " / ".join(f"{a:.3f}"
                                                                       for a in stats["alpha_by_gap_quartile"]),
                     "anchors × k": f"{stats['anchors']} × {stats['k']}", "figure": path.name})
    return rows, paths


def _tables(rows_of):
    """A layout builder from a function of the run summaries alone (tables: no figures of their own)."""
    return lambda root, out, last: (rows_of(collect_summaries(root, last)), [])


# layout → (builder(root, out, last) → (rows, the figure files it wrote), caption)
LAYOUTS = {
    "table2": (_tables(table2_rows), "Normalised scores on the D4RL tasks, ours (final evaluation, mean ± std over "
                                     "seeds) beside the paper's Table 2"),
    "table3": (_tables(lambda ss: setting_rows(ss, _alpha_setting, {"alpha"}, "3")),
               "The effect of α̂: QDFFDT with fixed α̂ against learned, ours beside the paper's Table 3"),
    "table8": (_tables(lambda ss: setting_rows(ss, _fusion_setting, {"model.fusion"}, "8")),
               "Addition-based against concatenation-based fusion, ours beside the paper's Table 8"),
    "table9": (_tables(lambda ss: setting_rows(ss, _bellman_setting, {"model.context_len", "train.bellman"}, "9")),
               "Context length K with n-step and 1-step Bellman targets, ours beside the paper's Tables 9 and 10"),
    "fig4": (_tables(lambda ss: variant_rows(ss, FIG4_VARIANTS, "suite")),
             "Fig. 4: sequential-only, immediate-only and fused architectures per domain (mean over its datasets)"),
    "fig5": (_tables(lambda ss: variant_rows(ss, FIG5_VARIANTS, "dataset")),
             "Fig. 5: DT, DT without action tokens and SSDT per dataset"),
    "fig7": (lambda root, out, last: fig7_rows(Path(root), out),
             "Fig. 7: α̂ against the RTG distribution around fixed states, per run with a learned α̂"),
}
FIGURES = {"fig4": "normalised score (mean over datasets)", "fig5": "normalised score"}


def write_layout(root: Path, layout: str, out: Path | None = None, last: int = 1) -> tuple[str, list[Path]]:
    """One of the paper's layouts from the runs under ``root``: ``<layout>.md``, ``.csv`` and ``.tex`` in ``out``.
    ``last``: final scores as the mean of each run's last ``last`` evaluations (:func:`collect_summaries`)."""
    if layout not in LAYOUTS:
        raise UnknownNameError("report layout", layout, LAYOUTS)
    build, caption = LAYOUTS[layout]
    if last > 1:
        caption += f"; final score: the mean of each run's last {last} evaluations"
    out = runs.make_dir(Path(out or root))
    rows, figures = build(root, out, last)
    md = markdown_table(rows)
    paths = [out / f"{layout}.md", out / f"{layout}.csv", out / f"{layout}.tex"] + figures
    runs.atomic_write_text(paths[0], md)
    runs.atomic_write_text(paths[1], to_csv(rows))
    runs.atomic_write_text(paths[2], _latex(rows, caption))
    if layout in FIGURES and rows:
        paths.append(out / f"{layout}.png")
        png = bar_figure(rows, caption.split(":")[0], FIGURES[layout])
        runs.atomic_write_bytes(paths[-1], png)
    return md, paths
