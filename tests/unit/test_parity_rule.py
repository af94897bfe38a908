"""The parity rule of benchmarks/parity.py (issue 28), tested from its definition: our DT is at parity with
d3rlpy's when the two means' 95 % CIs overlap and the means differ by no more than half the narrower CI's width;
where the rule fails, the difference is called significant only when P(ours > peer)'s CI excludes 0.5."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def parity():
    spec = importlib.util.spec_from_file_location("parity_benchmark", REPO / "benchmarks" / "parity.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def row(mean: float, lo: float, hi: float, seeds: int = 5) -> dict:
    return {"mean": mean, "mean_ci": (lo, hi), "seeds": seeds}


def test_verdict_follows_the_rule(parity) -> None:
    # overlapping CIs, |50 − 52| = 2 ≤ min(20, 14) / 2 = 7: parity
    assert parity.verdict(row(50, 40, 60), row(52, 45, 59)) == "parity"
    # overlapping, but |50 − 60| = 10 > min(40, 4) / 2 = 2: the rule fails; P's CI holds 0.5, so inconclusive
    v = parity.verdict(row(50, 30, 70), row(60, 58, 62), {"p_ci": (0.3, 0.9)})
    assert v == "no parity by the rule (ours lower), the difference not significant: inconclusive at 5 seeds"
    # disjoint CIs and P's CI above 0.5: a shown gap
    gap = parity.verdict(row(80, 75, 85), row(20, 15, 25), {"p_ci": (0.9, 1.0)})
    assert gap == "no parity: ours higher, significant"
    # exactly at the half-width still counts as parity (≤)
    assert parity.verdict(row(50, 46, 54), row(54, 50, 58)) == "parity"


def test_compare_gives_rliables_probability_of_improvement_and_welch(parity) -> None:
    pytest.importorskip("rliable")
    high, low = [90.0, 91.0, 92.0, 93.0, 94.0], [10.0, 11.0, 12.0, 13.0, 14.0]
    c = parity.compare(high, low)
    assert c["p"] == pytest.approx(1.0) and c["p_ci"] == pytest.approx((1.0, 1.0))  # every run of X above every Y
    assert c["welch_p"] < 1e-6
    same = parity.compare(high, high)  # ties count half: P = 0.5 exactly, no difference
    assert same["p"] == pytest.approx(0.5) and same["welch_p"] == pytest.approx(1.0)
    assert parity.compare(high, low) == c  # numpy's global generator seeded around rliable: reproducible CIs


def test_the_run_record_reads_back_this_budget_and_keeps_the_others(parity, tmp_path) -> None:
    """runs.jsonl, the record a parity table is laid out from: runs at the asked budget come back by (task,
    implementation, seed); runs at another budget are kept verbatim; a broken line names the file and line."""
    import json
    from types import SimpleNamespace

    here = SimpleNamespace(steps=3000, eval_every=1000, episodes=10)
    curve = [{"step": 1000, "score": 20.0}, {"step": 3000, "score": 41.5}]
    lines = [{"task": "hopper-medium-replay", "implementation": "ours dt", "seed": 2, "budget": parity.budget(here),
              "curve": curve, "wall_s": 512.0},
             {"task": "hopper-medium-replay", "implementation": "ours dt", "seed": 2,
              "budget": {"steps": 1000, "eval_every": 500, "episodes": 10}, "curve": curve[:1], "wall_s": 170.0}]
    (tmp_path / parity.RECORD).write_text("".join(json.dumps(x) + "\n" for x in lines))
    found, other = parity.read_record(tmp_path, here)
    assert found == {("hopper-medium-replay", "ours dt", 2): {"curve": curve, "wall_s": 512.0}}
    assert [json.loads(x)["wall_s"] for x in other] == [170.0]
    assert parity.read_record(tmp_path / "absent", here) == ({}, [])
    (tmp_path / parity.RECORD).write_text('{"task": "hopper-medium-replay"}\n')
    with pytest.raises(SystemExit, match=r"runs\.jsonl: line 1: not a run record"):
        parity.read_record(tmp_path, here)


def test_an_implementations_ci_does_not_depend_on_the_other_rows(parity) -> None:
    """rliable resamples from numpy's global generator: one bootstrap per implementation, each from the same seed,
    so a row's CI is the same whichever reference points stand beside it (and the mean is the seeds' mean)."""
    ours, peer, ref = [50.5, 34.0, 51.6, 38.9, 51.1], [35.1, 53.3, 24.6, 36.9, 32.0], [6.0, 17.1, 22.8, 27.2, 15.0]
    alone = {r["implementation"]: r for r in parity.summarise({"t": {"ours dt": ours, "d3rlpy DT": peer}})}
    beside = {r["implementation"]: r for r in parity.summarise({"t": {"ref": ref, "d3rlpy DT": peer, "ours dt": ours}})}
    for impl in ("ours dt", "d3rlpy DT"):
        assert alone[impl]["mean_ci"] == beside[impl]["mean_ci"] and alone[impl]["iqm_ci"] == beside[impl]["iqm_ci"]
    assert alone["ours dt"]["mean"] == pytest.approx(sum(ours) / 5)
    lo, hi = alone["ours dt"]["mean_ci"]
    assert lo < sum(ours) / 5 < hi and min(ours) <= lo and hi <= max(ours)


def makespan(units: list[list[tuple]], jobs: int, cost) -> float:
    """Wall time of ``jobs`` workers taking ``units`` (each a list of runs done end to end) off one queue in order,
    as the benchmark's pool does."""
    free = [0.0] * jobs
    for u in units:
        i = free.index(min(free))
        free[i] += sum(cost(j) for j in u)
    return max(free)


def test_the_schedule_runs_the_pair_first_and_the_longest_first(parity) -> None:
    order = [("hopper", s, n, side, al) for s in range(5) for n, side, al in parity.implementations(
        "td3+bc,iql,qrc-mlp,qdffdt,qrc-transformer")]
    queue = parity.schedule(order, 2)
    assert sorted(queue) == sorted(order)  # every run once
    assert {j[2] for j in queue[:10]} == set(parity.PARITY)  # the pair's 10 runs before any reference point

    def cost(j):
        return parity.RUN_S[(j[3], j[4])]

    assert [cost(j) for j in queue[:10]] == sorted((cost(j) for j in queue[:10]), reverse=True)
    assert [cost(j) for j in queue[10:]] == sorted((cost(j) for j in queue[10:]), reverse=True)
    # the order this replaced: d3rlpy's DT runs, our dt's seeds as one chain, d3rlpy's reference runs, then each of
    # our reference variants' seeds as one chain, in --reference's order
    chains: dict = {}
    for j in order:
        chains.setdefault((j[0], j[2]) if j[3] == "ours" else j, []).append(j)
    rank = {("peer", True): 0, ("ours", True): 1, ("peer", False): 2, ("ours", False): 3}
    old = sorted(chains.values(), key=lambda u: rank[(u[0][3], u[0][2] in parity.PARITY)])
    total = sum(cost(j) for j in order)
    assert makespan([[j] for j in queue], 2, cost) <= total / 2 + max(cost(j) for j in order)  # list scheduling
    assert makespan([[j] for j in queue], 2, cost) < makespan(old, 2, cost)
    assert parity.schedule(order, 1) == order  # one at a time: the implementations alternate, seed by seed
