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


def write_tree(root, rows):
    for s in rows:
        d = root / s["suite"] / s["task"] / s["label"] / f"seed{s['seed']}"
        d.mkdir(parents=True)
        (d / "summary.json").write_text(json.dumps(s))
        (d / "eval.jsonl").write_text(json.dumps({"step": 100, "score_mean": s["final_score"]}) + "\n")


def test_paper_names_and_the_transcribed_table():
    assert paper_dataset_name("mujoco", "hopper-medium-replay") == "hopper-m-r"
    assert paper_dataset_name("maze2d", "umaze") == "maze2d-u"
    assert paper_dataset_name("antmaze", "large-play") == "antmaze-l-p"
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
                      summary("antmaze", "large-play", "qdffdt", 0, 50.0, 55.0, stand_in=False)])
    res = CliRunner().invoke(app, ["report", str(runs), "--layout", "table2", "--out", str(tmp_path / "tables")])
    assert res.exit_code == 0, res.output
    rows = list(csv.DictReader((tmp_path / "tables" / "table2.csv").open()))
    assert list(rows[0]) == ["dataset", "domain", "method", "source", "final score", "best during training", "seeds",
                             "data"]
    ours = {(r["dataset"], r["method"]): r for r in rows if r["source"] == "ours"}
    assert ours[("hopper-m-r", "qdffdt_preset=cpu")] == {
        "dataset": "hopper-m-r", "domain": "Gym", "method": "qdffdt_preset=cpu", "source": "ours",
        "final score": "5.0 ± 1.0", "best during training": "7.0 ± 1.0", "seeds": "2", "data": "local stand-in"}
    assert ours[("antmaze-l-p", "qdffdt")]["data"] == "Minari/D4RL"
    paper = [r for r in rows if r["source"] == "paper, Table 2"]
    assert {r["dataset"] for r in paper} == {"hopper-m-r", "maze2d-u", "antmaze-l-p"}  # only where we ran
    assert len(paper) == 3 * 11
    assert next(r for r in paper if r["dataset"] == "hopper-m-r" and r["method"] == "QDFFDT")["final score"] == \
        "102.7 ± 0.5"
    assert next(r for r in paper if r["dataset"] == "antmaze-l-p" and r["method"] == "LSDT")["final score"] == "—"
    assert [r["dataset"] for r in rows][0] == "hopper-m-r"  # the paper's order: Gym, Maze2D, AntMaze, ...
    md = (tmp_path / "tables" / "table2.md").read_text()
    assert "| hopper-m-r | Gym | qdffdt_preset=cpu | ours | 5.0 ± 1.0 | 7.0 ± 1.0 | 2 | local stand-in |" in md
    tex = (tmp_path / "tables" / "table2.tex").read_text()
    assert "\\begin{tabular}{llllllll}" in tex and "5.0 $\\pm$ 1.0" in tex and "qdffdt\\_preset=cpu" in tex
    assert "qdffdt_preset" not in tex  # underscores escaped
    bad = CliRunner().invoke(app, ["report", str(runs), "--layout", "tabel2"])
    assert bad.exit_code == 2 and "unknown report layout 'tabel2'. Did you mean: table2" in bad.output
