"""Multi-candidate inference (Algorithm 1, end) and batched evaluation."""

import io

import gymnasium as gym
import numpy as np
import pytest
import torch

from conftest import make_spec
from qdffdt_bench.algo.learner import Learner, select_candidates
from qdffdt_bench.data.normalizers import IdentityNormalizer
from qdffdt_bench.nn.encoders import VectorEncoder
from qdffdt_bench.run.evaluate import candidate_rtgs, evaluate

# every test here compares two computations of floats: `nox -s kernels` reruns them at lower kernel levels
pytestmark = pytest.mark.kernels


def test_select_candidates_argmax_per_env():
    acts = torch.tensor([[[0.1], [0.2], [0.3]], [[1.0], [2.0], [3.0]]])
    q = torch.tensor([[1.0, 5.0, 2.0], [0.0, -1.0, -3.0]])
    assert torch.equal(select_candidates(acts, q), torch.tensor([[0.2], [1.0]]))
    assert torch.equal(select_candidates(acts, None), torch.tensor([[0.1], [1.0]]))  # no Q: first target


def test_candidate_rtgs_tile_targets_and_noise_only_extra_rows(fake):
    spec = make_spec(fake, sets=["eval.targets=[20.0, 10.0]", "eval.candidate_noise=0.5"])
    rows = candidate_rtgs(spec.eval, 10.0, 5, torch.Generator().manual_seed(0))
    assert torch.equal(rows[:2], torch.tensor([2.0, 1.0]))
    assert not torch.equal(rows[2:], torch.tensor([2.0, 1.0, 2.0]))


def test_candidates_scored_by_min_of_target_critics(fake):
    spec = make_spec(fake, variant="qdffdt")
    torch.manual_seed(0)
    ln = Learner(spec, (4,), 2, False, VectorEncoder)
    s, a = torch.randn(7, 4), torch.rand(7, 2)
    q1, q2 = ln.critic_target(s, a)
    assert torch.equal(ln.candidate_values(s, a), torch.minimum(q1, q2))
    ld = Learner(spec, (4,), 3, True, VectorEncoder)
    acts = torch.tensor([0, 2, 1, 1, 0, 2, 2])
    q1, q2 = ld.critic_target(s)
    assert torch.equal(ld.candidate_values(s, acts), torch.minimum(q1, q2).gather(1, acts[:, None])[:, 0])


def test_batched_evaluation_matches_one_env_at_a_time(fake):
    """Greedy actions in a deterministic env: E parallel envs × M candidates give the same episodes as
    one env (contexts do not leak between rows; the K = 3 window slides on the 4-step episodes of the
    fork with branches of 3 cells)."""
    for variant, m in (("qdffdt", 4), ("dt", 1)):
        spec = make_spec(fake, variant=variant, sets=["eval.sample_discrete=false", f"eval.n_candidates={m}",
                                                      "eval.targets=[1.0, 0.5]", "eval.candidate_noise=0.3",
                                                      "options.branch_len=3"])
        torch.manual_seed(0)
        ln = Learner(spec, (9,), 2, True, VectorEncoder)
        one = evaluate(ln, fake, spec.model_copy(update={"eval": spec.eval.model_copy(update={"n_envs": 1})}),
                       IdentityNormalizer(), seed=0, episodes=6)
        many = evaluate(ln, fake, spec, IdentityNormalizer(), seed=0, episodes=6)
        assert len(one["returns"]) == len(many["returns"]) == 6
        if m == 1:  # with candidate noise the per-episode RTG draws differ in order, not in kind
            assert one["returns"] == many["returns"]
        assert set(many["returns"]) <= {0.0, 1.0}
        assert np.mean(many["scores"]) == 100 * np.mean(np.array(many["returns"]) == 1.0)


def test_variants_without_q_are_evaluated_once_per_target(fake):
    """As DT's own evaluation: every target of eval.targets, same seeds; the headline is the first target's.
    Q variants choose among candidates instead, in one evaluation."""
    sets = ["eval.targets=[1.0, 0.0]", "eval.sample_discrete=false"]
    spec = make_spec(fake, variant="dt", sets=sets)
    torch.manual_seed(0)
    ln = Learner(spec, (7,), 2, True, VectorEncoder)
    res = evaluate(ln, fake, spec, IdentityNormalizer(), seed=0, episodes=4)
    assert [r["target"] for r in res["per_target"]] == [1.0, 0.0]
    first = evaluate(ln, fake, spec.model_copy(update={"eval": spec.eval.model_copy(update={"targets": [1.0]})}),
                     IdentityNormalizer(), seed=0, episodes=4)
    assert res["per_target"][0]["score_mean"] == res["score_mean"] == first["score_mean"]
    assert res["returns"] == first["returns"]
    q = make_spec(fake, variant="qdffdt", sets=sets)
    assert "per_target" not in evaluate(Learner(q, (7,), 2, True, VectorEncoder), fake, q, IdentityNormalizer(),
                                        seed=0, episodes=4)


def test_async_envs_give_the_episodes_of_sync_ones(fake):
    """``eval.vector = "async"`` (each env in a worker process) changes where the envs step, not what happens:
    same seeds, same returns and scores as stepping them in this process."""
    spec = make_spec(fake, variant="qdffdt", sets=["eval.sample_discrete=true", "eval.n_candidates=3",
                                                   "eval.n_envs=3", "options.branch_len=3"])
    torch.manual_seed(0)
    ln = Learner(spec, (9,), 2, True, VectorEncoder)
    res = {mode: evaluate(ln, fake, spec.model_copy(update={"eval": spec.eval.model_copy(update={"vector": mode})}),
                          IdentityNormalizer(), seed=4, episodes=7) for mode in ("sync", "async")}
    assert len(res["sync"]["returns"]) == 7
    # as a sweep's worker evaluates: spawned env workers (whatever the env is sent with is pickled) and progress
    # printed through a console, whose lock cannot be pickled
    import multiprocessing

    from rich.console import Console

    from qdffdt_bench.util.progress import make_progress

    method = multiprocessing.get_start_method()
    multiprocessing.set_start_method("spawn", force=True)
    try:
        with make_progress(Console(file=io.StringIO())) as progress:
            async_spec = spec.model_copy(update={"eval": spec.eval.model_copy(update={"vector": "async"})})
            shown = evaluate(ln, fake, async_spec, IdentityNormalizer(), seed=4, episodes=7, progress=progress)
    finally:
        multiprocessing.set_start_method(method, force=True)
    assert shown["returns"] == res["sync"]["returns"]
    for key in ("returns", "scores", "successes"):
        assert res["async"][key] == res["sync"][key]
    from qdffdt_bench.run.evaluate import make_vector_env

    for mode, kind in (("sync", gym.vector.SyncVectorEnv), ("async", gym.vector.AsyncVectorEnv)):
        env = make_vector_env(fake, spec.model_copy(update={"eval": spec.eval.model_copy(update={"vector": mode})}), 3)
        assert isinstance(env, kind)
        env.close()


def test_selection_rules_pick_by_argmax_softmax_or_first():
    """argmax of Q (Algorithm 1), a draw from softmax(Q / T) (seeded: the same draws for the same generator), or
    the first candidate whatever Q says."""
    acts = torch.tensor([[[0.1], [0.2], [0.3]], [[1.0], [2.0], [3.0]]])
    q = torch.tensor([[0.0, 0.0, 50.0], [3.0, 0.0, 0.0]])
    assert torch.equal(select_candidates(acts, q, "first"), torch.tensor([[0.1], [1.0]]))
    assert torch.equal(select_candidates(acts, q, "softmax", 1.0, torch.Generator().manual_seed(0)),
                       select_candidates(acts, q, "argmax"))  # softmax's mass ~1 on the best at T = 1 here
    flat = torch.zeros(1, 3)
    picks = [select_candidates(acts[:1], flat, "softmax", 1.0, g).item()
             for g in [torch.Generator().manual_seed(0)] for _ in range(300)]
    assert {round(p, 1) for p in picks} == {0.1, 0.2, 0.3}  # equal Q: every candidate drawn
    counts = np.bincount([int(round(p * 10)) - 1 for p in picks], minlength=3)
    assert counts.min() > 60  # about a third each


def _rollout_spec(fake, variant, *extra):
    return make_spec(fake, variant=variant, sets=["eval.sample_discrete=false", "eval.n_candidates=4",
                                                  "eval.targets=[1.0, 0.5]", "eval.candidate_noise=0.3",
                                                  "options.branch_len=3", "eval.n_envs=2", *extra])


def test_a_rule_scores_what_the_same_weights_do_under_it_alone(fake):
    """eval.rules on fixed weights in the deterministic fork (greedy actions): "first" over 4 candidates gives
    the episodes of the first target alone with one candidate; "per_target" gives each target alone; the
    headline's own rule is the headline; rules that need Q are left out for a variant without it."""
    torch.manual_seed(0)
    spec = _rollout_spec(fake, "qdffdt", 'eval.rules=["first", "per_target", "argmax", "softmax"]')
    ln = Learner(spec, (9,), 2, True, VectorEncoder)
    res = evaluate(ln, fake, spec, IdentityNormalizer(), seed=0, episodes=6)
    alone = [evaluate(ln, fake, _rollout_spec(fake, "qdffdt", f"eval.targets=[{t}]", "eval.n_candidates=1"),
                      IdentityNormalizer(), seed=0, episodes=6) for t in (1.0, 0.5)]
    rules = res["rules"]
    assert set(rules) == {"first", "per_target", "argmax", "softmax"}
    assert rules["argmax"] == {"score_mean": res["score_mean"], "return_mean": res["return_mean"]}
    assert rules["first"]["return_mean"] == alone[0]["return_mean"]
    assert [r["score_mean"] for r in rules["per_target"]["per_target"]] == [a["score_mean"] for a in alone]
    dt = _rollout_spec(fake, "dt", 'eval.rules=["argmax", "first", "per_target"]')
    res = evaluate(Learner(dt, (9,), 2, True, VectorEncoder), fake, dt, IdentityNormalizer(), seed=0, episodes=6)
    assert set(res["rules"]) == {"first", "per_target"}  # no Q: no argmax
    assert res["rules"]["first"]["score_mean"] == res["score_mean"] == res["per_target"][0]["score_mean"]
    assert res["rules"]["per_target"]["per_target"] == res["per_target"]


def test_data_targets_condition_on_the_datas_own_return_quantiles(fake):
    """Rule data_targets: the targets become eval.target_quantiles of the dataset's episode returns (numpy's
    linear quantiles, highest first); on fixed weights its score is that of an evaluation with those targets as
    eval.targets (a Q variant selecting among them, a variant without Q scored by the first alone)."""
    from qdffdt_bench.run.evaluate import data_targets

    spec = _rollout_spec(fake, "qdffdt", 'eval.rules=["data_targets"]', "eval.target_quantiles=[0.5, 1.0]")
    returns = np.array([0.0, 0.0, 1.0, 1.0, 1.0])
    assert data_targets(spec, returns) == [1.0, 1.0]  # max first, then the median
    assert data_targets(spec, np.array([0.0, 1.0, 2.0, 4.0])) == [4.0, 1.5]
    torch.manual_seed(0)
    ln = Learner(spec, (9,), 2, True, VectorEncoder)
    targets = [0.8, 0.2]
    res = evaluate(ln, fake, spec, IdentityNormalizer(), seed=0, episodes=6, targets_from_data=targets)
    same = evaluate(ln, fake, _rollout_spec(fake, "qdffdt", "eval.targets=[0.8, 0.2]"), IdentityNormalizer(),
                    seed=0, episodes=6)
    assert res["rules"]["data_targets"]["score_mean"] == same["score_mean"]
    assert res["rules"]["data_targets"]["targets"] == targets
    assert "data_targets" not in evaluate(ln, fake, spec, IdentityNormalizer(), seed=0, episodes=6)["rules"]
    dt = _rollout_spec(fake, "dt", 'eval.rules=["data_targets"]')
    ln = Learner(dt, (9,), 2, True, VectorEncoder)
    res = evaluate(ln, fake, dt, IdentityNormalizer(), seed=0, episodes=6, targets_from_data=targets)
    first = evaluate(ln, fake, _rollout_spec(fake, "dt", "eval.targets=[0.8]"), IdentityNormalizer(), seed=0,
                     episodes=6)
    rule = res["rules"]["data_targets"]
    assert rule["score_mean"] == first["score_mean"] and [r["target"] for r in rule["per_target"]] == targets


def test_a_q_evaluation_records_the_critics_picks_spread_and_calibration(fake):
    """Issue 45, item 2, on fixed weights: one pick per counted step (every step of every counted episode), one
    start-state Q per episode, and at γ = 1 the discounted return is the return times reward_scale; the first
    rule picks nothing, so it records nothing; neither does a variant without Q."""
    torch.manual_seed(0)
    spec = _rollout_spec(fake, "qdffdt", "train.gamma=1.0", "data.reward_scale=2.0")
    ln = Learner(spec, (9,), 2, True, VectorEncoder)
    res = evaluate(ln, fake, spec, IdentityNormalizer(), seed=0, episodes=6)
    c = res["critic"]
    assert len(c["picks"]) == 4 and sum(c["picks"]) == c["steps"] >= 6 and c["starts"] == 6
    assert c["q_spread_mean"] >= 0 and c["q_start_mean"] is not None
    assert c["return_discounted_mean"] == pytest.approx(2.0 * res["return_mean"])
    first = _rollout_spec(fake, "qdffdt", 'eval.selection="first"')
    assert "critic" not in evaluate(ln, fake, first, IdentityNormalizer(), seed=0, episodes=6)
    dt = _rollout_spec(fake, "dt")
    assert "critic" not in evaluate(Learner(dt, (9,), 2, True, VectorEncoder), fake, dt, IdentityNormalizer(), seed=0,
                                    episodes=6)


def test_qt_candidate_rows_are_built_as_qts_inference_builds_them():
    """QT's set at one step: each target's history ⌊m/T⌋ times (target-major), the rest fresh N(0, 1) histories,
    N(0, 0.1²) on the current RTG of every row past the first T only, the last row's current RTG the critic's
    where the episode has a previous step; the histories before the current position untouched."""
    from qdffdt_bench.run.evaluate import qt_candidate_rows

    E, T, K, m = 2, 3, 4, 11
    hist = torch.arange(E * T * K, dtype=torch.float32).view(E, T, K)
    length = torch.tensor([2, 4])
    critic = torch.tensor([-7.0, -9.0])
    rows = qt_candidate_rows(hist, length, m, torch.Generator().manual_seed(0), critic, torch.tensor([False, True]))
    assert rows.shape == (E, m, K)
    tiled = hist.repeat_interleave(3, dim=1)  # ⌊11/3⌋ = 3 copies of each target, target-major
    for e in range(E):
        cur = int(length[e]) - 1
        past = [k for k in range(K) if k != cur]
        assert torch.equal(rows[e, :9][:, past], tiled[e][:, past])  # only the current RTG is touched
        assert torch.equal(rows[e, :T, cur], tiled[e, :T, cur])  # the first T rows exactly the targets
        jitter = rows[e, T:9, cur] - tiled[e, T:9, cur]
        assert (jitter != 0).all() and jitter.abs().max() < 0.5  # N(0, 0.1²)
        assert not torch.equal(rows[e, 9:], torch.zeros(2, K))  # two fresh N(0, 1) rows
    assert rows[1, m - 1, 3] == -9.0  # the critic's row where there is a previous step
    assert rows[0, m - 1, 1] != -7.0  # none at an episode's first step: the drawn row stays
    same = qt_candidate_rows(hist, length, m, torch.Generator().manual_seed(0), critic, torch.tensor([False, True]))
    assert torch.equal(rows, same)  # the evaluation's generator makes it reproducible


def test_rule_qt_is_qts_inference_and_its_first_row_the_first_target(fake):
    """Rule qt scores QT's 50-candidate softmax inference for Q variants only; with QT's set and no selection
    (the first row), a Q variant does exactly what it does conditioned on the first target alone."""
    torch.manual_seed(0)
    spec = _rollout_spec(fake, "qdffdt", 'eval.rules=["qt"]')
    ln = Learner(spec, (9,), 2, True, VectorEncoder)
    res = evaluate(ln, fake, spec, IdentityNormalizer(), seed=0, episodes=6)
    assert set(res["rules"]) == {"qt"} and np.isfinite(res["rules"]["qt"]["score_mean"])
    first_row = evaluate(ln, fake, _rollout_spec(fake, "qdffdt", 'eval.candidates="qt"', 'eval.selection="first"'),
                         IdentityNormalizer(), seed=0, episodes=6)
    alone = evaluate(ln, fake, _rollout_spec(fake, "qdffdt", "eval.targets=[1.0]", "eval.n_candidates=1"),
                     IdentityNormalizer(), seed=0, episodes=6)
    assert first_row["return_mean"] == alone["return_mean"]
    dt = _rollout_spec(fake, "dt", 'eval.rules=["qt"]')
    assert evaluate(Learner(dt, (9,), 2, True, VectorEncoder), fake, dt, IdentityNormalizer(), seed=0,
                    episodes=6)["rules"] == {}


def test_qt_candidates_need_a_row_for_every_target(fake):
    from qdffdt_bench.util.errors import BenchError

    with pytest.raises((BenchError, ValueError), match="n_candidates"):
        make_spec(fake, sets=['eval.candidates="qt"', "eval.n_candidates=1", "eval.targets=[1.0, 0.5]"])


@pytest.mark.parametrize("variant,extra", [
    ("qdffdt", []), ("dt", []), ("dt", ["eval.targets=[1.0]"]),
    ("qdffdt", ['eval.rules=["first", "softmax", "argmax", "per_target", "data_targets", "qt"]']),
    ("dt", ['eval.rules=["first", "softmax", "per_target", "data_targets", "qt"]']),
])
def test_the_plan_counts_the_rollouts_an_evaluation_plays(fake, monkeypatch, variant, extra):
    """rollouts_per_evaluation (what the plan's estimate multiplies by) is the number of episode sets evaluate
    plays: the headline, each target alone without Q, and every further rule that applies."""
    from qdffdt_bench.run import evaluate as ev

    spec = _rollout_spec(fake, variant, *extra)
    played = []
    real = ev._evaluate
    monkeypatch.setattr(ev, "_evaluate", lambda *a, **k: (played.append(1), real(*a, **k))[1])
    torch.manual_seed(0)
    ev.evaluate(Learner(spec, (9,), 2, True, VectorEncoder), fake, spec, IdentityNormalizer(), seed=0, episodes=2,
                targets_from_data=[0.8, 0.2, 0.1, 0.0])
    assert len(played) == ev.rollouts_per_evaluation(spec)
