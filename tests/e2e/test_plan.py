"""``run`` says what it will do and what it will cost before it does any of it (qdffdt_bench/plan.py), through
the CLI: the plan precedes all work, ``--dry-run`` writes nothing, and the estimate matches a real job."""

import inspect
import re
import time

import pytest
from typer.testing import CliRunner

from qdffdt_bench import cli
from qdffdt_bench.run.plan import duration

runner = CliRunner()
TOY_SMOKE = ["run", "--suite", "toy", "--task", "stitch", "--variant", "qdffdt", "--preset", "smoke"]


@pytest.fixture
def empty_store(tmp_path, monkeypatch):
    store = tmp_path / "store"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(store))
    return store


def invoke(*args):
    return runner.invoke(cli.app, [str(a) for a in args])


def seconds(text: str) -> float:
    """The inverse of plan.duration for what it prints below two days: "45 s", "7 min", "2 h 10 min", "3 h"."""
    m = re.fullmatch(r"(\d+) s|(\d+) min|(\d+) h(?: (\d+) min)?", text)
    assert m, text
    s, mins, h, hm = m.groups()
    return float(s) if s else 60.0 * float(mins) if mins else 3600.0 * float(h) + 60.0 * float(hm or 0)


def estimate_of(output: str) -> float:
    return seconds(re.search(r"^estimate: about (.+?) on this", output, re.M).group(1))


def test_durations_read_back():
    for s in (3, 45, 300, 7260, 10800):
        assert abs(seconds(duration(s)) - s) <= 30
    assert duration(5 * 86400) == "5.0 days"


def test_dry_run_prints_the_plan_and_writes_nothing(tmp_path, empty_store):
    res = invoke(*TOY_SMOKE, "--dry-run", "--out", tmp_path / "runs")
    assert res.exit_code == 0, res.output
    out = res.output
    assert "plan: toy qdffdt, preset smoke, on cpu: 1 task × 1 seed = 1 run" in out
    assert "data   qdffdt/toy/stitch-v0: not in the local store: to collect here, 4,000 env steps" in out
    assert "a locally generated stand-in" in out
    assert "train  V 100 + α 100 + policy 1,000 steps, batch 64; 4 evaluations × 100 episodes" in out
    assert re.search(r"model  transformer \+ local MLP: K 3, embed 64, .*; [\d,]+ parameters \(policy", out)
    assert estimate_of(out) > 0
    # what the probe measured under, and which part of the total the task's own line leaves out (issue 47, item 6)
    assert re.search(r"measured under a load of [\d.]+ on \d+ cores", out)
    assert "(training and evaluation; the collection is in the estimate below)" in out and "  collection  " in out
    assert not (tmp_path / "runs").exists()  # no run directory
    assert not [p for p in empty_store.rglob("*") if p.is_file()]  # no dataset (Minari may make the empty store)
    assert "run directory" not in out and "collected" not in out


def test_run_defaults_to_device_auto():
    assert inspect.signature(cli.run).parameters["device"].default.default == "auto"


def test_the_plan_comes_first_and_its_estimate_is_in_the_jobs_units(tmp_path, empty_store):
    """A real smoke job (collection, V, α, 300 policy steps, 3 evaluations: ~20 s here): the plan and estimate are
    printed before the dataset is collected, and the estimate has the job's order of magnitude (within 10× of its
    measured time, the probe printed with the estimate taken off: a slip of units, s for min, fails it). The 2×
    accuracy target is timed, so it is a benchmark, not this test: benchmarks/bench_plan.py."""
    t0 = time.perf_counter()
    res = invoke(*TOY_SMOKE, "--out", tmp_path / "runs")
    wall = time.perf_counter() - t0
    assert res.exit_code == 0, res.output
    out = res.output
    assert out.index("plan: toy qdffdt") < out.index("estimate: about") < out.index("run directory:") \
        < out.index("dataset qdffdt/toy/stitch-v0: collected")
    probe_s = float(re.search(r"from a ([\d.]+) s probe", out).group(1))
    job, estimate = wall - probe_s, estimate_of(out)
    print(f"estimate {estimate:.0f} s, job {job:.1f} s (probe {probe_s:.1f} s)")
    assert job / 10 <= estimate <= 10 * job

    again = invoke(*TOY_SMOKE, "--dry-run", "--out", tmp_path / "runs")
    assert "= 1 run (1 already complete: skipped)" in again.output
    assert "estimate: nothing to do (every run is complete)" in again.output
    # --seed K: that seed's run alone (seed 0 is the one just made; seed 1 is not)
    assert "= 1 run (1 already complete: skipped)" in invoke(*TOY_SMOKE, "--seed", 0, "--dry-run", "--out",
                                                             tmp_path / "runs").output
    other = invoke(*TOY_SMOKE, "--seed", 1, "--dry-run", "--out", tmp_path / "runs")
    assert other.exit_code == 0 and "= 1 run\n" in other.output and "already complete" not in other.output
    both = invoke(*TOY_SMOKE, "--seed", 1, "--seeds", 2, "--dry-run", "--out", tmp_path / "runs")
    assert both.exit_code != 0 and "--seed: expected one seed >= 0, without --seeds (got --seed 1 --seeds 2)" \
        in both.output


def test_a_gpu_scale_job_on_a_cpu_is_called_one_and_the_small_presets_named(tmp_path, empty_store):
    res = invoke("run", "--suite", "toy", "--task", "stitch", "--set", "train.steps=2000000", "--dry-run",
                 "--out", tmp_path / "runs")
    assert res.exit_code == 0, res.output
    assert "preset paper, on cpu: 1 task × 10 seeds = 10 runs" in res.output
    assert "note: this is a GPU-scale job: the paper's settings" in res.output
    assert "--preset smoke" in res.output and "--device auto (the default)" in res.output
    small = invoke(*TOY_SMOKE, "--dry-run", "--out", tmp_path / "runs")
    assert "GPU-scale" not in small.output
