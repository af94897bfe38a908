"""The evaluation protocol's layouts: the same weights scored under every rule, and what the critic did.

``report DIR --layout rules`` reads each run's eval.jsonl (its headline score and ``rules``: ``eval.rules``, or
``rescore``'s rescore.jsonl for a kept checkpoint) and lays out, per dataset, method and rule, the score at every
evaluated step (mean over seeds with its 95 % bootstrap CI), and the paired difference of each rule from
Algorithm 1's argmax on the same seeds (so a rule's gain is measured on the same weights and env seeds).
``--layout critic`` sets, per step, the critic's min-Q′ at the evaluation's start states beside the discounted
return those episodes then collected (calibration), the spread of min-Q′ over the candidates beside the
critic's TD error (√ of its loss), how the picks spread over the candidates, and ‖∇(λ·BC)‖ / ‖∇(w·Q)‖.

A method is named as every other table names it (``names.method_label``): the variant's paper name and the
overrides of its run label that change what it trains or how it is scored, e.g. ``QDFFDT (preset=cpu,
train.q_ramp_steps=2000)``; labels that differ only in what a run records beside its headline (``eval.rules``,
kept checkpoints) are one method, their runs pooled by seed.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

from ..run.scores import mean_std
from ..specs.schema import RULES
from ..store import runs
from ..util import files
from ..util.plots import draw_curve
from ..util.plots import png as _png
from ..util.plots import pyplot as _pyplot
from .names import method_label
from .stats import seed_ci
from .tables import _spec

# the rules in the order the tables list them (the schema's); "target X" rows (each target alone) follow
RULE_ORDER = RULES


def rule_scores(eval_row: dict, headline: str) -> dict[str, float]:
    """One evaluation's scores by rule: the headline under its own rule, every rule of ``rules``, and each target
    of ``per_target`` alone as ``target X`` (one candidate, conditioned on X)."""
    out = {headline: float(eval_row["score_mean"])}
    for rule, res in (eval_row.get("rules") or {}).items():
        out[rule] = float(res["score_mean"])
    per = (eval_row.get("rules") or {}).get("per_target", {}).get("per_target") or eval_row.get("per_target") or []
    for row in per:
        out[f"target {row['target']:g}"] = float(row["score_mean"])
    return out


def _headline_rule(spec: dict) -> str:
    """The rule a run's own score was made by: a Q variant's eval.selection, the first target otherwise."""
    return spec["eval"].get("selection", "argmax") if spec["variant"]["q_learning"] else "first"


def _runs_by_method(summaries: list[dict]) -> dict[tuple[str, str], list[tuple[dict, dict]]]:
    """(dataset, method) → [(summary, spec)] in seed order; dataset is ``suite/task``."""
    groups: dict[tuple[str, str], list[tuple[dict, dict]]] = defaultdict(list)
    for sm in sorted(summaries, key=lambda s: s["seed"]):
        spec = _spec(sm)
        groups[(f"{sm['suite']}/{sm['task']}", method_label(sm["label"], sm["variant"]))].append((sm, spec))
    return dict(sorted(groups.items()))


def step_scores(summaries: list[dict]) -> dict[tuple[str, str], dict[str, dict[int, dict[int, float]]]]:
    """(dataset, method) → rule → step → seed → score, from every run's eval.jsonl and rescore.jsonl (a rescored
    checkpoint's rules are added to its step's, never replacing what training recorded)."""
    out: dict[tuple[str, str], dict[str, dict[int, dict[int, float]]]] = {}
    for key, members in _runs_by_method(summaries).items():
        table: dict[str, dict[int, dict[int, float]]] = defaultdict(lambda: defaultdict(dict))
        for sm, spec in members:
            d, own = Path(sm["_dir"]), _headline_rule(spec)
            for row in runs.read_jsonl(d / runs.RunDir.EVAL):
                for rule, score in rule_scores(row, own).items():
                    table[rule][row["step"]][sm["seed"]] = score
            for row in runs.read_jsonl(d / "rescore.jsonl"):
                for rule, score in rule_scores(row, own).items():
                    table[rule][row["step"]].setdefault(sm["seed"], score)
        out[key] = table
    return out


def _rule_key(rule: str) -> tuple:
    if rule in RULE_ORDER:
        return (RULE_ORDER.index(rule), 0.0)
    return (len(RULE_ORDER), -float(rule.split()[-1]) if rule.startswith("target ") else 0.0)


def _cell(values: list[float]) -> str:
    """mean [95 % CI] over seeds; below two seeds the mean alone and the seed count (no interval of one)."""
    if not values:
        return "—"
    m = float(np.mean(values))
    return f"{m:.1f} {seed_ci(values)}" if len(values) > 1 else f"{m:.1f} (1 seed)"


def rules_rows(summaries: list[dict], out: Path) -> tuple[list[dict], list[Path]]:
    """``--layout rules``: per dataset, method and rule, the score at every step (mean [95 % CI] over seeds) and
    the paired difference from argmax at the last step; plus ``rules_<suite>_<task>.png`` (each method a panel,
    each rule a curve, ± the sample std over seeds)."""
    table = step_scores(summaries)
    steps = sorted({st for t in table.values() for r in t.values() for st in r})
    rows = []
    for (dataset, method), by_rule in table.items():
        for rule in sorted(by_rule, key=_rule_key):
            per_step = by_rule[rule]
            row = {"dataset": dataset, "method": method, "rule": rule,
                   "seeds": str(max((len(v) for v in per_step.values()), default=0))}
            row.update({f"step {st}": _cell(list(per_step.get(st, {}).values())) for st in steps})
            row["last step − argmax (paired)"] = _paired(by_rule, rule, max(per_step) if per_step else None)
            rows.append(row)
    return rows, _plot_rules(table, out)


def _paired(by_rule: dict[str, dict[int, dict[int, float]]], rule: str, step: int | None) -> str:
    """mean over seeds of (rule − argmax) at ``step`` on the seeds both have, with its 95 % bootstrap CI."""
    if rule == "argmax" or "argmax" not in by_rule or step is None:
        return "—"
    a, b = by_rule[rule].get(step, {}), by_rule["argmax"].get(step, {})
    diffs = [a[s] - b[s] for s in sorted(a) if s in b]
    if not diffs:
        return "—"
    return _cell(diffs)


def _plot_rules(table: dict, out: Path) -> list[Path]:
    plt = _pyplot()
    paths = []
    for dataset in sorted({d for d, _ in table}):
        methods = [(m, t) for (d, m), t in table.items() if d == dataset]
        fig, axes = plt.subplots(1, len(methods), figsize=(4.2 * len(methods), 3.4), squeeze=False, sharey=True)
        for ax, (method, by_rule) in zip(axes[0], methods, strict=True):
            for rule in sorted(by_rule, key=_rule_key):
                if rule.startswith("target "):
                    continue  # each target alone is in the table; the figure keeps the rules legible
                steps = sorted(by_rule[rule])
                mean = [mean_std(list(by_rule[rule][st].values()))[0] for st in steps]
                line = draw_curve(ax, steps, mean, label=rule)  # the CIs are in rules.md: bands would hide the rules
                line.set_color(f"C{RULE_ORDER.index(rule) % 10}")  # one colour per rule in every panel
            ax.set(title=method, xlabel="training step")
            ax.legend(fontsize=7)
        axes[0][0].set_ylabel("score (mean over seeds)")
        fig.suptitle(f"{dataset}: the same weights under each evaluation rule")
        fig.tight_layout()
        name = "rules_" + dataset.replace("/", "_") + ".png"
        path = files.under(out, name, what="plot name (from summary.json's suite/task)")
        files.atomic_write_bytes(path, _png(fig, 110))
        paths.append(path)
    return paths


def critic_rows(summaries: list[dict], out: Path) -> tuple[list[dict], list[Path]]:
    """``--layout critic``: per dataset, Q method and evaluated step, means over seeds of the critic's
    diagnostics (eval.jsonl's ``critic``, the nearest logged metrics.jsonl row for the TD error and gradients);
    plus ``critic_<suite>_<task>.png``: calibration (min-Q′ at the start states against the discounted return) and
    the candidates' Q spread against the TD error, per step."""
    rows: list[dict] = []
    curves: dict[str, dict[str, list[tuple[int, float, float, float, float]]]] = defaultdict(dict)
    for (dataset, method), members in _runs_by_method(summaries).items():
        per_step: dict[int, list[tuple[dict, dict]]] = defaultdict(list)
        for sm, _ in members:
            d = Path(sm["_dir"])
            metrics = runs.read_jsonl(d / runs.RunDir.METRICS)
            for row in runs.read_jsonl(d / runs.RunDir.EVAL):
                if row.get("critic"):
                    near = min(metrics, key=lambda m: abs(m["step"] - row["step"]), default={})
                    per_step[row["step"]].append((row["critic"], near))
        for step in sorted(per_step):
            cs, ms = zip(*per_step[step], strict=True)
            picks = np.sum([c["picks"] for c in cs], axis=0)
            share = picks / max(int(picks.sum()), 1)
            q0, ret = _num(c.get("q_start_mean") for c in cs), _num(c.get("return_discounted_mean") for c in cs)
            spread = _num(c.get("q_spread_mean") for c in cs)
            td = _num(np.sqrt(m["critic_loss"]) if "critic_loss" in m else None for m in ms)
            curves[dataset].setdefault(method, []).append((step, q0, ret, spread, td))
            rows.append({
                "dataset": dataset, "method": method, "step": str(step), "seeds": str(len(cs)),
                "min-Q′(s₀, a₀)": _mean(c.get("q_start_mean") for c in cs),
                "discounted return": _mean(c.get("return_discounted_mean") for c in cs),
                "candidates' Q spread": _mean((c.get("q_spread_mean") for c in cs), 3),
                "critic TD error (√loss)": _mean((np.sqrt(m["critic_loss"]) if "critic_loss" in m else None
                                                  for m in ms), 3),
                "most-picked share": f"{float(share.max()):.2f}",
                "candidates picked ≥ 5 %": str(int((share >= 0.05).sum())),
                "‖∇λBC‖": _mean((m.get("grad_bc") for m in ms), 3), "‖∇wQ‖": _mean((m.get("grad_q") for m in ms), 3),
            })
    return rows, _plot_critic(curves, out)


def _num(values) -> float:
    xs = [float(v) for v in values if v is not None]
    return float(np.mean(xs)) if xs else float("nan")


def targets_rows(summaries: list[dict]) -> list[dict]:
    """``--layout targets``: per dataset, the evaluation's targets (``eval.targets``, the agent's reward units)
    beside the dataset's own episode returns at ``eval.target_quantiles`` (the summary's
    ``data_return_quantiles``; ``q1`` is the best episode), and how many targets lie above that best episode:
    a target no episode reached asks the policy to extrapolate its RTG conditioning."""
    rows: dict[tuple[str, str, str], dict] = {}
    for s in summaries:
        q = s.get("data_return_quantiles")
        key = (s["suite"], s["task"], str(s.get("dataset_id")))
        if not q or key in rows:
            continue
        targets = [float(t) for t in _spec(s)["eval"]["targets"]]
        best = q.get("q1")
        rows[key] = {"suite": s["suite"], "task": s["task"],
                     "dataset": f"{s.get('dataset_id')}{' (stand-in)' if s.get('stand_in') else ''}",
                     "targets": ", ".join(f"{t:g}" for t in targets),
                     "data returns (quantile: return)": ", ".join(
                         f"{k[1:]}: {v:.4g}" for k, v in sorted(q.items(), key=lambda kv: -float(kv[0][1:]))),
                     "targets above the best episode": "—" if best is None else
                     f"{sum(t > best for t in targets)} of {len(targets)}",
                     "first target / best episode": f"{targets[0] / best:.2f}" if best and best > 0 else "—"}
    return [rows[k] for k in sorted(rows)]


def _plot_critic(curves: dict, out: Path) -> list[Path]:
    plt = _pyplot()
    paths = []
    for dataset, methods in sorted(curves.items()):
        fig, (cal, rank) = plt.subplots(1, 2, figsize=(10, 3.6))
        for i, (method, pts) in enumerate(sorted(methods.items())):
            steps, q0, ret, spread, td = (np.array(v) for v in zip(*sorted(pts), strict=True))
            color = f"C{i % 10}"
            cal.plot(steps, q0, "o-", color=color, label=f"{method}: min-Q′(s₀, a₀)")
            cal.plot(steps, ret, "s--", color=color, alpha=0.7, label=f"{method}: discounted return")
            rank.plot(steps, spread, "o-", color=color, label=f"{method}: candidates' Q spread")
            rank.plot(steps, td, "s--", color=color, alpha=0.7, label=f"{method}: TD error (√loss)")
        cal.set(title="calibration at the start states", xlabel="training step")
        rank.set(title="can the critic rank the candidates?", xlabel="training step", yscale="log")
        for ax in (cal, rank):
            ax.legend(fontsize=6)
        fig.suptitle(f"{dataset}: the critic in evaluation (means over seeds)")
        fig.tight_layout()
        path = files.under(out, "critic_" + dataset.replace("/", "_") + ".png", what="plot name (from suite/task)")
        files.atomic_write_bytes(path, _png(fig, 110))
        paths.append(path)
    return paths


def _mean(values, digits: int = 2) -> str:
    m = _num(values)
    return "—" if np.isnan(m) else f"{m:.{digits}f}"


__all__ = ["RULE_ORDER", "critic_rows", "rule_scores", "rules_rows", "step_scores", "targets_rows"]
