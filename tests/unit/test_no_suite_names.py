"""The core names no suite (issue 32): what the paper calls a suite's datasets, the domain heading over them and
whether its runs are Table 2's are the suite's to say (``Suite.paper_dataset_name``, ``paper_domain``,
``in_table2``), its files are its own package's data, and its extras its own ``registry.requires``, so a third-party
suite works as well as an in-tree one and adding a suite never edits ``qdffdt_bench/``. The in-tree suites keep the
names test_report.py checks; these tests check the defaults a suite the paper did not run gets, and that no in-tree
suite's name has crept into the core's code."""

import ast
import re
from pathlib import Path

from qdffdt_bench.report import paper_dataset_name, table2_rows

REPO = Path(__file__).resolve().parents[2]
CORE = REPO / "qdffdt_bench"
# Where the core may say a word that is also a suite's name, and why: these name a library or another tool's
# namespaces, not our suites.
ALLOWED = {
    ("headless.py", "mujoco"): "MuJoCo the rendering library (its OpenGL backends, MUJOCO_GL), used by any env",
    ("evaluate.py", "mujoco"): "asks headless.uses_mujoco whether an env renders with the MuJoCo library",
    ("sources.py", "mujoco"): "Minari's own remote namespace mujoco/, where no stand-in may be written",
    ("sources.py", "atari"): "Minari's own remote namespace atari/, where no stand-in may be written",
}


def in_tree_suite_names() -> set[str]:
    """Every suite name an in-tree plugin registers (``registry.suites.add("<name>", ...)`` in plugins/), read from
    the source, so a new plugin is covered without editing this test."""
    names = set()
    for path in (REPO / "plugins").glob("*/__init__.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "add"
                    and ast.unparse(node.func.value).endswith("suites") and isinstance(node.args[0], ast.Constant)):
                names.add(node.args[0].value)
    return names


def docstrings(tree: ast.AST) -> set[int]:
    """The ids of the docstring constants (a string standing alone as a statement: module, class, function and
    attribute docstrings): they may keep examples of suite names."""
    return {id(node.value) for node in ast.walk(tree)
            if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant)
            and isinstance(node.value.value, str)}


def suite_names_in(path: Path, suites: set[str]) -> list[str]:
    """Where a suite name appears in ``path``'s code: as a word of a string constant (f-strings' parts included)
    or of an identifier (split at underscores: ``toy_rows`` names the toy). Docstrings and comments are left
    out: they may name suites as examples."""
    tree = ast.parse(path.read_text())
    skip = docstrings(tree)
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in skip:
            words, what = re.findall(r"[a-z0-9]+", node.value.lower()), repr(node.value)
        elif isinstance(node, (ast.Name, ast.Attribute, ast.arg, ast.FunctionDef, ast.ClassDef, ast.alias,
                               ast.keyword)):
            ident = {ast.Name: "id", ast.Attribute: "attr", ast.arg: "arg", ast.alias: "asname",
                     ast.keyword: "arg"}.get(type(node), "name")
            text = getattr(node, ident, None) or (node.name if isinstance(node, ast.alias) else None)
            if not text:
                continue
            words, what = re.split(r"[_.]+", text.lower()), text
        else:
            continue
        found += [f"{path.name}:{node.lineno}: {what}" for w in words
                  if w in suites and (path.name, w) not in ALLOWED]
    return found


def test_the_finder_finds_a_suite_name_in_code_and_not_in_docstrings(tmp_path):
    src = tmp_path / "x.py"
    src.write_text('"""A docstring may say kitchen."""\n\n\ndef f(toy_rows):\n    """Or maze2d."""\n'
                   '    x: int = 1\n    """An attribute\'s docstring may say adroit."""\n'
                   '    return f"{toy_rows}-antmaze", "Gym"  # a comment may say atari\n')
    assert suite_names_in(src, {"toy", "kitchen", "maze2d", "antmaze", "atari", "adroit"}) == [
        "x.py:4: toy_rows", "x.py:8: '-antmaze'", "x.py:8: toy_rows"]


def test_the_core_names_no_in_tree_suite():
    suites = in_tree_suite_names()
    assert suites == {"toy", "maze2d", "mujoco", "antmaze", "kitchen", "adroit", "atari"}
    assert [hit for path in sorted(CORE.rglob("*.py")) for hit in suite_names_in(path, suites)] == []


def test_the_core_ships_no_file_of_a_suite():
    """Spec files, sweeps and behaviour assets live in their plugin's package; the core's package data is the
    paper's own tables and the spec defaults every suite shares."""
    data = sorted(p.relative_to(CORE).as_posix() for p in CORE.rglob("*") if p.is_file()
                  and p.suffix not in (".py", ".pyc"))
    assert data == ["paper/table2.csv", "paper/table3.csv", "paper/table8.csv", "paper/table9.csv",
                    "specs/defaults.toml"]


def test_a_suite_the_paper_did_not_run_gets_names_of_its_own(fake):
    """tests/fake's suite overrides no ``paper_*`` hook: its datasets are ``<suite>-<task>`` (never a name of the
    paper's, so never laid out beside the paper's numbers for another dataset), under no domain heading, and its
    runs are Table 2's. A suite no installed plugin provides gets the same defaults from the report."""
    assert (fake.paper_dataset_name("fork"), fake.paper_domain, fake.in_table2) == ("fake-fork", "", True)
    assert paper_dataset_name("fake", "fork") == "fake-fork"  # not in the CLI's registry: Suite's defaults
    assert paper_dataset_name("fake", "hopper-medium") == "fake-hopper-medium"  # not the paper's hopper-m
    ours = {"suite": "fake", "task": "fork", "variant": "qdffdt", "label": "qdffdt", "seed": 0, "final_score": 1.0,
            "best_score_during_training": 2.0, "data_score_mean": None, "behavior": {}, "steps": 10, "episodes": 1,
            "stand_in": True}
    rows = table2_rows([ours])
    assert [(r["dataset"], r["domain"], r["source"]) for r in rows if r["source"] == "ours"] == [
        ("fake-fork", "", "ours")]
    assert all(r["source"] != "ours" or r["dataset"] == "fake-fork" for r in rows)
    assert not [r for r in rows if r["dataset"] == "fake-fork" and r["source"] != "ours"]  # nothing of the paper's


def test_the_in_tree_suites_say_what_the_report_used_to_know(registry):
    """What report.py held as lists of suites before issue 32, now each suite's own answer."""
    domains = {name: registry.suite(name).paper_domain for name in in_tree_suite_names()}
    assert domains == {"mujoco": "Gym", "maze2d": "Maze2D", "antmaze": "AntMaze", "kitchen": "Kitchen",
                       "adroit": "Adroit", "atari": "", "toy": ""}
    assert [n for n in sorted(in_tree_suite_names()) if not registry.suite(n).in_table2] == ["toy"]
    assert registry.suite("kitchen").paper_dataset_name("complete") == "kitchen-complete"
    assert registry.suite("antmaze").paper_dataset_name("umaze-diverse") == "antmaze-u-d"
    assert registry.suite("atari").paper_dataset_name("pong-expert") == "pong-e"
    assert registry.suite("toy").paper_dataset_name("stitch") == "stitch"
