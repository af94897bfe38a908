"""The α̂ study's results (issue 30, item 3): `qdffdt-bench report` on the run tree, with P(learned > fixed) per
alpha_steps, copied into OUT; then OUT/alpha_study.{md,csv,png}: per (value.alpha_steps, α̂ learned or fixed) the
final score's mean and IQM with their 95 % CIs (report's stats.csv), α̂ over the dataset's states beside it (mean,
std and IQR = q75 − q25 from each run's summary.json, averaged over the seeds), and P(learned > fixed) with its CI
(report's improvement.csv); the PNG draws score vs alpha_steps, learned vs fixed, and α̂'s spread.

    python benchmarks/alpha_study_plot.py RUNS [--out docs/results/alpha_study] [--last 1] [--matched MATCHED]
        [--compare-steps A,B ...]
"""

from __future__ import annotations

import argparse
import csv
import json
import shlex
import statistics
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from qdffdt_bench.report import collect_summaries, write_report


def runs_by_setting(runs: Path, last: int = 1) -> dict[tuple[int, str], list[dict]]:
    """(alpha_steps, "learned" | "fixed") → the summaries of its runs, read from each run's spec.json (final
    score: the mean of each run's last ``last`` evaluations, as report's)."""
    out: dict[tuple[int, str], list[dict]] = defaultdict(list)
    for s in collect_summaries(runs, last):
        spec = json.loads((Path(s["_dir"]) / "spec.json").read_text())
        out[(spec["value"]["alpha_steps"], spec["variant"]["alpha"])].append(s)
    return dict(sorted(out.items()))


def matched_pairs(groups: dict, matched: Path, last: int) -> dict | None:
    """The seed-matched control (benchmarks/alpha_study_matched.py) against its learned runs: per seed the
    learned run and the run with α̂ fixed at that run's own mean; the fixed runs' mean and IQM with 95 % CIs and
    P(learned > fixed) with its CI (report's bootstrap), and the paired wins / losses / ties with a two-sided
    sign test."""
    from scipy.stats import binomtest

    from qdffdt_bench.report import REPS, _bootstrap, rliable_modules

    fixed = collect_summaries(matched, last) if matched.exists() else []
    if not fixed:
        return None
    steps = {json.loads((Path(m["_dir"]) / "spec.json").read_text())["value"]["alpha_steps"] for m in fixed}
    (a,) = steps
    learned = {s["seed"]: s for s in groups[(a, "learned")]}
    pairs = [(learned[m["seed"]], m) for m in sorted(fixed, key=lambda m: m["seed"]) if m["seed"] in learned]
    x = np.array([[lr["final_score"]] for lr, _ in pairs], float)
    y = np.array([[fx["final_score"]] for _, fx in pairs], float)
    library, metrics = rliable_modules()

    def mean_iqm(v):
        return np.array([metrics.aggregate_mean(v), metrics.aggregate_iqm(v)])

    (lm, li), lci = _bootstrap(library, x, mean_iqm, REPS)
    (fm, fi), fci = _bootstrap(library, y, mean_iqm, REPS)
    p, pci = _bootstrap(library, [x, y], metrics.probability_of_improvement, REPS)
    wins, losses = int((x > y).sum()), int((x < y).sum())
    return {"alpha_steps": a, "pairs": pairs, "n": len(pairs),
            "learned": (lm, lci[0, 0], lci[1, 0], li, lci[0, 1], lci[1, 1]),
            "fixed": (fm, fci[0, 0], fci[1, 0], fi, fci[0, 1], fci[1, 1]), "p": (float(p), *map(float, np.ravel(pci))),
            "wins": wins, "losses": losses, "ties": len(pairs) - wins - losses,
            "sign_p": binomtest(wins, wins + losses).pvalue if wins + losses else 1.0}


def read_csv(path: Path) -> list[dict]:
    return list(csv.DictReader(path.open())) if path.exists() else []


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path)
    ap.add_argument("--out", type=Path, default=Path("docs/results/alpha_study"))
    ap.add_argument("--last", type=int, default=1)
    ap.add_argument("--compare-steps", action="append", default=[], metavar="A,B",
                    help="also P(learned at alpha_steps A > learned at B), in report's improvement table (repeatable)")
    ap.add_argument("--matched", type=Path, default=None,
                    help="the seed-matched control's run tree (benchmarks/alpha_study_matched.py)")
    args = ap.parse_args()
    groups = runs_by_setting(args.runs, args.last)
    steps = sorted({a for a, _ in groups})
    label = {k: v[0]["label"] for k, v in groups.items()}
    pairs = [f"{label[(a, 'learned')]},{label[(a, 'fixed')]}" for a in steps
             if (a, "learned") in label and (a, "fixed") in label]
    between = [tuple(int(v) for v in c.split(",")) for c in args.compare_steps]
    pairs += [f"{label[(a, 'learned')]},{label[(b, 'learned')]}" for a, b in between]
    # report's own files (report.md names the command that ran this script) go straight into --out
    command = shlex.join(["python", "benchmarks/alpha_study_plot.py", *sys.argv[1:]])
    write_report(args.runs, args.last, None, tuple(pairs), out=args.out, command=command)
    stats = {r["variant"]: r for r in read_csv(args.out / "stats.csv") if r["task"]}
    poi = {(r["x"], r["y"]): r for r in read_csv(args.out / "improvement.csv") if r["task"]}

    first = next(iter(groups.values()))[0]
    spec0 = json.loads((Path(first["_dir"]) / "spec.json").read_text())
    success = spec0["eval"]["score"] == "success"
    metric = "success %" if success else "normalised score"
    preset = next((p.split("=", 1)[1] for p in first["label"].split("_") if p.startswith("preset=")), "paper")
    where = f"{first['suite']}/{first['task']}, qdffdt, {preset} preset"
    rows = []
    for (a, mode), ss in groups.items():
        st = stats[label[(a, mode)]]
        ah = [s["alpha_hat"] for s in ss]
        p = poi.get((label[(a, mode)], label.get((a, "fixed")))) if mode == "learned" else None
        rows.append({
            "alpha_steps": a, "alpha": mode, "label": label[(a, mode)], "seeds": len(ss),
            **{k: float(st[k]) for k in ("mean", "mean_ci_low", "mean_ci_high", "iqm", "iqm_ci_low", "iqm_ci_high")},
            "sample_std": statistics.stdev([s["final_score"] for s in ss]) if len(ss) > 1 else 0.0,
            "best_mean": statistics.fmean(s["best_score_during_training"] for s in ss),
            "best_sample_std": statistics.stdev([s["best_score_during_training"] for s in ss]) if len(ss) > 1 else 0.0,
            "alpha_hat_mean": statistics.fmean(h["mean"] for h in ah),
            "alpha_hat_mean_sd_over_seeds": statistics.stdev(h["mean"] for h in ah) if len(ah) > 1 else 0.0,
            "alpha_hat_mean_min_over_seeds": min(h["mean"] for h in ah),
            "alpha_hat_mean_max_over_seeds": max(h["mean"] for h in ah),
            "alpha_hat_std": statistics.fmean(h["std"] for h in ah),
            "alpha_hat_q25": statistics.fmean(h["quantiles"]["q25"] for h in ah),
            "alpha_hat_q75": statistics.fmean(h["quantiles"]["q75"] for h in ah),
            "alpha_hat_iqr": statistics.fmean(h["quantiles"]["q75"] - h["quantiles"]["q25"] for h in ah),
            "p_learned_gt_fixed": float(p["p"]) if p else None,
            "p_ci_low": float(p["p_ci_low"]) if p else None, "p_ci_high": float(p["p_ci_high"]) if p else None,
        })
    with (args.out / "alpha_study.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)

    def ci(r, k, d=1):
        return f"{r[k]:.{d}f} [{r[k + '_ci_low']:.{d}f}, {r[k + '_ci_high']:.{d}f}]"

    command = " ".join(["python", "benchmarks/alpha_study_plot.py", *sys.argv[1:]])
    lines = [f"{where}. Generated by `{command}` (final score: "
             f"{'the last evaluation' if args.last == 1 else f'the mean of the last {args.last} evaluations'}; "
             "95 % CIs: report's stratified bootstrap, 2000 resamples). α̂ columns: over the dataset's states, "
             "averaged over the seeds (fixed: the constant).", "",
             f"| alpha_steps | α̂ | seeds | {metric} mean [95 % CI] | IQM [95 % CI] | ± sample std | best during "
             "training ± sample std | α̂ mean | α̂ std | α̂ IQR (q25–q75) | runs' α̂ means, min–max | "
             "P(learned > fixed) [95 % CI] | significant? |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        p = "" if r["p_learned_gt_fixed"] is None else \
            f"{r['p_learned_gt_fixed']:.2f} [{r['p_ci_low']:.2f}, {r['p_ci_high']:.2f}]"
        sig = "" if r["p_learned_gt_fixed"] is None else \
            ("not significant" if r["p_ci_low"] <= 0.5 <= r["p_ci_high"] else "significant")
        lines.append(f"| {r['alpha_steps']} | {r['alpha']} | {r['seeds']} | {ci(r, 'mean')} | {ci(r, 'iqm')} | "
                     f"{r['sample_std']:.1f} | {r['best_mean']:.1f} ± {r['best_sample_std']:.1f} | "
                     f"{r['alpha_hat_mean']:.4f} | {r['alpha_hat_std']:.4f} | "
                     f"{r['alpha_hat_iqr']:.4f} ({r['alpha_hat_q25']:.3f}–{r['alpha_hat_q75']:.3f}) | "
                     f"{r['alpha_hat_mean_min_over_seeds']:.3f}–{r['alpha_hat_mean_max_over_seeds']:.3f} | "
                     f"{p} | {sig} |")
    m = matched_pairs(groups, args.matched, args.last) if args.matched else None
    if m:
        def c3(t):
            return f"{t[0]:.1f} [{t[1]:.1f}, {t[2]:.1f}]"
        p = m["p"]
        lines += ["", f"Seed-matched control at alpha_steps = {m['alpha_steps']} "
                  "(`benchmarks/alpha_study_matched.py`): "
                  "each seed retrained with α̂ fixed at its own learned run's mean α̂.", "",
                  "| seed | learned: α̂ mean (std over states) | learned: success % | fixed at that mean: success % |",
                  "|---|---|---|---|"]
        for lr, fx in m["pairs"]:
            lines.append(f"| {lr['seed']} | {lr['alpha_hat']['mean']:.4f} ({lr['alpha_hat']['std']:.4f}) | "
                         f"{lr['final_score']:.1f} | {fx['final_score']:.1f} |")
        lines += ["", f"Over the {m['n']} pairs: learned mean {c3(m['learned'])}, IQM {c3(m['learned'][3:])}; "
                  f"fixed (own mean) mean {c3(m['fixed'])}, IQM {c3(m['fixed'][3:])}; P(learned > fixed) "
                  f"{p[0]:.2f} [{p[1]:.2f}, {p[2]:.2f}] "
                  f"({'not significant' if p[1] <= 0.5 <= p[2] else 'significant'}); paired: learned higher in "
                  f"{m['wins']}, lower in {m['losses']}, tied in {m['ties']} "
                  f"(two-sided sign test p = {m['sign_p']:.2f})."]
    if between:
        lines += ["", "Between alpha_steps, learned α̂ (report's P(X > Y) and its 95 % CI):", ""]
        for a, b in between:
            r = poi[(label[(a, "learned")], label[(b, "learned")])]
            lo, hi = float(r["p_ci_low"]), float(r["p_ci_high"])
            lines.append(f"- P(learned at {a} > learned at {b}) = {float(r['p']):.2f} [{lo:.2f}, {hi:.2f}]"
                         f" ({'not significant' if lo <= 0.5 <= hi else 'significant'})")
    (args.out / "alpha_study.md").write_text("\n".join(lines) + "\n")

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.8))
    for i, mode in enumerate(("learned", "fixed")):
        rs = [r for r in rows if r["alpha"] == mode]
        x = np.array([r["alpha_steps"] for r in rs], float) * (1.04 if mode == "fixed" else 1 / 1.04)
        y = np.array([r["mean"] for r in rs])
        err = np.array([[r["mean"] - r["mean_ci_low"] for r in rs], [r["mean_ci_high"] - r["mean"] for r in rs]])
        ax.errorbar(x, y, yerr=err, marker="o", capsize=4, color=f"C{i}",
                    label=f"α̂ {mode}" + (" (at the learned runs' mean)" if mode == "fixed" else " (Eq. 3)"))
        iqr = [[r["alpha_hat_q25"] for r in rs], [r["alpha_hat_q75"] for r in rs]]
        bx.plot(x, [r["alpha_hat_mean"] for r in rs], marker="o", color=f"C{i}", label=f"α̂ {mode}: mean")
        if mode == "learned":
            bx.fill_between(x, iqr[0], iqr[1], color=f"C{i}", alpha=0.2,
                            label="learned: q25–q75 over states (mean over runs)")
            bx.errorbar(x, [r["alpha_hat_mean"] for r in rs], yerr=[r["alpha_hat_std"] for r in rs], fmt="none",
                        color=f"C{i}", capsize=3, alpha=0.6, label="learned: ± std over states")
            for xi, g in zip(x, rs, strict=True):
                seeds_means = [s["alpha_hat"]["mean"] for s in groups[(g["alpha_steps"], "learned")]]
                bx.scatter([xi * 0.97] * len(seeds_means), seeds_means, s=10, color="grey", zorder=3,
                           label="learned: each run's mean" if xi == x[0] else None)
    if m:
        f = m["fixed"]
        ax.errorbar([m["alpha_steps"] * 1.09], [f[0]], yerr=[[f[0] - f[1]], [f[2] - f[0]]], marker="s", capsize=4,
                    color="C2", linestyle="none", label="α̂ fixed at each run's own mean (seed-matched)")
    if success:
        ax.set_ylim(-5, 122)
    else:  # room above the highest interval for the P annotations
        lo_, hi_ = ax.get_ylim()
        ax.set_ylim(lo_, hi_ + 0.25 * (hi_ - lo_))
    top = ax.get_ylim()[1] - 0.15 * (ax.get_ylim()[1] - ax.get_ylim()[0])
    for r in rows:
        if r["p_learned_gt_fixed"] is not None:
            ax.annotate(f"P={r['p_learned_gt_fixed']:.2f}\n[{r['p_ci_low']:.2f}, {r['p_ci_high']:.2f}]",
                        (r["alpha_steps"], top), ha="center", va="bottom", fontsize=7)
    n = sorted({r["seeds"] for r in rows})
    ax.set(xscale="log", xlabel="value.alpha_steps", ylabel=f"final {metric}",
           title=f"{where}: mean and 95 % CI, {'/'.join(map(str, n))} seeds; P(learned > fixed) above")
    bx.set(xscale="log", xlabel="value.alpha_steps", ylabel="α̂ over the dataset's states", ylim=(0.25, 1.02),
           title="α̂ over the dataset's states")
    ax.set_xticks(steps, [str(s) for s in steps])
    bx.set_xticks(steps, [str(s) for s in steps])
    for a_ in (ax, bx):
        a_.xaxis.set_minor_formatter(NullFormatter())
        a_.grid(alpha=0.3)
        a_.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.15), ncol=2)
    ax.title.set_fontsize(9)
    fig.tight_layout()
    fig.savefig(args.out / "alpha_study.png", dpi=110)
    print((args.out / "alpha_study.md").read_text(), end="")


if __name__ == "__main__":
    main()
