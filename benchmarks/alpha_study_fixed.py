"""The α̂ study's fixed half (issue 30, item 3): read the learned runs of specs/sweeps/alpha_study_toy.toml
and write specs/sweeps/alpha_study_toy_fixed.toml, one option set per alpha_steps whose learned runs are all
finished, with alpha_fixed = the mean over those runs of summary.json's alpha_hat.mean (rounded to 4 places).

    python benchmarks/alpha_study_fixed.py RUNS [--out specs/sweeps/alpha_study_toy_fixed.toml]

RUNS is the sweep's --out. The seeds and every other setting are the learned sweep file's.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

from qdffdt_bench.registry import default_registry
from qdffdt_bench.sweep import expand, load_sweep

LEARNED = Path(__file__).resolve().parents[1] / "specs" / "sweeps" / "alpha_study_toy.toml"


def learned_means(runs: Path) -> dict[int, tuple[float, int]]:
    """alpha_steps → (mean α̂ over its learned runs, runs), for the alpha_steps whose runs are all done."""
    grid = load_sweep(LEARNED).grid
    found: dict[int, list[float | None]] = {}
    for cell in expand(grid, runs, default_registry()):
        steps = cell.spec.value.alpha_steps
        summary = Path(cell.run_dir) / "summary.json"
        value = json.loads(summary.read_text())["alpha_hat"]["mean"] if summary.exists() else None
        found.setdefault(steps, []).append(value)
    return {s: (statistics.fmean(v), len(v)) for s, v in found.items() if v and None not in v}


def write(means: dict[int, tuple[float, int]], seeds: int, out: Path) -> str:
    lines = [
        "# The α̂ study's fixed half (issue 30, item 3), written by benchmarks/alpha_study_fixed.py from the",
        "# learned runs of specs/sweeps/alpha_study_toy.toml: for each value.alpha_steps, α̂ fixed (Table 3's",
        "# --alpha-fixed) at the mean over the learned runs of their summary.json alpha_hat.mean. Everything",
        "# else is the learned half's. Regenerate, run and report: bash benchmarks/alpha_study.sh RUNS",
        'name = "alpha-study-toy-fixed"',
        'description = "Table 3\'s question on stitch-paper: qdffdt with α̂ fixed at the learned runs\' mean"',
        "",
        "[[grid]]",
        'suites = ["toy"]',
        'tasks = ["stitch-paper"]',
        'variants = ["qdffdt"]',
        'presets = ["paper"]',
        f"seeds = {seeds}",
        "options = [",
    ]
    for steps, (mean, n) in means.items():
        lines.append(f'  {{ "value.alpha_steps" = {steps}, alpha_fixed = {round(mean, 4)} }},'
                     f"  # mean α̂ of {n} learned runs: {mean:.6f}")
    lines.append("]")
    text = "\n".join(lines) + "\n"
    out.write_text(text)
    return text


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path)
    ap.add_argument("--out", type=Path, default=LEARNED.with_name("alpha_study_toy_fixed.toml"))
    args = ap.parse_args()
    means = learned_means(args.runs)
    if not means:
        raise SystemExit(f"no alpha_steps of {LEARNED.name} has all its learned runs finished under {args.runs}")
    seeds = load_sweep(LEARNED).grid[0].seeds
    print(write(means, seeds, args.out), end="")


if __name__ == "__main__":
    main()
