"""Spec loading: every key explicit, frozen models, one line per error naming file, field and value."""

import pytest
from pydantic import ValidationError

from conftest import REPO, make_spec
from qdffdt_bench.specs import SuiteFile, parse_set, resolve_spec, validate_file
from qdffdt_bench.specs.variants import all_structures, variant_structure
from qdffdt_bench.util.errors import BenchError, SpecError, UnknownNameError

FAKE = REPO / "tests" / "fake" / "fake.toml"  # the core tests' own suite (tests/fake)
GOOD = FAKE.read_text()


def test_repo_specs_validate(registry):
    """Every in-tree suite's spec file, every task × variant × preset (the repository's specs, with their
    plugins' options models)."""
    assert validate_file(FAKE, all_structures(), None) == []
    for name in ("toy", "maze2d", "mujoco", "atari"):
        suite = registry.suite(name)
        assert validate_file(suite.spec_path, all_structures(), suite.options_model) == [], name


def test_layers_merge_in_order(fake):
    paper = make_spec(fake, preset="paper")
    smoke = make_spec(fake, preset="smoke", sets=["train.lambda_bc=0.25"])
    assert paper.train.steps == 1000 and smoke.train.steps == 300
    assert smoke.train.lambda_bc == 0.25 and paper.train.lambda_bc == 1.0
    assert make_spec(fake, variant="ssdt").model.context_len == 1  # forced by the variant
    pix = make_spec(fake, task="fork-pixels")
    assert pix.model.encoder == "nature_cnn" and pix.options["observation"] == "image"
    assert fake.options(pix).observation == "image" and fake.options(pix) is pix.suite_options  # validated once


def test_specs_are_frozen(fake):
    spec = make_spec(fake)
    with pytest.raises(ValidationError):
        spec.train.steps = 5


def test_variant_options():
    s, _ = variant_structure("qdffdt", alpha_fixed=0.25)
    assert s["alpha"] == "fixed" and s["alpha_fixed"] == 0.25
    with pytest.raises(BenchError, match="needs a variant with both branches"):
        variant_structure("qrc-mlp", alpha_fixed=0.5)
    with pytest.raises(UnknownNameError, match="Did you mean: qdffdt"):
        variant_structure("qdfdt")


def write(tmp_path, text):
    p = tmp_path / "fake.toml"
    p.write_text(text)
    return p


def test_bad_value_reports_file_layer_field_and_value(tmp_path):
    p = write(tmp_path, GOOD.replace("train = { steps = 300,", "train = { steps = -3,"))
    with pytest.raises(SpecError) as e:
        resolve_spec(p, "fork", variant_structure("qdffdt")[0], "smoke")
    assert e.value.lines == [f"{p}: presets.smoke.train.steps: Input should be greater than or equal to 1 (got -3)"]


def test_unknown_key_and_missing_key(tmp_path):
    p = write(tmp_path, GOOD.replace("lr = 3e-4\ncritic_lr", "lr = 3e-4\nlearning_rate = 1\ncritic_lr")
              .replace("eval_every = 100\n", ""))
    with pytest.raises(SpecError) as e:
        resolve_spec(p, "fork", variant_structure("qdffdt")[0], "paper")
    assert f"{p}: defaults.train.eval_every: Field required" in e.value.lines
    assert f"{p}: defaults.train.learning_rate: Extra inputs are not permitted (got 1)" in e.value.lines


def test_the_core_defaults_lie_under_a_suites_own(tmp_path):
    """specs/defaults.toml is the layer under [defaults]: a key the suite leaves out takes the core's value, one
    it writes is its own."""
    from qdffdt_bench.specs.loader import core_defaults

    core = core_defaults()
    assert core["train"]["grad_clip"] == 5.0 and "steps" not in core["train"]
    left_out = write(tmp_path, GOOD.replace("grad_clip = 5.0\n", ""))
    spec = resolve_spec(left_out, "fork", variant_structure("qdffdt")[0], "paper")
    assert spec.train.grad_clip == 5.0
    own = write(tmp_path, GOOD.replace("grad_clip = 5.0\n", "grad_clip = 0.25\n"))
    assert resolve_spec(own, "fork", variant_structure("qdffdt")[0], "paper").train.grad_clip == 0.25


def test_options_validated_by_the_suite_model(tmp_path, fake):
    p = write(tmp_path, GOOD.replace("copies = 20 }", "copies = 0 }"))
    with pytest.raises(SpecError) as e:
        resolve_spec(p, "fork-pixels", variant_structure("qdffdt")[0], "paper", options_model=fake.options_model)
    assert e.value.lines == [f"{p}: tasks.fork-pixels.options.copies: Input should be greater than 0 (got 0)"]


def test_invalid_toml_and_unknown_task(tmp_path):
    p = write(tmp_path, "suite = \n")
    with pytest.raises(SpecError, match=r"fake\.toml: invalid TOML"):
        resolve_spec(p, "fork", variant_structure("qdffdt")[0])
    with pytest.raises(UnknownNameError, match="Did you mean: fork"):
        resolve_spec(FAKE, "frok", variant_structure("qdffdt")[0])


def test_parse_set():
    assert parse_set(["train.steps=5", "eval.targets=[20, 10]", "model.fusion=cat"]) == {
        "train": {"steps": 5}, "eval": {"targets": [20, 10]}, "model": {"fusion": "cat"}}
    with pytest.raises(SpecError, match="expected KEY=VALUE"):
        parse_set(["train.steps"])


def test_suite_file_requires_all_tables():
    with pytest.raises(ValidationError):
        SuiteFile.model_validate({"suite": "x", "defaults": {}, "tasks": {"a": {}}})


def test_default_tasks_must_name_tasks(tmp_path):
    p = write(tmp_path, GOOD.replace('default_tasks = ["fork"]', 'default_tasks = ["frok"]'))
    with pytest.raises(SpecError) as e:
        resolve_spec(p, "fork", variant_structure("qdffdt")[0])
    assert len(e.value.lines) == 1 and "default_tasks names unknown task(s) ['frok']" in e.value.lines[0]


def test_run_without_task_uses_default_tasks(fake):
    assert fake.default_tasks() == ["fork"] and set(fake.tasks()) == {"fork", "fork-pixels"}


def test_suite_spec_takes_nested_or_dotted_overrides(fake):
    nested = fake.spec("fork", "qdffdt", "smoke", {"train": {"steps": 7}})
    dotted = fake.spec("fork", "qdffdt", "smoke", {"train.steps": 7})
    assert nested == dotted and dotted.train.steps == 7


def test_validating_a_spec_of_a_suite_that_is_not_installed_says_what_was_not_checked():
    from typer.testing import CliRunner

    from qdffdt_bench.cli import app

    res = CliRunner().invoke(app, ["spec", "validate", str(FAKE)])
    assert res.exit_code == 0 and f"ok: {FAKE}" in res.output
    assert f"note: {FAKE}: suite 'fake' is not installed, so its [options] were not checked" in res.output


def test_the_plugin_spec_template_validates():
    """docs/spec-template.toml, the starting point docs/plugins.md gives a new suite, is a valid spec file."""
    assert validate_file(REPO / "docs" / "spec-template.toml", all_structures(), None) == []


def test_a_preset_can_set_a_variants_own_values_and_forced_values_win(tmp_path):
    """[presets.P.variants.V] applies after the preset (DT's own budget at the preset's scale); a variant's
    forced values (ssdt: K = 1) apply after both, so a preset's K does not undo SSDT."""
    text = GOOD.replace('''train = { steps = 300, eval_every = 100, checkpoint_every = 100 }''',
                        '''train = { steps = 300, eval_every = 100, checkpoint_every = 100 }
model = { context_len = 4 }
variants.dt = { train = { steps = 75 } }''')
    p = write(tmp_path, text)
    dt = resolve_spec(p, "fork", variant_structure("dt")[0], "smoke")
    qd = resolve_spec(p, "fork", variant_structure("qdffdt")[0], "smoke")
    ss = resolve_spec(p, "fork", variant_structure("ssdt")[0], "smoke", None, variant_structure("ssdt")[1])
    assert (dt.train.steps, qd.train.steps) == (75, 300) and (dt.model.context_len, qd.model.context_len) == (4, 4)
    assert ss.model.context_len == 1
    bad = write(tmp_path, text.replace("variants.dt = {", "variants.dtt = {"))
    assert validate_file(bad, all_structures()) == [
        f"{bad}: presets.smoke.variants.dtt: unknown variant (known: {', '.join(sorted(all_structures()))})"]


def test_fields_added_later_leave_older_hashes_alone(fake):
    """train.q_source / train.window_start / eval.vector / eval.precision / eval.compile / data.check_task /
    eval.protocol / eval.selection / eval.softmax_temperature / eval.rules / train.q_warmup_steps /
    train.q_ramp_steps / eval.candidates / eval.qt_candidates at their defaults are not hashed: a run directory
    whose spec.json predates them still matches its spec; set to anything else, they change the hash."""
    import hashlib
    import json

    spec = make_spec(fake)
    old = spec.model_dump(mode="json")
    for section, key in (("train", "q_source"), ("train", "window_start"), ("eval", "vector"), ("eval", "precision"),
                         ("eval", "compile"), ("data", "check_task"), ("eval", "protocol"), ("eval", "selection"),
                         ("eval", "softmax_temperature"), ("eval", "rules"), ("train", "q_warmup_steps"),
                         ("train", "q_ramp_steps"), ("train", "keep_checkpoints"), ("eval", "target_quantiles"),
                         ("eval", "candidates"), ("eval", "qt_candidates")):
        del old[section][key]
    assert spec.hash() == hashlib.sha256(json.dumps(old, sort_keys=True).encode()).hexdigest()[:16]
    assert make_spec(fake, sets=["train.window_start=full"]).hash() != spec.hash()
    assert make_spec(fake, sets=['eval.rules=["first"]']).hash() != spec.hash()
    assert make_spec(fake, sets=["eval.target_quantiles=[0.5]"]).hash() != spec.hash()
    assert make_spec(fake, sets=['eval.candidates="qt"', "eval.n_candidates=50"]).hash() != spec.hash()
    assert make_spec(fake, sets=["eval.qt_candidates=20"]).hash() != spec.hash()
    assert make_spec(fake, sets=['eval.vector="async"']).hash() != spec.hash()
    assert make_spec(fake, sets=['eval.precision="bf16"']).hash() != spec.hash()
    assert make_spec(fake, sets=["eval.compile=true"]).hash() != spec.hash()
    assert make_spec(fake, sets=["data.check_task=false"]).hash() != spec.hash()
    assert make_spec(fake, sets=['eval.protocol="dataset"']).hash() != spec.hash()


# ------------------------------------------------------------------------- the paper's settings, from its text
# Each expected value below is the paper's (the table or appendix named), not a copy of the spec file.
D4RL_SUITES = ("mujoco", "maze2d", "antmaze", "kitchen", "adroit")


def test_the_dt_baselines_take_the_official_dts_relu_in_the_motivation_study(registry):
    """App. C.1: DT, DT without actions and SSDT: "All other hyperparameters, including the batch size of 256,
    align with the official DT implementation", whose gym default activation is ReLU; in every MuJoCo preset
    (the cpu and smoke ones scale budgets, not the architecture). QDFFDT keeps Table 4's GeLU, DFFDT Table 6's
    ReLU."""
    mujoco = registry.suite("mujoco")
    for preset in ("paper", "cpu", "smoke"):
        for variant in ("dt", "dt-noact", "ssdt", "dffdt"):
            assert make_spec(mujoco, "hopper-medium-replay", variant, preset).model.activation == "relu", (variant,
                                                                                                         preset)
        assert make_spec(mujoco, "hopper-medium-replay", "qdffdt", preset).model.activation == "gelu"


@pytest.mark.parametrize("suite", D4RL_SUITES)
def test_paper_presets_evaluate_as_table_2s_caption(registry, suite):
    """Table 2's caption: "50 random rollouts (5 independently trained models and 10 trajectories per model) for
    Gym tasks, and over 500 random rollouts (5 independently trained models and 100 trajectories per model) for
    the other tasks" — every task of the suite's paper preset."""
    s = registry.suite(suite)
    episodes = 10 if suite == "mujoco" else 100
    for task in s.default_tasks():
        spec = make_spec(s, task, "qdffdt", "paper")
        assert (spec.seeds, spec.eval.episodes) == (5, episodes), task


@pytest.mark.parametrize("suite", D4RL_SUITES)
def test_dffdt_takes_table_6s_context_length(registry, suite):
    """Table 6 (DFFDT): context length 20, with no domain exception; A.3's "For the Gym domain, we use a context
    length of 20, while a context length of 5 is used for the other domains" is QDFFDT's (beside Table 4). The
    non-Gym smoke and cpu presets keep DFFDT at 5, a deviation the specs and docs/method.md name; MuJoCo's cpu
    preset keeps the paper's 20."""
    s = registry.suite(suite)
    task = s.default_tasks()[0]
    assert make_spec(s, task, "dffdt", "paper").model.context_len == 20
    assert make_spec(s, task, "qdffdt", "paper").model.context_len == (20 if suite == "mujoco" else 5)
    assert make_spec(s, task, "dffdt", "cpu").model.context_len == (20 if suite == "mujoco" else 5)
    dffdt = make_spec(s, task, "dffdt", "paper")
    m, t = dffdt.model, dffdt.train  # the rest of Table 6
    assert (m.n_layers, m.n_heads, m.embed_dim, m.activation, m.dropout) == (3, 1, 128, "relu", 0.1)
    assert (t.grad_clip, t.batch_size, t.lr, dffdt.value.temperature, dffdt.value.alpha_min) == (0.25, 64, 1e-4,
                                                                                                 1e5, 0.3)


def test_a_normalised_score_needs_distinct_reference_scores(fake):
    """100 × (R − ref_min) / (ref_max − ref_min) is undefined at ref_max = ref_min: refused at validation (issue 44,
    item 8), not at the first evaluation; a success score does not use them."""
    with pytest.raises(Exception, match="needs ref_max != ref_min"):
        make_spec(fake, sets=['eval.score="normalized"', "eval.ref_min=3.0", "eval.ref_max=3.0"])
    assert make_spec(fake, sets=['eval.score="success"', "eval.ref_min=3.0", "eval.ref_max=3.0"]).eval.ref_max == 3.0
