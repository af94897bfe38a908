"""The docs agree with the code they describe: docs/spec-template.toml, docs/plugins.md and the README against
the spec schema and the Suite contract (:class:`qdffdt_bench.contract.suite.Suite`), and the worked plugins
(examples/corridor_plugin, tests/chain_plugin) against the same contract, by the signatures of the methods they
define (inspect)."""

import ast
import importlib
import inspect
import re
import tomllib

import pytest

from conftest import REPO
from qdffdt_bench.contract.suite import Suite
from qdffdt_bench.specs import schema

TEMPLATE = REPO / "docs" / "spec-template.toml"
PLUGINS_MD = REPO / "docs" / "plugins.md"
SECTIONS = {"data": schema.DataSpec, "model": schema.ModelSpec, "value": schema.ValueSpec,
            "train": schema.TrainSpec, "eval": schema.EvalSpec}
EXAMPLES = [(REPO / "examples" / "corridor_plugin", "qdffdt_corridor.suite", "CorridorSuite"),
            (REPO / "tests" / "chain_plugin", "qdffdt_chain.suite", "ChainSuite")]


def defaults_in_code() -> dict[str, object]:
    """``section.field`` → default, for every field of the core's spec models that has one."""
    return {f"{sec}.{name}": f.default for sec, model in SECTIONS.items()
            for name, f in model.model_fields.items() if not f.is_required()}


def test_the_only_defaults_in_code_keep_older_hashes():
    """A default in the schema exists only for a field added after run directories existed, at the value the
    hash leaves out (so a spec.json without the field loads and hashes as before)."""
    stable = {f"{sec}.{key}": v for (sec, key), v in schema.HASH_STABLE_DEFAULTS.items()}
    for name, default in defaults_in_code().items():
        assert name in stable and stable[name] == default, name
    for model in (schema.VariantSpec, schema.TaskSpec, schema.SuiteFile):
        assert all(f.is_required() for n, f in model.model_fields.items() if n != "alpha_fixed"), model


def test_the_docs_name_exactly_the_fields_that_have_defaults():
    """The template's header lists the fields with defaults in the schema (those added after run directories
    existed): that list is the schema's. The README and docs/plugins.md point to it and to the core's defaults
    file rather than copy the list, so a new field is written down in one doc."""
    for doc in (REPO / "README.md", PLUGINS_MD):
        text = doc.read_text()
        assert "spec-template.toml" in text and "specs/defaults.toml" in text, doc.name
    path = TEMPLATE
    text = path.read_text()
    assert "no defaults in code" not in text and "No key has a default in code" not in text
    m = re.search(r"added\s+after\s+run\s+directories\s+existed\s*\(([^)]*)\)", text.replace("#", " "))
    assert m, f"{path.name}: no list of the fields added after run directories existed"
    named = set(re.findall(r"\b(?:data|model|value|train|eval)\.\w+", m.group(1)))
    assert named == set(defaults_in_code()), path.name


def test_the_template_and_the_core_defaults_name_every_key_once():
    """docs/spec-template.toml (what a suite chooses) and specs/defaults.toml (the core's values) together hold
    every key of the schema, each in one of them."""
    from qdffdt_bench.specs.loader import core_defaults

    d, core = tomllib.loads(TEMPLATE.read_text())["defaults"], core_defaults()
    assert "seeds" in d
    for sec, model in SECTIONS.items():
        assert set(d[sec]) | set(core.get(sec, {})) == set(model.model_fields), sec
        assert not set(d[sec]) & set(core.get(sec, {})), sec
    for name, default in defaults_in_code().items():  # at the default: the template changes no one's hash
        sec, key = name.split(".")
        assert d[sec][key] == default, name


def test_the_templates_smoke_preset_is_about_a_minutes_work(tmp_path, monkeypatch, registry):
    """The template's smoke preset behind a small continuous-control env (Pendulum-v1), as `run`'s own plan
    counts it (qdffdt_bench/plan.py): the work that made it about a minute on 2 CPU cores (41-56 s measured,
    estimated 43-54 s; at the defaults' K = 20, batch 256 and two evaluations it was 7 min). The plan's time
    estimate itself is a probe of this machine under whatever else runs beside the test, so the test holds the
    counts, not the seconds (a timing is a benchmark's job): its steps, batch, context, width and episodes."""
    import gymnasium as gym

    from qdffdt_bench.run.plan import make_plan
    from qdffdt_bench.store.runs import run_dir

    class Template(Suite):
        name, spec_path = "mysuite", TEMPLATE

        def make_env(self, spec, render_mode=None):
            return gym.make("Pendulum-v1", render_mode=render_mode)

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "store"))
    suite = Template()
    spec = suite.spec("walk", preset="smoke")
    plan = make_plan(suite, [("walk", spec, run_dir(tmp_path, "mysuite", "walk", "qdffdt", 0))], "qdffdt", "smoke",
                     "cpu", True)
    (task,) = plan.tasks
    assert task.collect_steps == 5000 and task.run_steps() == {"V": 200, "α": 200, "policy": 500, "evaluation": 1000}
    assert (spec.train.batch_size, spec.model.context_len, spec.model.embed_dim) == (64, 5, 64)
    assert (spec.eval.episodes, len(spec.eval.targets)) == (5, 1)


def suite_signature(name: str) -> list[tuple]:
    params = list(inspect.signature(getattr(Suite, name)).parameters.values())[1:]  # without self
    return [(p.name, p.kind, p.default) for p in params]


@pytest.mark.parametrize("where,module,cls", EXAMPLES, ids=[e[2] for e in EXAMPLES])
def test_example_plugins_define_the_suite_methods_with_suites_signatures(where, module, cls, monkeypatch):
    """Every method of Suite's a worked example defines takes the parameters Suite's does (names, kinds and
    defaults): the core passes ``render_mode=`` to ``make_env`` for video, ``progress`` to ``collect``."""
    monkeypatch.syspath_prepend(str(where))
    suite_cls = getattr(importlib.import_module(module), cls)
    defined = [n for n, f in vars(suite_cls).items()
               if callable(f) and not n.startswith("_") and callable(getattr(Suite, n, None))]
    assert "make_env" in defined
    for name in defined:
        params = list(inspect.signature(getattr(suite_cls, name)).parameters.values())[1:]
        assert [(p.name, p.kind, p.default) for p in params] == suite_signature(name), f"{cls}.{name}"


def _ast_params(arglist: str) -> list[tuple]:
    """(name, default as text or None) of a parameter list as the docs write it, parsed, never run."""
    fn = ast.parse(f"def f({arglist}): pass").body[0].args
    names = [a.arg for a in fn.posonlyargs + fn.args]
    defaults = [None] * (len(names) - len(fn.defaults)) + [ast.unparse(d) for d in fn.defaults]
    return list(zip(names, defaults, strict=True))


def _suite_params(name: str) -> list[tuple]:
    return [(n, None if d is inspect.Parameter.empty else repr(d)) for n, _, d in suite_signature(name)]


def test_plugins_md_gives_the_suite_methods_as_suite_defines_them():
    """The member table's ``name(args)`` and the code samples' ``def name(self, args)`` of docs/plugins.md: the
    parameter names of Suite's method (a default, where the doc gives one, Suite's)."""
    text = PLUGINS_MD.read_text()
    table = re.findall(r"^\| `(\w+)\(([^)]*)\)` \|", text, re.M)
    samples = re.findall(r"^\s+def (\w+)\(self,?\s*([^)]*)\)", text, re.M)
    checked = set()
    for name, args in table + samples:
        if not callable(getattr(Suite, name, None)) or name.startswith("_"):
            continue
        doc, code = _ast_params(args), _suite_params(name)
        assert [n for n, _ in doc] == [n for n, _ in code], f"docs/plugins.md: {name}({args})"
        for (n, d), (_, c) in zip(doc, code, strict=True):
            assert d is None or d == c, f"docs/plugins.md: {name}({args}): {n}={d} vs Suite's {c}"
        checked.add(name)
    assert {"make_env", "collect", "reward_units", "postprocess", "behavior_score"} <= checked


def _tracked_text_files():
    for base in ("qdffdt_bench", "plugins", "tests", "docs", "examples", "benchmarks"):
        for p in (REPO / base).rglob("*"):
            if p.suffix in (".py", ".md", ".toml") and p.is_file():
                yield p
    yield REPO / "README.md"


def test_design_references_resolve_and_nothing_points_outside_the_repository():
    """Comments cite the project's own docs/design.md by section (every "docs/design.md §N" is one of its
    headings) and the paper by its title: no file names a design document or paper file outside the repo."""
    design = (REPO / "docs" / "design.md").read_text()
    sections = set(re.findall(r"^#{2,3} (\d+(?:\.\d+)?)\.? ", design, flags=re.M))
    style = len(re.findall(r"^\d+\. ", design.split("## 6. Style", 1)[1].split("\n## ", 1)[0], flags=re.M))
    outside = re.compile(r"\bDESIGN\b|paper\.txt|\.\./shared")
    for path in _tracked_text_files():
        text = path.read_text(errors="replace")
        assert not outside.search(text) or path.name == "test_docs_contract.py", path
        for ref in re.findall(r"docs/design\.md §(\d+(?:\.\d+)?)", text):
            if ref.startswith("6."):
                assert 1 <= int(ref.split(".")[1]) <= style, (path, ref)
            else:
                assert ref in sections, (path, ref)


def test_architecture_md_names_every_module_of_the_package():
    """docs/architecture.md's table holds every module of qdffdt_bench (by its path, or by its file name in its
    package's row), and every module path it names exists."""
    text = (REPO / "docs" / "architecture.md").read_text()
    rows = [line for line in text.splitlines() if line.startswith("| `")]
    pkg = REPO / "qdffdt_bench"
    for p in sorted(pkg.rglob("*.py")):
        if p.name == "__init__.py":
            continue
        rel = p.relative_to(pkg).as_posix()
        parent = rel.rsplit("/", 1)[0] + "/" if "/" in rel else None
        in_own_row = parent is not None and any(f"`{parent}`" in r.split("|")[1] and p.name in r for r in rows)
        assert f"`{rel}`" in text or in_own_row, f"docs/architecture.md does not name {rel}"
    for named in re.findall(r"`((?:[a-z_]+/)*[a-z_0-9]+\.py)`", "\n".join(rows)):
        assert (pkg / named).exists() or any((pkg / d / named).exists() for d in ("specs", "report", "nn")), named
