"""The runs under a directory and the plain tables of them: ``report DIR``'s report.md / report.csv rows
(mean ± sample std over seeds per suite, task and label), and the Markdown and CSV writers every table uses."""

from __future__ import annotations

import csv
import io
import os
from collections import defaultdict
from pathlib import Path

import numpy as np

from ..run.scores import seed_spread, seeds_cell
from ..store import runs
from ..store.summary import BEHAVIOR, BEST, DATA_KINDS, DATA_SCORE, EPISODES, FINAL, SEEDS, STAND_IN, STEPS, behavior_of
from ..util import files
from ..util.errors import BenchError
from ..util.progress import num
from .names import namer


def _walk(root: Path):
    """(directory, its file names) under ``root``, following symbolic links, each real directory once (a link
    cycle, or two links to one run, is walked once)."""
    seen = set()
    for d, dirs, names in os.walk(root, followlinks=True):
        real = os.path.realpath(d)
        if real in seen:
            dirs[:] = []
            continue
        seen.add(real)
        yield Path(d), names


def collect_summaries(root: Path, last: int = 1) -> list[dict]:
    """Every run's summary under ``root``, following symbolic links: a directory of links to several sweeps'
    outputs reports them together (e.g. Table 2 over each suite's cpu sweep). With ``last`` > 1 each summary's
    ``final_score`` becomes :func:`mean_of_last` of its eval.jsonl (``final_evals``: how many it averaged)."""
    found = [d / "summary.json" for d, names in _walk(root) if "summary.json" in names]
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
            s[FINAL.field], s["final_evals"] = mean_of_last(p.parent / runs.RunDir.EVAL, last)
        rows.append(s)
    return rows


def unfinished_runs(root: Path) -> list[str]:
    """Run directories under ``root`` without a summary.json (stopped or still training): one line each, with
    the last step evaluated of the spec's train.steps, so a table's runs are never silently fewer."""
    out = []
    for p, names in _walk(root):
        if "spec.json" in names and "summary.json" not in names:
            try:
                total = files.read_json(p / "spec.json", dict).get("train", {}).get("steps")
                evals = runs.read_jsonl(p / runs.RunDir.EVAL)
            except BenchError:
                total, evals = None, []
            last = max((e["step"] for e in evals), default=None)
            at = f"last evaluated at policy step {last} of {total}" if last is not None else \
                f"no evaluation yet (of {total} steps)"
            out.append(f"{p.relative_to(root) if p.is_relative_to(root) else p}: unfinished, {at}")
    return sorted(out)


def mean_of_last(eval_path: Path, n: int) -> tuple[float, int]:
    """A run's final score as the mean of its last ``n`` evaluations, (1/k) Σ_{i=E−k+1..E} score_i with
    k = min(n, E) of its E evaluations (``score_mean`` of each eval.jsonl row, in step order), and k."""
    evals = sorted(runs.read_jsonl(eval_path), key=lambda e: e["step"])
    if not evals:
        raise BenchError(f"{eval_path}: no evaluations to average (--last {n})")
    tail = evals[-n:]
    return float(np.mean([e["score_mean"] for e in tail])), len(tail)


def aggregate(summaries: list[dict]) -> list[dict]:
    """report.csv's rows: per suite, task and label, the seeds' final and best scores (mean, sample std and the
    "mean ± std" cell) and the cell's data score, behaviour score, steps, episodes and data kind (its first run's:
    one spec, one dataset), each under its column's key (``store.summary``'s columns)."""
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for s in summaries:
        groups[(s["suite"], s["task"], s["label"])].append(s)
    out = []
    for (suite, task, label), ss in sorted(groups.items()):
        row = {"suite": suite, "task": task, "variant": label, SEEDS.key: len(ss)}
        scores = {col: [s[col.field] for s in ss] for col in (FINAL, BEST)}
        for col, xs in scores.items():  # the CSV's order: every mean and std, then the cells
            row[f"{col.key}_mean"], row[f"{col.key}_std"] = seed_spread(xs)
        row |= {col.key: seeds_cell(xs) for col, xs in scores.items()}
        first = ss[0]
        row |= {DATA_SCORE.key: first[DATA_SCORE.field], BEHAVIOR.key: behavior_of(first),
                STEPS.key: first[STEPS.field], EPISODES.key: first[EPISODES.field],
                STAND_IN.key: first[STAND_IN.field]}
        out.append(row)
    return out


def to_markdown(rows: list[dict], last: int = 1, names: dict[str, str] | None = None) -> str:
    """report.md's table of :func:`aggregate`'s rows; ``names``: label → the name its row shows
    (``names.display_names``; the label itself where absent), each named with its label below the table."""
    show = namer(names)
    final = FINAL.header if last == 1 else f"{FINAL.header} (mean of the last {last} evaluations)"
    cols = ["suite", "task", "variant", SEEDS.header, final, BEST.header, BEHAVIOR.header, DATA_SCORE.header,
            STEPS.header]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        task = r["task"] + (f" ({DATA_KINDS[True]} data)" if r[STAND_IN.key] else "")
        cells = [r["suite"], task, show(r["variant"]), str(r[SEEDS.key]), r[FINAL.key], r[BEST.key],
                 num(r[BEHAVIOR.key]), num(r[DATA_SCORE.key]), str(r[STEPS.key])]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("\n± is the sample std over seeds (ddof = 1); a cell of one seed has none, and a run without a "
                 "score is left out of its cell (counted beside it).")
    lines += label_legend({r["variant"] for r in rows}, names or {})
    return "\n".join(lines) + "\n"


def label_legend(labels: set[str], names: dict[str, str]) -> list[str]:
    """The lines that name each shown method's run label (report.csv's ``variant``, what ``--compare`` takes)."""
    named = sorted((names[lb], lb) for lb in labels if names.get(lb, lb) != lb and "=" in lb)  # overrides only
    return ["", "Run labels: " + "; ".join(f"{n} = `{lb}`" for n, lb in named) + "."] if named else []


def to_csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return buf.getvalue()


def markdown_table(rows: list[dict]) -> str:
    """A Markdown table of string-valued rows (the columns: the first row's keys)."""
    cols = list(rows[0]) if rows else ["dataset"]
    out = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    out += ["| " + " | ".join(r[c] for c in cols) + " |" for r in rows]
    return "\n".join(out) + "\n"


def _spec(summary: dict) -> dict:
    """The resolved spec a run was trained from (its ``spec.json``): layouts read structure from it, not labels."""
    return files.read_json(Path(summary["_dir"]) / "spec.json", dict)


def _budget(spec: dict) -> str:
    """A run's training and evaluation budget in one phrase, read from its spec.json."""
    t, m, v, e = spec["train"], spec["model"], spec["value"], spec["eval"]
    stages = ""  # the V and α stages before the policy's: only a learned α̂ has them (the trainer runs no V else)
    if spec["variant"]["alpha"] == "learned":
        stages = f", V {v['v_steps']} / α̂ {v['alpha_steps']} steps"
    warmup = f" ({t['warmup_steps']} of them warm-up)" if t.get("warmup_steps") else ""
    every = f" every {t['eval_every']} steps" if t["eval_every"] < t["steps"] else " at the end"
    return (f"{t['steps']} steps{warmup}, batch {t['batch_size']}, lr {t.get('lr', '?'):g}, K {m['context_len']}, "
            f"width {m['embed_dim']}{stages}; {e['episodes']} evaluation episodes{every}")


def _summary_budget(s: dict, why: str) -> str:
    return f"{s.get('steps', '?')} steps; {s.get('episodes', '?')} evaluation episodes ({why})"


def provenance(summaries: list[dict], command: str | None = None, last: int = 1, layout: bool = False) -> str:
    """The lines a generated table opens with (a result names its command, budget and data in the file
    itself): the command that wrote it, how many runs, each label's budget (:func:`_budget`, labels with the same
    budget together), each dataset (a local stand-in or not) and what a run's final score is (``last``). ``layout``:
    the table is a paper layout, which takes only the runs its rows name (the budgets are those of every run under
    the root). A run without a readable spec.json is described by its summary: a run tree is data."""
    lines = [f"Generated by `{command}`." if command else "Generated by `qdffdt-bench report`."]
    if not summaries:
        return lines[0] + " No runs.\n\n"
    budgets: dict[str, set[str]] = defaultdict(set)
    for s in summaries:
        path = Path(s["_dir"]) / "spec.json"
        if not path.exists():
            budget = _summary_budget(s, "no spec.json")
        else:
            try:
                budget = _budget(_spec(s))
            except (BenchError, KeyError, TypeError, ValueError):
                budget = _summary_budget(s, "spec.json unreadable")
        budgets[budget].add(str(s.get("label")))
    data = {(s.get("dataset_id") or f"{s['suite']}/{s['task']}", s.get(STAND_IN.field)) for s in summaries}
    lines.append(f"Its root holds {len(summaries)} runs (the layout takes those its rows name)." if layout
                 else f"{len(summaries)} runs.")
    lines += [f"Budget: {b} ({', '.join(sorted(labels))})." for b, labels in sorted(budgets.items())]
    lines.append("Data: " + ", ".join(f"`{d}` ({DATA_KINDS.get(kind, DATA_KINDS[None])})"
                                       for d, kind in sorted(data, key=str)) + ".")
    lines.append("Final score: each run's last evaluation." if last == 1
                 else f"Final score: the mean of each run's last {last} evaluations.")
    return " ".join(lines) + "\n\n"
