"""The paper's layouts of our runs (``report DIR --layout``, docs/sweeps.md): Table 2 beside the paper's numbers,
the ablation Tables 3, 8 and 9-10, Figs. 4, 5 and 7, each as Markdown, CSV and LaTeX (and a bar chart for the
figures). What the paper calls a suite's datasets, the domain heading over them and whether its runs are Table 2's
are the suite's to say (:class:`qdffdt_bench.contract.suite.Suite`'s ``paper_*`` hooks): the layouts name no suite."""

from __future__ import annotations

import csv
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..contract.registry import default_registry
from ..contract.suite import Suite
from ..run.scores import seed_spread
from ..store.summary import BEST, DATA_KINDS, FINAL, SEEDS, STAND_IN
from ..util import files
from ..util.errors import PluginError, UnknownNameError
from ..util.plots import png as _png
from ..util.plots import pyplot as _pyplot
from .analysis import fig7_rows
from .names import FIG_NAMES, display_names, label_keys
from .protocol import critic_rows, rules_rows, targets_rows
from .stats import ci_cell as _ci_cell
from .stats import seed_ci as _seed_ci
from .tables import _spec, collect_summaries, markdown_table, provenance, to_csv

PAPER_DIR = Path(__file__).resolve().parents[1] / "paper"  # the paper's own tables (package data)


def suite_of(name: str) -> Suite:
    """The installed suite ``name`` (the registry's), which says what the paper calls its datasets and where its
    runs go. Runs of a suite no installed plugin provides (kept after their plugin was removed, or whose suite
    cannot be imported without its simulator's extra) still lay out, with the defaults of
    :class:`~qdffdt_bench.contract.suite.Suite`: a run tree is data, whatever made it."""
    registry = default_registry()
    if name in registry.suites:
        try:
            return registry.suite(name, require=False)  # naming needs no simulator
        except PluginError:
            pass
    unknown = Suite()
    unknown.name = name
    return unknown


def paper_of(summary: dict) -> dict:
    """What the paper calls a run's dataset and domain, and whether its runs are Table 2's: the summary's own
    record (``paper``, written at training time, so a run tree lays out without its plugin), else the installed
    suite's answer (runs trained before the record was kept)."""
    rec = summary.get("paper")
    if isinstance(rec, dict) and {"dataset", "domain", "in_table2"} <= set(rec):
        return rec
    suite = suite_of(summary["suite"])
    return {"dataset": suite.paper_dataset_name(summary["task"]), "domain": suite.paper_domain,
            "in_table2": suite.in_table2}


def paper_dataset_name(suite: str, task: str) -> str:
    """Our (suite, task) as the paper's tables spell it, as the suite says (``Suite.paper_dataset_name``): e.g.
    hopper-medium-replay → hopper-m-r, maze2d umaze → maze2d-u, kitchen mixed → kitchen-mixed."""
    return suite_of(suite).paper_dataset_name(task)


def paper_rows(table: str) -> list[dict]:
    """The paper's own numbers for ``table`` (``qdffdt_bench/paper/table<N>.csv``, transcribed from the paper)."""
    with open(PAPER_DIR / f"table{table}.csv") as f:
        return [r for r in csv.DictReader(f) if r["table"] == table]


def _cell(mean: float | str | None, std: float | str | None) -> str:
    """``mean ± std``; a missing value is "—", never a zero."""
    if mean in (None, ""):
        return "—"
    return f"{float(mean):.1f}" + ("" if std in (None, "") else f" ± {float(std):.1f}")



def seed_cells(ss: list[dict]) -> dict[str, str]:
    """A layout's cells for one of our settings over its seeds' summaries ``ss``: the final score (mean ± sample
    std), its 95 % CI, the best during training, the seeds and the data kind, under their columns' headers."""
    finals = [s[FINAL.field] for s in ss]
    return {FINAL.header: _cell(*seed_spread(finals)), "95 % CI": _seed_ci(finals),
            BEST.header: _cell(*seed_spread([s[BEST.field] for s in ss])), SEEDS.header: str(len(ss)),
            STAND_IN.header: DATA_KINDS[bool(ss[0][STAND_IN.field])]}


def paper_cells(p: dict, seeds: str) -> dict[str, str]:
    """The same cells for one of the paper's rows ``p`` (its mean ± std on D4RL; no CI, no best-during-training)."""
    return {FINAL.header: _cell(p["mean"], p["std"]), "95 % CI": "—", BEST.header: "—", SEEDS.header: seeds,
            STAND_IN.header: "D4RL"}


def table2_rows(summaries: list[dict]) -> list[dict]:
    """Table 2's layout, long form: per dataset (in the paper's order), our variants (final score mean ± std
    over seeds, best during training, seeds, data provenance), then the paper's methods (marked as such). Runs
    of a suite whose runs are another table's (``Suite.in_table2``; the toy's are Table 1's) are left out; our
    datasets the paper's table does not list go under their suite's ``paper_domain``."""
    named = {(s["suite"], s["task"]): paper_of(s) for s in summaries}
    mine = [s for s in summaries if named[(s["suite"], s["task"])]["in_table2"]]
    by_cell: dict[tuple, list[dict]] = defaultdict(list)
    for s in mine:
        by_cell[(s["suite"], s["task"], s["label"])].append(s)
    names = display_names(mine)
    by_dataset: dict[str, list[tuple]] = defaultdict(list)
    for cell in sorted(by_cell):
        by_dataset[named[cell[:2]]["dataset"]].append(cell)
    paper = paper_rows("2")
    order = list(dict.fromkeys([p["dataset"] for p in paper] + sorted(by_dataset)))
    rows = []
    for dataset in order:
        first = by_dataset[dataset][0] if by_dataset.get(dataset) else None
        domain = next((p["domain"] for p in paper if p["dataset"] == dataset),
                      named[first[:2]]["domain"] if first else "")
        for cell in by_dataset.get(dataset, []):
            rows.append({"dataset": dataset, "domain": domain, "method": names[cell[2]],
                         "source": "ours", **seed_cells(by_cell[cell])})
        if dataset in by_dataset:  # the paper's numbers beside ours, for the datasets we ran
            for p in (p for p in paper if p["dataset"] == dataset):
                rows.append({"dataset": dataset, "domain": domain, "method": p["method"], "source": "paper, Table 2",
                             **paper_cells(p, "5" if p["method"] == "QDFFDT" else "—")})
    return rows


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


def _fmt(x: float) -> str:
    return f"{x:g}"


def _differs_only_in(spec: dict, summary: dict, keys: set[str]) -> bool:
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


def setting_rows(summaries: list[dict], setting: Callable[[dict], str | None], keys: set[str],
                 table: str) -> list[dict]:
    """A paper ablation table in long form: per dataset (the paper's order first), each setting of ours that
    ``setting(spec)`` names (final score mean ± std over seeds, best during training, seeds, data provenance),
    then the paper's rows of ``table`` for that dataset, marked as the paper's. A run is part of the table
    when ``setting`` names it and its label overrides nothing but ``keys`` (the table's factor) and its
    preset; datasets we did not run are left out."""
    groups: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for sm in summaries:
        spec = _spec(sm)
        name = setting(spec) if _differs_only_in(spec, sm, keys) else None
        if name is not None:
            groups[(paper_of(sm)["dataset"], name)].append(sm)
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
            rows.append({"dataset": dataset, "domain": domain, "setting": name, "source": "ours",
                         **seed_cells(groups[(dataset, name)])})
        for p in (p for p in paper if p["dataset"] == dataset):
            rows.append({"dataset": dataset, "domain": domain, "setting": p["method"],
                         "source": f"paper, Table {table}", **paper_cells(p, "5")})
    return rows


FIG4_VARIANTS = ("dt", "rc-mlp", "dffdt", "qrc-transformer", "qrc-mlp", "qdffdt")
FIG5_VARIANTS = ("dt", "dt-noact", "ssdt")


def variant_rows(summaries: list[dict], variants: tuple[str, ...], group: str) -> list[dict]:
    """Per ``group`` ("suite": Fig. 4's domains, averaged over their datasets; "dataset": Fig. 5's panels) and
    variant at its spec's own settings (a run label of the variant and at most its preset: no ``--set``, no
    ``--alpha-fixed``): the mean over the group's datasets of the per-dataset final mean, the mean of their
    std over seeds, datasets and seeds. Missing cells are "—"."""
    per: dict[tuple[str, str, str], list[float]] = defaultdict(list)
    for sm in summaries:
        spec = _spec(sm)
        name = spec["variant"]["name"]
        if name not in variants or not _differs_only_in(spec, sm, set()):
            continue
        dataset = paper_of(sm)["dataset"]
        per[(sm["suite"] if group == "suite" else dataset, dataset, name)].append(sm[FINAL.field])
    groups = sorted({g for g, _, _ in per})
    rows = []
    for g in groups:
        for name in variants:
            cells = [(d, xs) for (gg, d, n), xs in per.items() if gg == g and n == name]
            if not cells:
                rows.append({"group": g, "method": FIG_NAMES[name], "score": "—", "95 % CI": "—", "datasets": "0",
                             "seeds": "—"})
                continue
            cells = [(d, [x for x in xs if x is not None]) for d, xs in cells]  # a run without a score: left out
            means = [(m, sd) for m, sd in (seed_spread(xs) for _, xs in cells if xs) if m is not None]
            sds = [sd for _, sd in means if sd is not None]
            # the mean over datasets' CI: seeds resampled within each dataset (needs as many seeds in each)
            same = len({len(xs) for _, xs in cells}) == 1 and all(xs for _, xs in cells)
            rows.append({"group": g, "method": FIG_NAMES[name],
                         "score": _cell(float(np.mean([m for m, _ in means])) if means else None,
                                        float(np.mean(sds)) if sds and len(sds) == len(means) else None),
                         "95 % CI": _ci_cell(np.array([xs for _, xs in cells], float).T) if same else "—",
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


def _tables(rows_of: Callable[[list[dict]], list[dict]]):
    """A layout builder from a function of the run summaries alone (tables: no figures of their own)."""
    return lambda summaries, out: (rows_of(summaries), [])


# layout → (builder(the runs' summaries, out) → (rows, the figure files it wrote), caption)
LAYOUTS = {
    "table2": (_tables(table2_rows), "Normalised scores on the D4RL tasks, ours (final evaluation, mean ± std over "
                                     "seeds, the mean's 95 % bootstrap CI) beside the paper's Table 2"),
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
    "fig7": (fig7_rows,
             "Fig. 7: α̂ against the RTG distribution around fixed states, per run with a learned α̂"),
    "rules": (rules_rows, "The same weights under each evaluation rule: score per step, mean and 95 % bootstrap CI "
                          "over seeds, and each rule's paired difference from argmax"),
    "targets": (_tables(targets_rows), "Where the evaluation's targets lie against each dataset's own episode "
                                       "returns (its quantiles; q1 is the best episode)"),
    "critic": (critic_rows, "What the critic did in evaluation: min-Q′ at the start states against the return "
                            "collected, the candidates' Q spread against the TD error, the picks, the gradients"),
}
FIGURES = {"fig4": "normalised score (mean over datasets)", "fig5": "normalised score"}


def write_layout(root: Path, layout: str, out: Path | None = None, last: int = 1,
                 command: str | None = None) -> tuple[str, list[Path]]:
    """One of the paper's layouts from the runs under ``root``: ``<layout>.md``, ``.csv`` and ``.tex`` in ``out``.
    ``last``: final scores as the mean of each run's last ``last`` evaluations (:func:`collect_summaries`).
    The Markdown opens with the command, the runs' budgets and their data (:func:`provenance`)."""
    if layout not in LAYOUTS:
        raise UnknownNameError("report layout", layout, LAYOUTS)
    build, caption = LAYOUTS[layout]
    if last > 1:
        caption += f"; final score: the mean of each run's last {last} evaluations"
    out = files.make_dir(Path(out or root))
    summaries = collect_summaries(root, last)  # once: the layout's rows and its first line read the same runs
    rows, figures = build(summaries, out)
    md = provenance(summaries, command, last, layout=True) + markdown_table(rows)
    paths = [out / f"{layout}.md", out / f"{layout}.csv", out / f"{layout}.tex"] + figures
    files.atomic_write_text(paths[0], md)
    files.atomic_write_text(paths[1], to_csv(rows))
    files.atomic_write_text(paths[2], _latex(rows, caption))
    if layout in FIGURES and rows:
        paths.append(out / f"{layout}.png")
        png = bar_figure(rows, caption.split(":")[0], FIGURES[layout])
        files.atomic_write_bytes(paths[-1], png)
    return md, paths
