"""The stitching toy (paper §2, docs/design.md §7): dynamics, rewards, data, and the Table 1 protocol."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import make_spec
from qdffdt_bench.cli import app
from qdffdt_toy.env import DOWN, NEXT, UP, S, StitchToyEnv, frame, q_star
from qdffdt_toy.suite import FIXED_LABELS, dataset_trajectories

pytestmark = pytest.mark.toy


def rollout(actions, **kw):
    env = StitchToyEnv(**kw)
    obs, _ = env.reset()
    total, info = 0.0, {}
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        total += r
    return env.path, total, term, info


@pytest.mark.parametrize("actions,path,ret,success", [
    ([UP, UP, DOWN, UP], "ABCDE", 20.0, True),
    ([UP, DOWN, UP, DOWN], "ABCDK", 11.0, False),
    ([DOWN, UP, UP, UP], "AIJDE", 10.0, False),
    ([DOWN, DOWN, DOWN, DOWN], "AIJDK", 1.0, False),
])
def test_dynamics_rewards_and_success(actions, path, ret, success):
    p, total, term, info = rollout(actions)
    assert (p, total, term, info["success"]) == (path, ret, True, success)


def test_rewards_are_options():
    assert rollout([UP, UP, UP, UP], reward_cd=1.0, reward_de=2.0, reward_dk=3.0)[1] == 3.0


def test_dataset_holds_only_the_two_paths(toy):
    opts = toy.options(make_spec(toy))
    trajs = dataset_trajectories(opts, np.random.default_rng(0))
    returns = sorted({float(t.rewards.sum()) for t in trajs})
    assert returns == [10.0, 11.0] and len(trajs) == 2 * opts.copies
    # A-B-C-D-E (return 20) never occurs; from D the data goes up only after I-J
    paths = {"".join("ABCDEIJK"[int(np.argmax(o))] for o in t.observations) for t in trajs}
    assert paths == {"ABCDK", "AIJDE"}


def test_pixel_observations_distinguish_every_state():
    frames = [frame(s) for s in "ABCDEIJK"]
    assert all(f.shape == (4, 84, 84) and f.dtype == np.uint8 for f in frames)
    assert len({f.tobytes() for f in frames}) == 8


def test_table1_protocol_through_the_cli(tmp_path):
    """N models × 100 rollouts each, success rate printed as mean ± std over seeds."""
    res = CliRunner().invoke(app, ["run", "--suite", "toy", "--task", "stitch", "--variant", "rc-mlp", "--seeds", "2",
                                   "--preset", "smoke", "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    summaries = [json.loads(p.read_text()) for p in sorted(tmp_path.rglob("summary.json"))]
    assert [s["seed"] for s in summaries] == [0, 1] and all(s["episodes"] == 100 for s in summaries)
    evals = [json.loads(line) for line in (tmp_path.rglob("eval.jsonl").__next__()).read_text().splitlines()]
    assert len(evals[-1]["returns"]) == 100
    mean = np.mean([s["final_score"] for s in summaries])
    assert f"{mean:.1f} ±" in res.output and "success rate %" in res.output
    # the Markovian return-conditioned MLP stitches the toy (measured: 100 % at the smoke preset)
    assert mean >= 80.0


def test_q_star_is_the_papers_dynamic_programming():
    """§2: with γ = 1, Q(D, ↗) = 10, Q(D, ↘) = 1, Q(C, ↘) = 10 + max(Q(D, ↗), Q(D, ↘)) = 20."""
    q = q_star(10.0, 10.0, 1.0)
    assert q[S["D"], UP] == 10.0 and q[S["D"], DOWN] == 1.0 and q[S["C"], DOWN] == 20.0
    assert q[S["A"], UP] == 20.0 and q[S["A"], DOWN] == 10.0 and q[S["J"], UP] == 10.0
    assert q[S["E"]].tolist() == [0.0, 0.0] and q[S["K"]].tolist() == [0.0, 0.0]
    assert q_star(10.0, 10.0, 1.0, gamma=0.5)[S["C"], DOWN] == 10.0 + 0.5 * 10.0


@pytest.mark.parametrize("labels", ["uniform", "fixed"])
def test_either_way_arrows_labels(toy, labels):
    """Fixed labels record FIXED_LABELS on B, C, I, J; uniform ones record both actions there."""
    opts = toy.options(make_spec(toy, sets=[f"options.labels={labels}"]))
    trajs = dataset_trajectories(opts, np.random.default_rng(0))
    for t in trajs:
        path = "".join("ABCDEIJK"[int(np.argmax(o))] for o in t.observations)
        assert all(NEXT[(s, int(a))] == n for s, a, n in zip(path, t.actions, path[1:], strict=False))
    at = {s: {int(t.actions[i]) for t in trajs for i, o in enumerate(t.observations[:-1]) if o[S[s]] == 1}
          for s in FIXED_LABELS}
    if labels == "fixed":
        assert at == {s: {a} for s, a in FIXED_LABELS.items()}
    else:
        assert all(v == {UP, DOWN} for v in at.values())


def test_exact_q_trains_no_critic_and_the_probe_reads_it(tmp_path):
    """train.q_source = exact (Table 1's QT rows): Q* replaces the critics (none built, none checkpointed,
    no critic loss logged). With λ = 0 the policy only ascends Q*, so it goes up at A and at D whatever the
    history: the probe's four P(up at D) are all high and the rollouts stitch."""
    import torch

    res = CliRunner().invoke(app, ["run", "--suite", "toy", "--variant", "qt", "--preset", "smoke", "--out",
                                   str(tmp_path), "--set", "train.q_source=exact", "--set", "train.lambda_bc=0"])
    assert res.exit_code == 0, res.output
    run = next(tmp_path.rglob("summary.json")).parent
    ck = torch.load(run / "checkpoint.pt", weights_only=True)
    assert "critic" not in ck["learner"] and "policy" in ck["learner"]
    metrics = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert "critic_loss" not in metrics[-1] and "q_term" in metrics[-1]
    assert json.loads((run / "summary.json").read_text())["final_score"] >= 90.0
    from qdffdt_bench.cli import app_with_plugins

    res = CliRunner().invoke(app_with_plugins(), ["toy", "probe", str(tmp_path)])  # as `qdffdt-bench toy probe`
    assert res.exit_code == 0, res.output
    import csv

    header, row = list(csv.reader((tmp_path / "probe.csv").open()))
    assert header[3:7] == ["P(up|B,C|10)", "P(up|B,C|1)", "P(up|I,J|10)", "P(up|I,J|1)"]
    assert all(float(cell.split(" ± ")[0]) > 0.9 for cell in row[3:7])


def test_probe_separates_history_from_rtg_on_a_trained_dt(tmp_path):
    """The probe on a real DT: on the default toy DT follows R̂_D (measured: P(up) ≈ 1 at R̂_D = 10 and ≈ 0
    at 1 for both histories after 300 steps), so the two R̂_D columns differ for each history."""
    from qdffdt_toy.probe import p_up_at_d

    res = CliRunner().invoke(app, ["run", "--suite", "toy", "--variant", "dt", "--preset", "smoke", "--out",
                                   str(tmp_path)])
    assert res.exit_code == 0, res.output
    p = p_up_at_d(next(tmp_path.rglob("summary.json")).parent)
    assert set(p) == {"B,C|10", "B,C|1", "I,J|10", "I,J|1"}
    assert p["I,J|10"] > p["I,J|1"] + 0.5 and p["B,C|10"] > p["B,C|1"] + 0.5


def test_exact_q_needs_a_suite_that_has_it(fake_registry):
    from qdffdt_bench.algo.learner import Learner
    from qdffdt_bench.nn.encoders import VectorEncoder
    from qdffdt_bench.util.errors import BenchError

    spec = make_spec(fake_registry.suite("fake"), variant="qrc-mlp", sets=["train.q_source=exact"])
    with pytest.raises(BenchError, match="exact_q"):
        Learner(spec, (4,), 2, True, VectorEncoder)
    with pytest.raises(BenchError, match="no exact Q"):
        fake_registry.suite("fake").exact_q(spec)


def test_stitch_paper_is_the_factorial_cell_that_reproduces_table1(toy):
    """stitch-paper = fixed labels + windows of K real steps on the stitch-fixed data (docs/suites/toy.md: DT 0.0 %,
    SSDT 99.9 %); everything else as stitch."""
    paper, base = make_spec(toy, task="stitch-paper", preset="paper"), make_spec(toy, task="stitch", preset="paper")
    assert paper.train.window_start == "full" and base.train.window_start == "anywhere"
    assert toy.options(paper).labels == "fixed" and toy.options(base).labels == "uniform"
    assert paper.data.dataset_id == make_spec(toy, task="stitch-fixed").data.dataset_id != base.data.dataset_id
    assert (paper.data.rtg_scale, paper.eval.targets, paper.train.steps) == (base.data.rtg_scale, base.eval.targets,
                                                                            base.train.steps)


def test_a_stored_dataset_made_with_other_options_is_refused(tmp_path, monkeypatch):
    """`--set options.labels=fixed` on task stitch would otherwise train on the uniform-label data it finds
    under the same id: the run stops with one line naming the dataset, the option and both values."""
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "store"))  # its dataset's record is changed below
    base = ["run", "--suite", "toy", "--variant", "rc-mlp", "--preset", "smoke", "--out", str(tmp_path)]
    assert CliRunner().invoke(app, base).exit_code == 0
    res = CliRunner().invoke(app, [*base, "--set", "options.labels=fixed"])
    assert res.exit_code == 2
    assert "qdffdt_collector.json: options.labels: collected with 'uniform', the spec asks 'fixed'" in res.output
    # a toy dataset collected before the core kept records: the toy's own provenance block still refuses it
    from qdffdt_bench.data import minari_io

    (minari_io.local_path("qdffdt/toy/stitch-v0") / minari_io.COLLECTOR_RECORD).unlink()
    res = CliRunner().invoke(app, [*base, "--set", "options.labels=fixed"])
    assert res.exit_code == 2
    assert "qdffdt/toy/stitch-v0: collected with labels = uniform, the spec asks fixed" in res.output


def test_probe_contexts_are_the_ones_a_rollout_builds():
    """[B, C, D] conditioned so that R̂_D = 10: tokens R̂ = 20, 20, 10 (C→D pays 10), timesteps 1-3; [I, J, D]: R̂
    stays R̂_D (nothing is paid on the way); uniform labels give all four labellings of the either-way arrows."""
    from qdffdt_toy.env import S
    from qdffdt_toy.probe import _contexts

    upper = list(_contexts("ABCD", 10.0, 10.0, "fixed", 3))
    assert len(upper) == 1
    obs, rtg, ts, acts = upper[0]
    assert [int(np.argmax(o)) for o in obs] == [S["B"], S["C"], S["D"]]
    assert rtg.tolist() == [20.0, 20.0, 10.0] and ts.tolist() == [1, 2, 3]
    assert acts.tolist() == [FIXED_LABELS["B"], FIXED_LABELS["C"], 0]
    lower = list(_contexts("AIJD", 1.0, 10.0, "uniform", 3))
    assert len(lower) == 4 and all(c[1].tolist() == [1.0, 1.0, 1.0] for c in lower)
    assert {tuple(c[3][:2]) for c in lower} == {(UP, UP), (UP, DOWN), (DOWN, UP), (DOWN, DOWN)}
    assert [len(c[0]) for c in _contexts("ABCD", 10.0, 10.0, "fixed", 1)] == [1]  # SSDT: D alone


def test_the_toy_passes_the_conformance_checker(toy):
    """qdffdt_bench.testing.check_suite (docs/plugins.md, step one) on task stitch, with 20 copies of each path
    instead of 500 (the data phase reads them twice): spec, env, data, 4 training steps, one episode."""
    from qdffdt_bench.testing import check_suite

    check_suite(toy, overrides={"options.copies": 20})
