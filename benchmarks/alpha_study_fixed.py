"""The α̂ study's fixed half (issue 30, item 3): read the learned runs of a learned-α̂ sweep file (default
plugins/qdffdt_toy/sweeps/alpha_study_toy.toml) and write its fixed twin (``<stem>_fixed.toml`` beside it), one
option set per alpha_steps whose learned runs are all finished, with alpha_fixed = the mean over those runs of
summary.json's alpha_hat.mean (rounded to 4 places).

    python benchmarks/alpha_study_fixed.py RUNS [--learned plugins/qdffdt_maze/sweeps/alpha_study_maze2d.toml]
        [--out FILE]

RUNS is the sweep's --out. The suite, task, preset, seeds and every other setting are the learned file's.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

from qdffdt_bench.contract.registry import default_registry
from qdffdt_bench.run.sweep import expand, load_sweep

LEARNED = Path(__file__).resolve().parents[1] / "plugins" / "qdffdt_toy" / "sweeps" / "alpha_study_toy.toml"


def learned_means(runs: Path, learned: Path = LEARNED) -> dict[int, tuple[float, int]]:
    """alpha_steps → (mean α̂ over its learned runs, runs), for the alpha_steps whose runs are all done."""
    grid = load_sweep(learned).grid
    found: dict[int, list[float | None]] = {}
    for cell in expand(grid, runs, default_registry()):
        steps = cell.spec.value.alpha_steps
        summary = Path(cell.run_dir) / "summary.json"
        value = json.loads(summary.read_text())["alpha_hat"]["mean"] if summary.exists() else None
        found.setdefault(steps, []).append(value)
    return {s: (statistics.fmean(v), len(v)) for s, v in found.items() if v and None not in v}


def write(means: dict[int, tuple[float, int]], learned: Path, out: Path) -> str:
    sweep = load_sweep(learned)
    if len(sweep.grid) != 1:
        raise SystemExit(f"{learned}: expected one [[grid]] (the learned half), found {len(sweep.grid)}")
    g = sweep.grid[0]
    def q(x: object) -> str:  # TOML's basic strings and arrays of them read as JSON's
        return json.dumps(x, ensure_ascii=False)
    what = sweep.description.split(":")[0] + ": qdffdt with α̂ fixed at the learned runs' mean"
    lines = [
        "# The α̂ study's fixed half (issue 30, item 3), written by benchmarks/alpha_study_fixed.py from the",
        f"# learned runs of {learned.name}: for each value.alpha_steps, α̂ fixed (Table 3's",
        "# --alpha-fixed) at the mean over the learned runs of their summary.json alpha_hat.mean. Everything",
        "# else is the learned half's. Regenerate, run and report: see benchmarks/alpha_study.sh",
        f"name = {q(sweep.name + '-fixed')}",
        f"description = {q(what)}",
        "",
        "[[grid]]",
        f"suites = {q(list(g.suites))}",
        *([f"tasks = {q(list(g.tasks))}"] if g.tasks else []),
        f"variants = {q(list(g.variants))}",
        f"presets = {q(list(g.presets))}",
        *([f"seeds = {g.seeds}"] if g.seeds is not None else []),
        "options = [",
    ]
    learned_options = {o["value.alpha_steps"]: o for o in g.options if "value.alpha_steps" in o}
    for steps, (mean, n) in means.items():
        # the learned option set's other keys too: only α̂ differs between the two halves
        rest = "".join(f", {q(k)} = {json.dumps(v)}" for k, v in learned_options.get(steps, {}).items()
                       if k != "value.alpha_steps")
        lines.append(f'  {{ "value.alpha_steps" = {steps}{rest}, alpha_fixed = {round(mean, 4)} }},'
                     f"  # mean α̂ of {n} learned runs: {mean:.6f}")
    lines.append("]")
    text = "\n".join(lines) + "\n"
    out.write_text(text)
    return text


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path)
    ap.add_argument("--learned", type=Path, default=LEARNED, help="the learned-α̂ sweep file")
    ap.add_argument("--out", type=Path, help="default: <learned stem>_fixed.toml beside it")
    args = ap.parse_args()
    out = args.out or args.learned.with_name(args.learned.stem + "_fixed.toml")
    means = learned_means(args.runs, args.learned)
    if not means:
        raise SystemExit(f"no alpha_steps of {args.learned.name} has all its learned runs finished under {args.runs}")
    print(write(means, args.learned, out), end="")


if __name__ == "__main__":
    main()
