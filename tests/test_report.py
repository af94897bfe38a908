"""Report layouts from a synthetic run tree: the paper's Table 2 rows beside ours, Markdown, CSV and LaTeX."""

import csv
import json

from typer.testing import CliRunner

from qdffdt_bench.cli import app
from qdffdt_bench.report import paper_dataset_name, paper_rows


def summary(suite, task, label, seed, final, best, stand_in=True):
    return {"suite": suite, "task": task, "variant": label.split("_")[0], "label": label, "seed": seed,
            "final_score": final, "best_score_during_training": best, "data_score_mean": 10.0, "behavior": {},
            "steps": 100, "episodes": 10, "stand_in": stand_in, "metric": "normalized"}


def spec(name, alpha_fixed=None, fusion="add", K=5, bellman="nstep"):
    """The fields of a run's spec.json the ablation layouts read (single-branch variants fix α̂, as ours do)."""
    fixed = alpha_fixed if alpha_fixed is not None else {"dt": 1.0, "dt-noact": 1.0, "ssdt": 1.0, "rc-mlp": 0.0,
                                                         "qrc-mlp": 0.0, "qrc-transformer": 1.0}.get(name)
    return {"variant": {"name": name, "alpha": "learned" if fixed is None else "fixed", "alpha_fixed": fixed},
            "model": {"fusion": fusion, "context_len": K}, "train": {"bellman": bellman}}


def write_tree(root, rows, specs=None):
    for i, s in enumerate(rows):
        d = root / s["suite"] / s["task"] / s["label"] / f"seed{s['seed']}"
        d.mkdir(parents=True)
        (d / "summary.json").write_text(json.dumps(s))
        if specs is not None:
            (d / "spec.json").write_text(json.dumps(specs[i]))
        (d / "eval.jsonl").write_text(json.dumps({"step": 100, "score_mean": s["final_score"]}) + "\n")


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
                      summary("toy", "stitch", "qdffdt", 0, 100.0, 100.0)])  # Table 1's, not Table 2's
    # the runs of several sweeps reported together through a directory of links to them
    (tmp_path / "together").mkdir()
    (tmp_path / "together" / "sweep-a").symlink_to(runs)
    (tmp_path / "together" / "same-again").symlink_to(runs)  # reached twice: counted once
    res = CliRunner().invoke(app, ["report", str(tmp_path / "together"), "--layout", "table2", "--out",
                                   str(tmp_path / "tables")])
    assert res.exit_code == 0, res.output
    rows = list(csv.DictReader((tmp_path / "tables" / "table2.csv").open()))
    assert list(rows[0]) == ["dataset", "domain", "method", "source", "final score", "best during training", "seeds",
                             "data"]
    ours = {(r["dataset"], r["method"]): r for r in rows if r["source"] == "ours"}
    assert ours[("hopper-m-r", "qdffdt_preset=cpu")] == {
        "dataset": "hopper-m-r", "domain": "Gym", "method": "qdffdt_preset=cpu", "source": "ours",
        "final score": "5.0 ± 1.4", "best during training": "7.0 ± 1.4", "seeds": "2", "data": "local stand-in"}
    assert ours[("antmaze-l-p", "qdffdt")]["data"] == "Minari/D4RL"
    paper = [r for r in rows if r["source"] == "paper, Table 2"]
    assert {r["dataset"] for r in paper} == {"hopper-m-r", "maze2d-u", "antmaze-l-p", "kitchen-mixed"}  # where we ran
    assert len(paper) == 4 * 11
    assert ours[("kitchen-mixed", "dt_preset=cpu")]["domain"] == "Kitchen"
    assert ours[("kitchen-complete", "dt_preset=cpu")]["domain"] == "Kitchen"  # not in the paper's table
    assert not any(r["dataset"] == "stitch" for r in rows)
    assert next(r for r in paper if r["dataset"] == "hopper-m-r" and r["method"] == "QDFFDT")["final score"] == \
        "102.7 ± 0.5"
    assert next(r for r in paper if r["dataset"] == "antmaze-l-p" and r["method"] == "LSDT")["final score"] == "—"
    assert [r["dataset"] for r in rows][0] == "hopper-m-r"  # the paper's order: Gym, Maze2D, AntMaze, ...
    md = (tmp_path / "tables" / "table2.md").read_text()
    assert "| hopper-m-r | Gym | qdffdt_preset=cpu | ours | 5.0 ± 1.4 | 7.0 ± 1.4 | 2 | local stand-in |" in md
    tex = (tmp_path / "tables" / "table2.tex").read_text()
    assert "\\begin{tabular}{llllllll}" in tex and "5.0 $\\pm$ 1.4" in tex and "qdffdt\\_preset=cpu" in tex
    assert "qdffdt_preset" not in tex  # underscores escaped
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
    t9 = list(csv.DictReader((out / "table9.csv").open()))
    assert [r["setting"] for r in t9 if r["source"] == "ours" and r["dataset"] == "halfcheetah-m"] == [
        "QDFFDT(K=10 n-step)", "QDFFDT(K=5 1-step)"]
    assert len([r for r in t9 if r["source"] != "ours"]) == 6  # halfcheetah-m only: Table 10's rows are not ours
    from qdffdt_bench.report import label_keys

    assert label_keys("qdffdt_alpha=0.5_preset=cpu_train.lambda_bc=0.3", "qdffdt") == {"alpha", "preset",
                                                                                       "train.lambda_bc"}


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
    assert f4[("maze2d", "RC-MLP")]["score"] == "—" and ("mujoco", "SSDT") not in f4  # SSDT: not in Fig. 4
    assert f4[("mujoco", "DT")]["score"] == "5.0 ± 0.0"
    f5 = [(r["group"], r["method"], r["score"]) for r in csv.DictReader((out / "fig5.csv").open())]
    assert ("hopper-m-r", "DT (remove actions)", "7.0 ± 0.0") in f5 and ("maze2d-u", "SSDT", "—") in f5


def test_spearman_rank_correlation():
    import math

    from qdffdt_bench.report import spearman

    assert spearman([1, 2, 3, 4], [10, 20, 30, 45]) == 1.0 and spearman([1, 2, 3], [3, 2, 1]) == -1.0
    assert spearman([1, 1, 2, 3], [5, 5, 6, 7]) == 1.0  # ties share their rank
    assert abs(spearman([1, 2, 3, 4, 5], [2, 1, 4, 3, 5]) - 0.8) < 1e-12  # 1 − 6·Σd²/(n(n²−1)) = 1 − 6·4/120
    assert math.isnan(spearman([1, 1, 1], [1, 2, 3]))
