"""The toy plugin's own commands, mounted by the core as ``qdffdt-bench toy ...``:

    qdffdt-bench toy probe ROOT     # P(up at D) of every finished one-hot toy run under ROOT

Nothing heavy is imported here: the program imports this module at start-up to mount it.
"""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.console import Console

app = typer.Typer(no_args_is_help=True, help="The stitching toy: probes of trained policies.")
console = Console()


def probe_rows(root: Path) -> list[dict]:
    """One row per (task, run label): P(up at D) for each history × R̂_D, mean ± std over its seeds, and the
    runs' final success rate."""
    import numpy as np

    from qdffdt_bench.plugin import read_summary

    from .probe import p_up_at_d

    groups: dict[tuple[str, str], list[tuple[dict, float]]] = {}
    for summary in sorted(root.glob("toy/*/*/seed*/summary.json")):
        run = summary.parent
        spec = json.loads((run / "spec.json").read_text())
        if spec["options"].get("observation") != "onehot":
            continue
        score = read_summary(summary)["final_score"]
        groups.setdefault((spec["task"], run.parent.name), []).append((p_up_at_d(run), score))
    rows = []
    for (task, label), runs in groups.items():
        row = {"task": task, "run": label, "seeds": str(len(runs))}
        for key in runs[0][0]:
            vals = np.array([p[key] for p, _ in runs])
            row[f"P(up|{key})"] = f"{vals.mean():.2f} ± {vals.std(ddof=1) if len(vals) > 1 else 0.0:.2f}"
        scores = np.array([s for _, s in runs])
        row["success %"] = f"{scores.mean():.1f} ± {scores.std(ddof=1) if len(scores) > 1 else 0.0:.1f}"
        rows.append(row)
    return rows


@app.command("probe")
def probe(root: Path = typer.Argument(..., help="A directory of toy runs (e.g. a sweep's --out)."),
          ) -> None:
    """P(up at D) of each trained policy for the histories [B, C, D] and [I, J, D] crossed with R̂_D = 10 and 1
    (a rollout conditioned on 20 reaches D after A-B-C with R̂_D = 10); writes probe.md and probe.csv in ROOT."""
    from qdffdt_bench.plugin import BenchError, atomic_write_text, fail, markdown_table, to_csv

    try:
        rows = probe_rows(root) if root.is_dir() else []
    except BenchError as exc:  # e.g. a checkpoint refused by the weights-only loader
        fail(exc)
    if not rows:
        fail(BenchError(f"{root}: no finished one-hot toy runs (toy/<task>/<run>/seed<N>/summary.json)"))
    md = markdown_table(rows)
    atomic_write_text(root / "probe.md", md)
    atomic_write_text(root / "probe.csv", to_csv(rows))
    console.print(md, highlight=False, soft_wrap=True)
    console.print(f"written: {root / 'probe.md'}, {root / 'probe.csv'}", highlight=False)
