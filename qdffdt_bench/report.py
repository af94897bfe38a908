"""Tables and plots generated from run outputs, never typed by hand (DESIGN §6.10).

``report DIR`` finds every ``summary.json`` under DIR and renders, per (suite, task, label),
mean ± std over seeds of the final score and of the best-during-training score (labelled as
such), as Markdown and CSV, plus per (suite, task) one learning-curve plot (score against
training steps) and one loss plot (BC, critic, q_mean from metrics.jsonl; V and alpha losses from
value.jsonl). The per-run α̂ histogram (alpha_hist.json / .png) is drawn here too.
"""

from __future__ import annotations

import csv
import io
import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from . import runs
from .scores import mean_std


def collect_summaries(root: Path) -> list[dict]:
    rows = []
    for p in sorted(Path(root).rglob("summary.json")):
        s = json.loads(p.read_text())
        s["_dir"] = str(p.parent)
        rows.append(s)
    return rows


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
                    "behavior_score": ss[0].get("behavior", {}).get("behavior"),
                    "steps": ss[0]["steps"], "episodes": ss[0]["episodes"], "stand_in": ss[0]["stand_in"]})
    return out


def to_markdown(rows: list[dict]) -> str:
    lines = ["| suite | task | variant | seeds | final score | best during training | behaviour policy | data score "
             "| steps |", "|---|---|---|---|---|---|---|---|---|"]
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


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _png(fig, dpi: int) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    _pyplot().close(fig)
    return buf.getvalue()


def alpha_histogram(values: np.ndarray, title: str) -> tuple[dict, bytes]:
    """α̂ over the dataset's states: (numbers for alpha_hist.json, the PNG's bytes)."""
    counts, edges = np.histogram(values, bins=20, range=(0.0, 1.0))
    q = np.quantile(values, [0.05, 0.25, 0.5, 0.75, 0.95])
    stats = {"bin_edges": edges.tolist(), "counts": counts.tolist(), "mean": float(values.mean()),
             "std": float(values.std()), "min": float(values.min()), "max": float(values.max()),
             "quantiles": dict(zip(["q05", "q25", "q50", "q75", "q95"], q.tolist(), strict=True)),
             "frac_below_0.9": float((values < 0.9).mean())}
    fig, ax = _pyplot().subplots(figsize=(5, 3))
    ax.bar(edges[:-1], counts, width=np.diff(edges), align="edge", edgecolor="black")
    ax.set(xlabel="α̂(s) (weight of the sequence branch)", ylabel="dataset states", title=title)
    fig.tight_layout()
    return stats, _png(fig, 100)


def plot_curves(summaries: list[dict], out_dir: Path) -> list[Path]:
    """One PNG per (suite, task): mean eval score vs training step per variant (±std band)."""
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
            mean = np.array([np.mean(per_step[st]) for st in steps])
            std = np.array([np.std(per_step[st]) for st in steps])
            ax.plot(steps, mean, label=f"{label} (n={len(seed_curves)})")
            ax.fill_between(steps, mean - std, mean + std, alpha=0.15)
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
                    ax.plot(steps, mean, label=label)
            xlabel = "update (stage 1-2)" if title.startswith(("V", "alpha")) else "training step"
            ax.set(title=title, xlabel=xlabel)
        axes[0][0].legend(fontsize=6)
        fig.suptitle(f"{suite}/{task}: losses (mean over seeds)")
        fig.tight_layout()
        path = Path(out_dir) / f"losses_{suite}_{task}.png"
        runs.atomic_write_bytes(path, _png(fig, 100))
        paths.append(path)
    return paths


def write_report(root: Path) -> tuple[str, list[Path]]:
    summaries = collect_summaries(root)
    rows = aggregate(summaries)
    md = to_markdown(rows)
    runs.atomic_write_text(Path(root) / "report.md", md)
    runs.atomic_write_text(Path(root) / "report.csv", to_csv(rows))
    if not summaries:
        return md, []
    return md, plot_curves(summaries, root) + plot_losses(summaries, root)
