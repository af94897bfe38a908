"""Report layouts from a synthetic run tree: the paper's Table 2 rows beside ours, Markdown, CSV and LaTeX."""

import csv
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from qdffdt_bench.cli import app
from qdffdt_bench.report import paper_dataset_name, paper_rows


def summary(suite, task, label, seed, final, best, stand_in=True):
    return {"suite": suite, "task": task, "variant": label.split("_")[0], "label": label, "seed": seed,
            "final_score": final, "best_score_during_training": best, "data_score_mean": 10.0, "behavior": {},
            "steps": 100, "episodes": 10, "stand_in": stand_in, "metric": "normalized"}


def test_every_column_of_a_runs_table_is_a_summary_field():
    """The tables of runs (report.md / .csv, the layouts, the CLI) name summary fields by the columns declared
    beside RunSummary: each column reads a field the summary has, no two share a header or a CSV key, every
    ``eval.score`` a spec may choose has a metric name, and report.csv's columns are the declared keys."""
    from typing import get_args

    from qdffdt_bench.report import aggregate
    from qdffdt_bench.specs.schema import EvalSpec
    from qdffdt_bench.store.summary import BEST, COLUMNS, FINAL, METRICS, RunSummary

    assert {c.field for c in COLUMNS} <= set(RunSummary.model_fields)
    assert len({c.header for c in COLUMNS}) == len({c.key for c in COLUMNS}) == len(COLUMNS)
    assert set(get_args(EvalSpec.model_fields["score"].annotation)) == set(METRICS)
    row = aggregate([summary("mujoco", "hopper-medium", "dt", k, 10.0 * k, 20.0) for k in range(3)])[0]
    assert set(row) == {"suite", "task", "variant"} | {c.key for c in COLUMNS if c.field not in ("metric",)} | {
        f"{c.key}_{m}" for c in (FINAL, BEST) for m in ("mean", "std")}
    assert row[FINAL.key] == "10.0 ± 10.0" and row[BEST.key] == "20.0 ± 0.0"


def spec(name, alpha_fixed=None, fusion="add", K=5, bellman="nstep"):
    """The fields of a run's spec.json the ablation layouts read (single-branch variants fix α̂, as ours do)."""
    fixed = alpha_fixed if alpha_fixed is not None else {"dt": 1.0, "dt-noact": 1.0, "ssdt": 1.0, "rc-mlp": 0.0,
                                                         "qrc-mlp": 0.0, "qrc-transformer": 1.0}.get(name)
    return {"variant": {"name": name, "alpha": "learned" if fixed is None else "fixed", "alpha_fixed": fixed,
                        "q_learning": name.startswith("q")},
            "model": {"fusion": fusion, "context_len": K, "embed_dim": 64},
            "train": {"bellman": bellman, "steps": 100, "batch_size": 64, "eval_every": 100, "lr": 3e-4,
                      "warmup_steps": 0},
            "value": {"v_steps": 20, "alpha_steps": 10}, "eval": {"episodes": 10}}


def write_tree(root, rows, specs=None):
    for i, s in enumerate(rows):
        d = root / s["suite"] / s["task"] / s["label"] / f"seed{s['seed']}"
        d.mkdir(parents=True)
        (d / "summary.json").write_text(json.dumps(s))
        if specs is not None:
            (d / "spec.json").write_text(json.dumps(specs[i]))
        x = s["final_score"]
        row = {"step": 100, "score_mean": x, "return_mean": x, "returns": [x], "scores": [x]}
        (d / "eval.jsonl").write_text(json.dumps(row) + "\n" if x is not None else "")


def test_paper_names_and_the_transcribed_table():
    assert paper_dataset_name("mujoco", "hopper-medium-replay") == "hopper-m-r"
    assert paper_dataset_name("maze2d", "umaze") == "maze2d-u"
    assert paper_dataset_name("antmaze", "large-play") == "antmaze-l-p"
    assert paper_dataset_name("kitchen", "mixed") == "kitchen-mixed"
    assert {r["dataset"] for r in paper_rows("2") if r["domain"] == "Kitchen"} == {"kitchen-partial", "kitchen-mixed"}
    rows = paper_rows("2")
    assert len(rows) == 22 * 11  # 22 datasets × 11 methods, as printed in the paper
    qdffdt = {r["dataset"]: (r["mean"], r["std"]) for r in rows if r["method"] == "QDFFDT"}
    assert qdffdt["hopper-m-r"] == ("102.7", "0.5") and qdffdt["maze2d-l"] == ("198.9", "13.0")
    assert [r["mean"] for r in rows if r["dataset"] == "antmaze-l-p" and r["method"] == "LSDT"] == [""]


def test_table2_layout_puts_our_cells_beside_the_papers(tmp_path):
    runs = tmp_path / "runs"
    write_tree(runs, [summary("mujoco", "hopper-medium-replay", "qdffdt_preset=cpu", 0, 4.0, 6.0),
                      summary("mujoco", "hopper-medium-replay", "qdffdt_preset=cpu", 1, 6.0, 8.0),
                      summary("maze2d", "umaze", "dt_preset=smoke", 0, 30.0, 31.0),
                      summary("antmaze", "large-play", "qdffdt", 0, 50.0, 55.0, stand_in=False),
                      summary("kitchen", "mixed", "dt_preset=cpu", 0, 20.0, 25.0),
                      summary("kitchen", "complete", "dt_preset=cpu", 0, 50.0, 50.0),
                      summary("kitchen", "mixed", "qdffdt_eval.rules=['first']_preset=cpu_train.lambda_bc=0.3", 0,
                              20.0, 25.0),
                      summary("toy", "stitch", "qdffdt", 0, 100.0, 100.0)])  # Table 1's, not Table 2's
    # the runs of several sweeps reported together through a directory of links to them
    (tmp_path / "together").mkdir()
    (tmp_path / "together" / "sweep-a").symlink_to(runs)
    (tmp_path / "together" / "same-again").symlink_to(runs)  # reached twice: counted once
    res = CliRunner().invoke(app, ["report", str(tmp_path / "together"), "--layout", "table2", "--out",
                                   str(tmp_path / "tables")])
    assert res.exit_code == 0, res.output
    rows = list(csv.DictReader((tmp_path / "tables" / "table2.csv").open()))
    assert list(rows[0]) == ["dataset", "domain", "method", "source", "final score", "95 % CI", "best during training",
                             "seeds", "data"]
    ours = {(r["dataset"], r["method"]): r for r in rows if r["source"] == "ours"}
    # two seeds, 4 and 6: the bootstrap means are 4, 5 or 6, so the mean's 95 % CI spans both seeds
    # the method: the variant's paper name and the overrides that change the run (not eval.rules, which only adds
    # scores beside the headline, or train.keep_checkpoints)
    assert ("kitchen-mixed", "QDFFDT (preset=cpu, train.lambda_bc=0.3)") in ours
    assert ours[("hopper-m-r", "QDFFDT (preset=cpu)")] == {
        "dataset": "hopper-m-r", "domain": "Gym", "method": "QDFFDT (preset=cpu)", "source": "ours",
        "final score": "5.0 ± 1.4", "95 % CI": "[4.0, 6.0]", "best during training": "7.0 ± 1.4", "seeds": "2",
        "data": "local stand-in"}
    assert ours[("antmaze-l-p", "QDFFDT")]["95 % CI"] == "—"  # one seed: no interval
    assert ours[("antmaze-l-p", "QDFFDT")]["data"] == "Minari/D4RL"
    paper = [r for r in rows if r["source"] == "paper, Table 2"]
    assert {r["dataset"] for r in paper} == {"hopper-m-r", "maze2d-u", "antmaze-l-p", "kitchen-mixed"}  # where we ran
    assert len(paper) == 4 * 11
    assert ours[("kitchen-mixed", "DT (preset=cpu)")]["domain"] == "Kitchen"
    assert ours[("kitchen-complete", "DT (preset=cpu)")]["domain"] == "Kitchen"  # not in the paper's table
    assert not any(r["dataset"] == "stitch" for r in rows)
    assert next(r for r in paper if r["dataset"] == "hopper-m-r" and r["method"] == "QDFFDT")["final score"] == \
        "102.7 ± 0.5"
    assert next(r for r in paper if r["dataset"] == "antmaze-l-p" and r["method"] == "LSDT")["final score"] == "—"
    assert [r["dataset"] for r in rows][0] == "hopper-m-r"  # the paper's order: Gym, Maze2D, AntMaze, ...
    md = (tmp_path / "tables" / "table2.md").read_text()
    assert ("| hopper-m-r | Gym | QDFFDT (preset=cpu) | ours | 5.0 ± 1.4 | [4.0, 6.0] | 7.0 ± 1.4 | 2 | "
            "local stand-in |") in md
    tex = (tmp_path / "tables" / "table2.tex").read_text()
    assert "\\begin{tabular}{lllllllll}" in tex and "5.0 $\\pm$ 1.4" in tex and "train.lambda\\_bc=0.3" in tex
    assert "lambda_bc" not in tex  # underscores escaped
    bad = CliRunner().invoke(app, ["report", str(runs), "--layout", "tabel2"])
    assert bad.exit_code == 2 and "unknown report layout 'tabel2'. Did you mean: table2" in bad.output


def test_ablation_tables_read_each_runs_spec(tmp_path):
    """table3 (fixed vs learned α̂), table8 (add vs cat) and table9 (K × Bellman) group runs by what their
    spec.json says, list ours first in the paper's row order, then the paper's rows for the same datasets."""
    runs = tmp_path / "runs"
    rows, specs = [], []
    for seed in (0, 1):
        for label, sp, score in (("qdffdt", spec("qdffdt"), 80.0), ("qdffdt_alpha=0.5", spec("qdffdt", 0.5), 60.0),
                                 ("qdffdt_alpha=0", spec("qdffdt", 0.0), 40.0), ("dffdt", spec("dffdt"), 1.0)):
            rows.append(summary("antmaze", "medium-play", label, seed, score + seed, score))
            specs.append(sp)
        for label, sp in (("qdffdt", spec("qdffdt", K=20)), ("qdffdt_model.fusion=cat", spec("qdffdt", fusion="cat",
                                                                                                  K=20))):
            rows.append(summary("mujoco", "hopper-medium-replay", label, seed, 10.0 + seed, 12.0))
            specs.append(sp)
        for label, sp in (("qdffdt_model.context_len=5", spec("qdffdt", K=5, bellman="1step")),
                          ("qdffdt_model.context_len=10_train.bellman=nstep", spec("qdffdt", K=10))):
            rows.append(summary("mujoco", "halfcheetah-medium", label, seed, 30.0, 31.0))
            specs.append(sp)
    write_tree(runs, rows, specs)
    out = tmp_path / "tables"
    for layout in ("table3", "table8", "table9"):
        res = CliRunner().invoke(app, ["report", str(runs), "--layout", layout, "--out", str(out)])
        assert res.exit_code == 0, res.output
    t3 = list(csv.DictReader((out / "table3.csv").open()))
    ours = [(r["setting"], r["final score"], r["seeds"]) for r in t3 if r["source"] == "ours"
            and r["dataset"] == "antmaze-m-p"]
    assert ours == [("QDFFDT(α̂=0)", "40.5 ± 0.7", "2"), ("QDFFDT(α̂=0.5)", "60.5 ± 0.7", "2"),
                    ("QDFFDT", "80.5 ± 0.7", "2")]  # the paper's row order; dffdt is not part of Table 3
    assert next(r for r in t3 if r["setting"] == "QDFFDT(α̂=0)")["95 % CI"] == "[40.0, 41.0]"  # seeds 40 and 41
    paper = [r for r in t3 if r["source"] == "paper, Table 3"]
    # hopper's default qdffdt runs are QDFFDT's cell there; the cat and K/Bellman runs are not Table 3's
    assert [(r["dataset"], r["setting"]) for r in t3 if r["dataset"] != "antmaze-m-p"] == [("hopper-m-r", "QDFFDT")]
    assert len(paper) == 6
    assert next(r for r in paper if r["setting"] == "QDFFDT(α̂=1)")["final score"] == "95.0 ± 1.6"
    t8 = list(csv.DictReader((out / "table8.csv").open()))
    assert [(r["dataset"], r["setting"], r["source"]) for r in t8] == [  # the paper's datasets first
        ("hopper-m-r", "QDFFDT(add)", "ours"), ("hopper-m-r", "QDFFDT(cat)", "ours"),
        ("hopper-m-r", "QDFFDT(add)", "paper, Table 8"), ("hopper-m-r", "QDFFDT(cat)", "paper, Table 8"),
        ("antmaze-m-p", "QDFFDT(add)", "ours")]
    # the Markdown names its command, runs, budgets (labels with the same budget together) and data
    head = (out / "table8.md").read_text().split("\n\n")[0]
    assert head.startswith(f"Generated by `qdffdt-bench report {runs} --layout table8 --out {out}`. "
                           "Its root holds 16 runs (the layout takes those its rows name). ")
    assert "Budget: 100 steps, batch 64, lr 0.0003, K 20, width 64, V 20 / α̂ 10 steps; 10 evaluation episodes at the " \
        "end (qdffdt, qdffdt_model.fusion=cat)." in head
    assert "Budget: 100 steps, batch 64, lr 0.0003, K 5, width 64, V 20 / α̂ 10 steps; 10 evaluation episodes at the " \
        "end (dffdt, qdffdt, qdffdt_model.context_len=5)." in head
    # α̂ fixed: no V or α stage runs (the trainer's stages 1-2 are a learned α̂'s), so the budget names none
    assert "width 64; 10 evaluation episodes at the end (qdffdt_alpha=0, qdffdt_alpha=0.5)." in head
    from qdffdt_bench.report.tables import _budget

    warm = spec("dt")
    warm["train"].update(steps=250, warmup_steps=100, eval_every=250)
    assert _budget(warm) == "250 steps (100 of them warm-up), batch 64, lr 0.0003, K 5, width 64; 10 evaluation " \
        "episodes at the end"
    assert "Data: `antmaze/medium-play` (local stand-in), " in head and head.endswith("last evaluation.")
    t9 = list(csv.DictReader((out / "table9.csv").open()))
    assert [r["setting"] for r in t9 if r["source"] == "ours" and r["dataset"] == "halfcheetah-m"] == [
        "QDFFDT(K=10 n-step)", "QDFFDT(K=5 1-step)"]
    assert len([r for r in t9 if r["source"] != "ours"]) == 6  # halfcheetah-m only: Table 10's rows are not ours
    from qdffdt_bench.report import label_keys

    assert label_keys("qdffdt_alpha=0.5_preset=cpu_train.lambda_bc=0.3", "qdffdt") == {"alpha", "preset",
                                                                                       "train.lambda_bc"}


def test_a_table_shows_method_names_and_falls_back_to_labels_where_two_would_read_alike():
    """Markdown tables show a label as its method (paper name + the overrides that change training or scoring);
    two labels that differ only in what they record (eval.rules, kept checkpoints) keep their labels."""
    from qdffdt_bench.report import display_names

    runs = [{"label": "qt_eval.rules=['first']_preset=cpu_train.keep_checkpoints=True", "variant": "qt"},
            {"label": "dt_preset=cpu_train.lr=0.001", "variant": "dt"},
            {"label": "qdffdt_eval.rules=['first']_preset=cpu", "variant": "qdffdt"},
            {"label": "qdffdt_preset=cpu", "variant": "qdffdt"}]
    labels = [r["label"] for r in runs]
    assert display_names(runs) == {labels[0]: "QT (preset=cpu)", labels[1]: "DT (preset=cpu, train.lr=0.001)",
                                   labels[2]: labels[2], labels[3]: labels[3]}


def test_figure_layouts_average_each_domain_and_draw_bars(tmp_path):
    """fig4: per domain, the mean over its datasets of each variant at its own settings (runs with --set or
    --alpha-fixed are left out), missing variants as "—"; fig5 per dataset; each with a PNG."""
    runs = tmp_path / "runs"
    rows, specs = [], []
    for task, base in (("umaze", 10.0), ("medium", 30.0)):
        for name, bonus in (("dt", 0.0), ("qdffdt", 20.0)):
            for seed in (0, 1, 2):
                rows.append(summary("maze2d", task, f"{name}_preset=smoke", seed, base + bonus + seed, 0.0))
                specs.append(spec(name))
    rows.append(summary("maze2d", "umaze", "qdffdt_alpha=0.5_preset=smoke", 0, 999.0, 0.0))
    specs.append(spec("qdffdt", 0.5))
    for name, score in (("dt", 5.0), ("dt-noact", 7.0), ("ssdt", 9.0)):
        rows.append(summary("mujoco", "hopper-medium-replay", f"{name}_preset=cpu", 0, score, score))
        specs.append(spec(name))
    write_tree(runs, rows, specs)
    out = tmp_path / "figs"
    for layout in ("fig4", "fig5"):
        res = CliRunner().invoke(app, ["report", str(runs), "--layout", layout, "--out", str(out)])
        assert res.exit_code == 0, res.output
        assert (out / f"{layout}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    f4 = {(r["group"], r["method"]): r for r in csv.DictReader((out / "fig4.csv").open())}
    assert f4[("maze2d", "DT")]["score"] == "21.0 ± 1.0" and f4[("maze2d", "DT")]["datasets"] == "2"
    assert f4[("maze2d", "QDFFDT")]["score"] == "41.0 ± 1.0"  # the α̂ = 0.5 run (999) is not QDFFDT's cell
    # the mean over the two datasets' CI, seeds resampled within each dataset: inside [20, 22], around 21
    low, high = map(float, f4[("maze2d", "DT")]["95 % CI"].strip("[]").split(","))
    assert 20.0 <= low < 21.0 < high <= 22.0
    assert f4[("mujoco", "DT")]["95 % CI"] == "—"  # one seed
    assert f4[("maze2d", "RC-MLP")]["score"] == "—" and ("mujoco", "SSDT") not in f4  # SSDT: not in Fig. 4
    assert f4[("mujoco", "DT")]["score"] == "5.0"  # one seed: no spread
    f5 = [(r["group"], r["method"], r["score"]) for r in csv.DictReader((out / "fig5.csv").open())]
    assert ("hopper-m-r", "DT (remove actions)", "7.0") in f5 and ("maze2d-u", "SSDT", "—") in f5


def test_spearman_rank_correlation():
    import math

    from qdffdt_bench.report import spearman

    assert spearman([1, 2, 3, 4], [10, 20, 30, 45]) == 1.0 and spearman([1, 2, 3], [3, 2, 1]) == -1.0
    assert spearman([1, 1, 2, 3], [5, 5, 6, 7]) == 1.0  # ties share their rank
    assert abs(spearman([1, 2, 3, 4, 5], [2, 1, 4, 3, 5]) - 0.8) < 1e-12  # 1 − 6·Σd²/(n(n²−1)) = 1 − 6·4/120
    assert math.isnan(spearman([1, 1, 1], [1, 2, 3]))


# ------------------------------------------------------------------------------------ reliable statistics (rliable)
HOPPER_REF = (-20.27, 3234.3)  # D4RL's hopper references: the normalised scores below come from these returns


def real_run(root, suite, task, label, seed, evals, every=100, episodes=10):
    """One run directory as a finished run leaves it for ``report``: eval.jsonl with one row per evaluation in
    the shape ``evaluate`` returns it (per-episode returns, successes and scores, their means, the step), and
    summary.json with every key ``api.train_one`` writes (final = the last evaluation, best = the highest).
    ``evals``: the evaluations' mean scores; each one's episode scores spread around it, their mean exactly it."""
    d = root / suite / task / label / f"seed{seed}"
    d.mkdir(parents=True)
    lo, hi = HOPPER_REF
    rows = []
    for i, score in enumerate(evals):
        scores = [score + dev for dev in (-2.0, 2.0) * (episodes // 2)]
        returns = [lo + sc / 100.0 * (hi - lo) for sc in scores]
        rows.append({"return_mean": sum(returns) / episodes, "returns": returns, "score_mean": sum(scores) / episodes,
                     "scores": scores, "step": every * (i + 1), "successes": [False] * episodes})
    (d / "eval.jsonl").write_text("".join(json.dumps(r, sort_keys=True) + "\n" for r in rows))
    final, best = rows[-1], max(rows, key=lambda r: r["score_mean"])
    alpha = {"frac_below_0.9": 0.0, "max": 1.0, "mean": 1.0, "min": 1.0, "std": 0.0,
             "quantiles": {q: 1.0 for q in ("q05", "q25", "q50", "q75", "q95")}}
    (d / "summary.json").write_text(json.dumps({
        "suite": suite, "task": task, "variant": label.split("_")[0], "label": label, "seed": seed,
        "spec_hash": "875bb7bc805ee2d1", "final_score": final["score_mean"], "final_return": final["return_mean"],
        "best_score_during_training": best["score_mean"], "best_step": best["step"], "steps": every * len(evals),
        "final_per_target": None, "final_success_rate": 0.0, "episodes": episodes, "metric": "normalized",
        "data_score_mean": 16.3, "data_score_max": 98.0, "dataset_id": f"qdffdt/{suite}/{task}-v0", "stand_in": True,
        "alpha_hat_mean": 1.0, "alpha_hat": alpha, "train_wall_s": 1.0, "precision": {"eval": "fp32", "train": "fp32"},
        "behavior": {}, "total_wall_s": 1.5}, indent=2))


def stats_rows(path):
    return {(r["task"], r["variant"]): r for r in csv.DictReader(path.open())}


TASKS = ("hopper-medium-replay", "walker2d-medium-replay", "halfcheetah-medium-replay")
PNG = b"\x89PNG\r\n\x1a\n"


def test_report_bootstrap_cis_hold_the_true_mean_and_the_iqm_is_the_hand_value(tmp_path):
    """qdffdt's final scores are drawn from N(60, 10²), 10 seeds on each of 3 tasks (numpy seed 0): every 95 %
    CI of the mean holds 60, and pooling the tasks narrows it. dt's are fixed values whose IQM is worked by hand."""
    rng = np.random.default_rng(0)
    root = tmp_path / "runs"
    for task in TASKS:
        for seed in range(10):
            real_run(root, "mujoco", task, "qdffdt_preset=cpu", seed, [30.0, float(rng.normal(60.0, 10.0))])
    dt = {TASKS[0]: [0, 10, 20, 30, 40, 50, 60, 1000], TASKS[1]: [5, 15, 25, 35, 45, 55, 65, 75]}
    for task, scores in dt.items():
        for seed, score in enumerate(scores):
            real_run(root, "mujoco", task, "dt_preset=cpu", seed, [float(score)])
    res = CliRunner().invoke(app, ["report", str(root)])
    assert res.exit_code == 0, res.output
    rows = stats_rows(root / "stats.csv")
    widths = []
    for task in (*TASKS, ""):  # "": over all tasks
        r = rows[(task, "qdffdt_preset=cpu")]
        low, mean, high = float(r["mean_ci_low"]), float(r["mean"]), float(r["mean_ci_high"])
        assert low < 60.0 < high and low < mean < high, r
        assert float(r["iqm_ci_low"]) < float(r["iqm"]) < float(r["iqm_ci_high"])
        widths.append(high - low)
    assert rows[("", "qdffdt_preset=cpu")]["tasks"] == "3" and rows[("", "qdffdt_preset=cpu")]["runs_per_task"] == "10"
    assert widths[-1] < min(widths[:-1])  # 30 runs pin the mean down better than 10
    # IQM: the middle half. Task 0, 8 scores: drop 2 at each end → (20 + 30 + 40 + 50) / 4 = 35; the mean keeps the
    # outlier, 1210 / 8. Both tasks pooled, 16 scores: drop 4 at each end (0 5 10 15 | 60 65 75 1000) → 37.5
    assert float(rows[(TASKS[0], "dt_preset=cpu")]["iqm"]) == pytest.approx(35.0)
    assert float(rows[(TASKS[0], "dt_preset=cpu")]["mean"]) == pytest.approx(151.25)
    assert float(rows[("", "dt_preset=cpu")]["iqm"]) == pytest.approx(37.5)
    assert float(rows[("", "dt_preset=cpu")]["mean"]) == pytest.approx((1210 + 320) / 16)
    md = (root / "report.md").read_text()
    assert "stratified bootstrap" in md and "2000 resamples" in md and "last evaluation of each run" in md
    # the Markdown shows each label's method name (its CSVs the label), every label named once below the table
    dt_line = next(line for line in md.splitlines() if line.startswith("| mujoco | hopper-medium-replay | DT ("))
    assert dt_line.startswith("| mujoco | hopper-medium-replay | DT (preset=cpu) | 1 | 8 | 151.2 [")
    assert "Run labels: DT (preset=cpu) = `dt_preset=cpu`; QDFFDT (preset=cpu) = `qdffdt_preset=cpu`." in md
    assert "| 35.0 [" in dt_line
    pooled = next(line for line in md.splitlines() if line.startswith("| all | all normalised scores (mujoco/"))
    assert "| DT (preset=cpu) | 2 | 8 |" in pooled  # pooled over tasks of one unit, each named
    for name in ("intervals.png", "profiles.png"):
        assert (root / name).read_bytes()[:8] == PNG and f"plot: {root / name}" in res.output.replace("\n", "")
    # the same tree, the same CIs: each cell's bootstrap starts from its own fixed seed
    again = CliRunner().invoke(app, ["report", str(root)])
    assert again.exit_code == 0 and stats_rows(root / "stats.csv") == rows


def test_probability_of_improvement_is_near_one_for_a_clearly_better_variant_and_near_half_for_equals(tmp_path):
    """qdffdt ~ N(80, 5²) against dffdt ~ N(20, 5²): every run of qdffdt beats every run of dffdt, P = 1. dffdt
    against dt, both ~ N(20, 5²) (8 seeds × 3 tasks, numpy seed 1): P near ½ and its CI holds ½ — not significant.
    --compare takes variant names where each ran under one label."""
    rng = np.random.default_rng(1)
    root = tmp_path / "runs"
    for task in TASKS:
        for label, mu in (("qdffdt_preset=cpu", 80.0), ("dffdt_preset=cpu", 20.0), ("dt_preset=cpu", 20.0)):
            for seed in range(8):
                real_run(root, "mujoco", task, label, seed, [float(rng.normal(mu, 5.0))])
    res = CliRunner().invoke(app, ["report", str(root), "--compare", "qdffdt,dffdt", "--compare",
                                   "dffdt_preset=cpu,dt", "--reps", "500"])
    assert res.exit_code == 0, res.output
    poi = {(r["x"], r["y"], r["task"]): r for r in csv.DictReader((root / "improvement.csv").open())}
    assert len(poi) == 2 * 4  # per task and over the three
    better = poi[("qdffdt_preset=cpu", "dffdt_preset=cpu", "")]
    assert float(better["p"]) == 1.0 and float(better["p_ci_low"]) > 0.95 and better["tasks"] == "3"
    equal = poi[("dffdt_preset=cpu", "dt_preset=cpu", "")]
    assert abs(float(equal["p"]) - 0.5) < 0.15
    assert float(equal["p_ci_low"]) < 0.5 < float(equal["p_ci_high"])
    for task in TASKS:
        assert float(poi[("qdffdt_preset=cpu", "dffdt_preset=cpu", task)]["p"]) == 1.0
    md = (root / "report.md").read_text()
    assert "### Probability of improvement" in md and "| QDFFDT (preset=cpu) | DFFDT (preset=cpu) | all | all | 3 | " \
        "8 / 8 | 1.00 [1.00, 1.00] |" in md
    assert (root / "improvement.png").read_bytes()[:8] == PNG
    bad = CliRunner().invoke(app, ["report", str(root), "--compare", "qdfdt,dt"])
    assert bad.exit_code == 2 and "unknown run label or variant 'qdfdt'. Did you mean: qdffdt" in bad.output


def test_out_takes_the_plain_report_elsewhere_and_leaves_the_run_tree_alone(tmp_path):
    """report ROOT --out DIR: report.md/.csv, stats.csv, improvement.csv and every plot go to DIR (a results
    folder), none into ROOT; before, --out applied to --layout alone and the plain report ignored it."""
    root, out = tmp_path / "runs", tmp_path / "docs" / "results" / "x"
    for seed in range(3):
        real_run(root, "mujoco", TASKS[0], "qdffdt", seed, [50.0 + seed])
        real_run(root, "mujoco", TASKS[0], "dt", seed, [10.0 + seed])
    before = sorted(p.relative_to(root) for p in root.rglob("*"))
    res = CliRunner().invoke(app, ["report", str(root), "--out", str(out), "--compare", "qdffdt,dt", "--reps", "200"])
    assert res.exit_code == 0, res.output
    assert sorted(p.relative_to(root) for p in root.rglob("*")) == before
    for name in ("report.md", "report.csv", "stats.csv", "improvement.csv", "intervals.png", "profiles.png",
                 "improvement.png", f"curves_mujoco_{TASKS[0]}.png"):
        assert (out / name).stat().st_size > 0, name
    assert float(next(csv.DictReader((out / "improvement.csv").open()))["p"]) == 1.0
    # the file names what made it, its runs, their budget and data (these runs have no spec.json: the summary's)
    head = (out / "report.md").read_text().split("\n\n")[0]
    assert head == (f"Generated by `qdffdt-bench report {root} --compare qdffdt,dt --reps 200 --out {out}`. 6 runs. "
                    "Budget: 100 steps; 10 evaluation episodes (no spec.json) (dt, qdffdt). "
                    f"Data: `qdffdt/mujoco/{TASKS[0]}-v0` (local stand-in). Final score: each run's last evaluation.")
    # a spec.json that cannot be read does not stop the plain report: the summary says what it can
    (root / "mujoco" / TASKS[0] / "dt" / "seed0" / "spec.json").write_text("{not json")
    again = CliRunner().invoke(app, ["report", str(root), "--out", str(out), "--no-stats"])
    assert again.exit_code == 0, again.output
    assert "Budget: 100 steps; 10 evaluation episodes (spec.json unreadable) (dt)." in (out / "report.md").read_text()


def test_last_n_evaluations_give_the_final_score(tmp_path):
    """--last 3: each run's final score is the mean of its last three evaluations (30 and 60 here, so the table
    reads 45.0 ± 21.2, the sample std); the default is the last evaluation alone (40 and 80), as before. A run with
    fewer evaluations averages all it has, and the report says so."""
    root = tmp_path / "runs"
    real_run(root, "mujoco", TASKS[0], "qdffdt", 0, [10.0, 20.0, 30.0, 40.0])
    real_run(root, "mujoco", TASKS[0], "qdffdt", 1, [20.0, 40.0, 60.0, 80.0])
    plain = CliRunner().invoke(app, ["report", str(root), "--no-stats"])
    assert plain.exit_code == 0, plain.output
    assert "| final score |" in plain.output and "| 2 | 60.0 ± 28.3 |" in plain.output
    assert not (root / "stats.csv").exists()
    res = CliRunner().invoke(app, ["report", str(root), "--last", "3"])
    assert res.exit_code == 0, res.output
    assert "| final score (mean of the last 3 evaluations) |" in res.output and "| 2 | 45.0 ± 21.2 |" in res.output
    row = list(csv.DictReader((root / "report.csv").open()))[0]
    assert float(row["final_mean"]) == pytest.approx((20 + 30 + 40 + 40 + 60 + 80) / 6)
    assert float(stats_rows(root / "stats.csv")[(TASKS[0], "qdffdt")]["mean"]) == pytest.approx(45.0)
    assert "mean of each run's last 3 evaluations (`--last 3`)" in res.output
    table = CliRunner().invoke(app, ["report", str(root), "--layout", "table2", "--last", "3", "--out",
                                     str(tmp_path / "t")])
    assert table.exit_code == 0, table.output
    ours = next(r for r in csv.DictReader((tmp_path / "t" / "table2.csv").open()) if r["source"] == "ours")
    assert ours["final score"] == "45.0 ± 21.2"
    assert "mean of each run's last 3 evaluations" in (tmp_path / "t" / "table2.tex").read_text()
    real_run(root, "mujoco", TASKS[0], "qdffdt", 2, [90.0, 100.0])  # two evaluations only: (90 + 100) / 2
    short = CliRunner().invoke(app, ["report", str(root), "--last", "3", "--reps", "200"])
    assert short.exit_code == 0, short.output
    assert "| 3 | 61.7 ± 32.5 |" in short.output  # (30 + 60 + 95) / 3
    assert "runs with fewer average all theirs: 1" in short.output


def test_report_without_rliable_keeps_the_plain_tables_and_says_so_in_one_line(tmp_path, monkeypatch):
    """rliable absent (the import refused, as on an install without the stats extra): the plain report still
    works and report.md says in one line what is missing and how to install it; asking for a statistic fails in
    that one line."""
    import sys

    monkeypatch.setitem(sys.modules, "rliable", None)  # `import rliable` now raises ImportError
    root = tmp_path / "runs"
    real_run(root, "mujoco", TASKS[0], "qdffdt", 0, [10.0, 20.0])
    real_run(root, "mujoco", TASKS[0], "dt", 0, [5.0, 6.0])
    hint = 'rliable is not installed, so no bootstrap CIs or P(X > Y): pip install -e ".[stats]"'
    res = CliRunner().invoke(app, ["report", str(root)])
    assert res.exit_code == 0, res.output
    md = (root / "report.md").read_text()
    assert "| mujoco | hopper-medium-replay (local stand-in data) | QDFFDT | 1 | 20.0 (1 seed) |" in md
    assert md.count(hint) == 1 and not (root / "stats.csv").exists() and not (root / "intervals.png").exists()
    for ask in (["--compare", "qdffdt,dt"], ["--stats"]):
        bad = CliRunner().invoke(app, ["report", str(root), *ask])
        assert bad.exit_code == 2
        assert [line for line in bad.output.splitlines() if line.strip()] == [f"error: {hint}"]


def test_a_curve_of_one_evaluation_is_drawn_as_a_marked_point(tmp_path, monkeypatch):
    """Issue 31.4: a run evaluated once gives its learning curve one point, which a plain line leaves invisible.
    Through ``report``, the curve's Line2D marks its point (and the seeds' spread is an error bar there, as a band
    needs two steps); a loss logged once is marked too, one logged at every step stays a plain line."""
    import matplotlib.colors as mcolors

    from qdffdt_bench import report

    figures = []
    real_png = report._png
    monkeypatch.setattr(report, "_png", lambda fig, dpi: (figures.append(fig), real_png(fig, dpi))[1])
    root = tmp_path / "runs"
    for seed, score in ((0, 30.0), (1, 50.0)):
        real_run(root, "mujoco", TASKS[0], "qdffdt", seed, [score], every=300)
        d = root / "mujoco" / TASKS[0] / "qdffdt" / f"seed{seed}"
        (d / "metrics.jsonl").write_text(json.dumps({"step": 300, "bc_loss": 0.5}) + "\n")
        (d / "value.jsonl").write_text("".join(json.dumps({"stage": "v", "step": i, "loss": 1.0 / i}) + "\n"
                                               for i in range(1, report.MARKED_UP_TO + 2)))
    res = CliRunner().invoke(app, ["report", str(root), "--no-stats"])
    assert res.exit_code == 0, res.output
    assert (root / f"curves_mujoco_{TASKS[0]}.png").read_bytes()[:8] == PNG
    by_title = {ax.get_title(): ax for fig in figures for ax in fig.axes}
    curve = by_title[f"mujoco/{TASKS[0]}: score vs training steps"]
    (line,) = [ln for ln in curve.get_lines() if ln.get_label() == "qdffdt (n=2)"]
    assert list(line.get_xdata()) == [300] and list(line.get_ydata()) == [40.0]
    assert line.get_marker() == "o" and line.get_markersize() > 0
    assert mcolors.to_rgba(line.get_markerfacecolor())[3] > 0  # a filled, visible dot
    (bar,) = curve.containers  # ± sample std of the two seeds (14.1), an error bar at the one step
    (segments,) = bar.lines[2]
    assert np.allclose(segments.get_segments()[0][:, 1], [40.0 - 10 * 2 ** 0.5, 40.0 + 10 * 2 ** 0.5])
    assert by_title["BC loss (Eq. 6)"].get_lines()[0].get_marker() == "o"
    assert by_title["V loss (Eq. 2)"].get_lines()[0].get_marker() in ("None", "", None)


def rules_run(root, seed, label, variant, evals, ramp=0):
    """A run whose eval.jsonl rows carry ``rules`` (``eval.rules``) and ``critic``, as evaluate writes them:
    ``evals``: per step, {rule: score} with per-target scores under "targets"."""
    s = summary("maze2d", "umaze", label, seed, 0.0, 0.0)
    sp = spec(variant)
    sp["train"].update({"q_ramp_steps": ramp, "q_warmup_steps": 0})
    sp["eval"]["selection"] = "argmax"
    d = root / "maze2d" / "umaze" / label / f"seed{seed}"
    d.mkdir(parents=True)
    rows, metrics = [], []
    for step, by_rule in evals:
        own = by_rule["argmax"] if sp["variant"]["q_learning"] else by_rule["first"]
        rules = {r: {"score_mean": v, "return_mean": v} for r, v in by_rule.items() if r != "targets"}
        rules["per_target"] = {"score_mean": float(np.mean(list(by_rule["targets"].values()))), "return_mean": 0.0,
                               "per_target": [{"target": t, "score_mean": v, "return_mean": v}
                                              for t, v in by_rule["targets"].items()]}
        row = {"step": step, "score_mean": own, "return_mean": own, "returns": [own], "scores": [own], "rules": rules}
        if sp["variant"]["q_learning"]:
            row["critic"] = {"picks": [3, 1, 0, 0], "q_spread_mean": 0.25, "q_start_mean": 1.0 + seed,
                             "return_discounted_mean": 10.0, "starts": 4, "steps": 4}
            metrics.append({"step": step, "critic_loss": 4.0, "grad_bc": 0.5, "grad_q": 0.25})
        rows.append(row)
    s["final_score"] = rows[-1]["score_mean"]
    (d / "summary.json").write_text(json.dumps(s))
    (d / "spec.json").write_text(json.dumps(sp))
    (d / "eval.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (d / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in metrics))


def test_rules_layout_scores_each_rule_per_step_and_pairs_it_with_argmax(tmp_path):
    pytest.importorskip("rliable")
    runs_dir, out = tmp_path / "runs", tmp_path / "out"
    for seed in (0, 1):  # argmax falls, the first target holds: the paired differences are +40 and +50 at step 2000
        ev = [(1000, {"argmax": 50.0, "softmax": 50.0, "first": 50.0, "targets": {300.0: 50.0, 20.0: 70.0}}),
              (2000, {"argmax": 10.0 + seed * 10, "softmax": 30.0, "first": 50.0 + seed * 20,
                      "targets": {300.0: 50.0 + seed * 20, 20.0: 80.0}})]
        rules_run(runs_dir, seed, "qdffdt_eval.rules=['first']_preset=cpu", "qdffdt", ev)
        rules_run(runs_dir, seed, "qdffdt_preset=cpu_train.q_ramp_steps=500", "qdffdt", ev, ramp=500)
        rules_run(runs_dir, seed, "dt_preset=cpu", "dt",
                  [(st, {k: v for k, v in r.items() if k not in ("argmax", "softmax")}) for st, r in ev])
    res = CliRunner().invoke(app, ["report", str(runs_dir), "--layout", "rules", "--out", str(out)])
    assert res.exit_code == 0, res.output
    rows = {(r["method"], r["rule"]): r for r in csv.DictReader((out / "rules.csv").open())}
    # named as the other tables name them: eval.rules, a record key, is left out of the method
    assert set(m for m, _ in rows) == {"QDFFDT (preset=cpu)", "QDFFDT (preset=cpu, train.q_ramp_steps=500)",
                                       "DT (preset=cpu)"}
    assert rows[("QDFFDT (preset=cpu)", "argmax")]["step 2000"].startswith("15.0 [")
    assert rows[("QDFFDT (preset=cpu)", "first")]["step 2000"].startswith("60.0 [")
    assert rows[("QDFFDT (preset=cpu)", "target 20")]["step 1000"].startswith("70.0 [")
    assert rows[("QDFFDT (preset=cpu)", "per_target")]["step 2000"].startswith("70.0 [")
    assert rows[("QDFFDT (preset=cpu)", "first")]["last step − argmax (paired)"].startswith("45.0 [")
    assert rows[("QDFFDT (preset=cpu)", "argmax")]["last step − argmax (paired)"] == "—"
    assert ("DT (preset=cpu)", "argmax") not in rows and rows[("DT (preset=cpu)", "first")]["seeds"] == "2"
    assert (out / "rules_maze2d_umaze.png").read_bytes().startswith(PNG)
    # the order a reader scans: the rules, then each target alone from the highest
    order = [r["rule"] for r in csv.DictReader((out / "rules.csv").open()) if r["method"] == "QDFFDT (preset=cpu)"]
    assert order == ["argmax", "softmax", "first", "per_target", "target 300", "target 20"]


def test_critic_layout_sets_q_beside_the_return_and_the_spread_beside_the_td_error(tmp_path):
    runs_dir, out = tmp_path / "runs", tmp_path / "out"
    for seed in (0, 1):
        rules_run(runs_dir, seed, "qdffdt_x", "qdffdt", [(1000, {"argmax": 1.0, "first": 1.0, "targets": {1.0: 1.0}})])
        rules_run(runs_dir, seed, "dt_preset=cpu", "dt", [(1000, {"first": 1.0, "targets": {1.0: 1.0}})])
    res = CliRunner().invoke(app, ["report", str(runs_dir), "--layout", "critic", "--out", str(out)])
    assert res.exit_code == 0, res.output
    rows = list(csv.DictReader((out / "critic.csv").open()))
    assert [r["method"] for r in rows] == ["QDFFDT"]  # DT has no critic to diagnose
    r = rows[0]
    assert (r["min-Q′(s₀, a₀)"], r["discounted return"], r["seeds"]) == ("1.50", "10.00", "2")
    assert (r["candidates' Q spread"], r["critic TD error (√loss)"]) == ("0.250", "2.000")
    assert (r["most-picked share"], r["candidates picked ≥ 5 %"]) == ("0.75", "2")
    assert (r["‖∇λBC‖"], r["‖∇wQ‖"]) == ("0.500", "0.250")
    assert (out / "critic_maze2d_umaze.png").read_bytes().startswith(PNG)


def test_targets_layout_sets_the_targets_beside_the_datas_returns(tmp_path):
    """One row per dataset (seeds and variants of it count once): the targets, the data's return quantiles, how
    many targets lie above the best episode, and the first target against it."""
    runs_dir, out = tmp_path / "runs", tmp_path / "out"
    for seed, label in ((0, "qdffdt_x"), (1, "qdffdt_x"), (0, "dt_x")):
        rules_run(runs_dir, seed, label, label.split("_")[0], [(1000, {"argmax": 1.0, "first": 1.0,
                                                                        "targets": {1.0: 1.0}})])
        d = runs_dir / "maze2d" / "umaze" / label / f"seed{seed}"
        s = json.loads((d / "summary.json").read_text())
        s.update(data_return_quantiles={"q0.5": 0.0, "q0.75": 1.0, "q0.9": 40.0, "q1": 47.0},  # as JSON sorts them
                 dataset_id="qdffdt/maze2d/umaze-v0", stand_in=True)
        (d / "summary.json").write_text(json.dumps(s))
        sp = json.loads((d / "spec.json").read_text())
        sp["eval"]["targets"] = [300.0, 100.0, 20.0]
        (d / "spec.json").write_text(json.dumps(sp))
    res = CliRunner().invoke(app, ["report", str(runs_dir), "--layout", "targets", "--out", str(out)])
    assert res.exit_code == 0, res.output
    rows = list(csv.DictReader((out / "targets.csv").open()))
    assert len(rows) == 1
    r = rows[0]
    assert r["dataset"] == "qdffdt/maze2d/umaze-v0 (stand-in)" and r["targets"] == "300, 100, 20"
    assert r["data returns (quantile: return)"] == "1: 47, 0.9: 40, 0.75: 1, 0.5: 0"
    assert (r["targets above the best episode"], r["first target / best episode"]) == ("2 of 3", "6.38")


def test_one_seed_has_no_spread_and_a_missing_score_is_no_nan(tmp_path):
    """`report` once printed one seed as "43.6 ± 0.0" (a sample std of one value is undefined) and a run whose
    summary has no final score as "nan ± 0.0": one seed shows its mean and "(1 seed)", a missing score is left out
    of its cell and counted beside it, and a cell with no score is "—"."""
    rows = [summary("toy", "stitch", "dt", 0, 43.6, 50.0),
            summary("toy", "stitch", "qdffdt", 0, 10.0, 20.0), summary("toy", "stitch", "qdffdt", 1, None, 30.0),
            summary("toy", "stitch", "qdffdt", 2, 20.0, 40.0), summary("toy", "stitch", "rc-mlp", 0, None, None)]
    write_tree(tmp_path, rows)
    res = CliRunner().invoke(app, ["report", str(tmp_path), "--no-stats"])
    assert res.exit_code == 0, res.output
    md = (tmp_path / "report.md").read_text()
    assert "nan" not in md and "± 0.0" not in md
    line = {r.split("|")[3].strip(): r for r in md.splitlines() if r.startswith("| toy")}
    assert "| 43.6 (1 seed) | 50.0 (1 seed) |" in line["DT"]
    assert "| 15.0 ± 7.1 (2 of 3 seeds) | 30.0 ± 10.0 |" in line["QDFFDT"]
    assert "| — | — |" in line["RC-MLP"]


def test_statistics_never_pool_units_and_give_one_seed_no_interval(tmp_path):
    """An "all" row once pooled toy success rates, AntMaze scores and raw returns into one mean, and one seed
    read "43.6 [43.6, 43.6]": a pooled row covers the tasks of one unit only, naming them; one seed is a point."""
    pytest.importorskip("rliable")
    rows = []
    for seed in (0, 1):
        for task in ("hopper-medium-replay", "walker2d-medium-replay"):
            rows.append(summary("mujoco", task, "qdffdt", seed, 40.0 + seed, 50.0))
        rows.append({**summary("toy", "stitch", "qdffdt", seed, 100.0, 100.0), "metric": "success"})
    rows.append(summary("mujoco", "hopper-medium-replay", "dt", 0, 43.6, 50.0))
    write_tree(tmp_path, rows)
    res = CliRunner().invoke(app, ["report", str(tmp_path), "--stats"])
    assert res.exit_code == 0, res.output
    md = (tmp_path / "report.md").read_text()
    pooled = [line for line in md.splitlines() if line.startswith("| all |")]
    assert pooled == [next(x for x in pooled if "all normalised scores (mujoco/hopper-medium-replay "
                                                "mujoco/walker2d-medium-replay) | QDFFDT | 2 | 2 |" in x)]
    dt = next(line for line in md.splitlines() if line.startswith("| mujoco | hopper-medium-replay | DT |"))
    assert "43.6 (1 seed)" in dt and "[43.6, 43.6]" not in dt


def test_unfinished_runs_are_named_with_where_they_stopped(tmp_path):
    """A run stopped at step 1440 of 3000 has no summary, so no table holds it: report.md says so, with the
    last step evaluated of how many (issue 47, item 1)."""
    write_tree(tmp_path, [summary("toy", "stitch", "qdffdt", 0, 10.0, 20.0)])
    d = tmp_path / "toy" / "stitch" / "qdffdt" / "seed1"
    d.mkdir(parents=True)
    (d / "spec.json").write_text(json.dumps({"train": {"steps": 3000}}))
    (d / "eval.jsonl").write_text(json.dumps({"step": 1000, "score_mean": 5.0, "return_mean": 5.0, "returns": [5.0],
                                              "scores": [5.0]}) + "\n")
    res = CliRunner().invoke(app, ["report", str(tmp_path), "--no-stats"])
    assert res.exit_code == 0, res.output
    md = (tmp_path / "report.md").read_text()
    assert "1 unfinished run (no summary.json), not in the tables above" in md
    assert "- toy/stitch/qdffdt/seed1: unfinished, last evaluated at policy step 1000 of 3000" in md


def test_a_run_lays_out_by_the_paper_names_its_summary_records(tmp_path):
    """report reads what the paper calls a dataset from the run itself (summary.json's ``paper``, written at
    training), so a run of a suite no installed plugin provides still goes beside the paper's rows."""
    s = {**summary("gone", "whatever", "qdffdt", 0, 42.0, 50.0),
         "paper": {"dataset": "hopper-m-r", "domain": "Gym", "in_table2": True}}
    write_tree(tmp_path / "runs", [s])
    res = CliRunner().invoke(app, ["report", str(tmp_path / "runs"), "--layout", "table2", "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    rows = list(csv.DictReader((tmp_path / "table2.csv").open()))
    ours = [r for r in rows if r["source"] == "ours"]
    assert [(r["dataset"], r["domain"], r["final score"]) for r in ours] == [("hopper-m-r", "Gym", "42.0")]
    assert any(r["dataset"] == "hopper-m-r" and r["source"] == "paper, Table 2" for r in rows)


def test_an_evaluations_numbers_take_their_summary_names_in_one_place():
    """evaluate's score_mean / return_mean become the run's evaluation record, and those records the summary's
    final and best fields, in store/summary.py alone."""
    from qdffdt_bench.store.summary import evaluation_fields, evaluation_record

    recs = [evaluation_record(1000, {"score_mean": 40.0, "return_mean": 4.0, "successes": [True, False]}),
            evaluation_record(2000, {"score_mean": 30.0, "return_mean": 3.0, "successes": [],
                                     "rules": {"first": {"score_mean": 50.0, "return_mean": 5.0}}})]
    assert recs[0]["success_rate"] == 0.5 and recs[1]["success_rate"] == 0.0
    f = evaluation_fields(recs)
    assert (f["final_score"], f["final_return"], f["best_score_during_training"], f["best_step"]) == (30.0, 3.0,
                                                                                                       40.0, 1000)
    assert f["final_rules"] == {"first": {"score_mean": 50.0, "return_mean": 5.0}} and f["final_per_target"] is None
