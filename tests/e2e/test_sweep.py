"""Sweeps: the shipped sweep files resolve; a local sweep killed mid-way and re-run ends with every cell done
once and identical to the cells run one by one; a failed cell is reported and the others go on; a Ray sweep
runs on a real local Ray cluster."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import REPO
from qdffdt_bench.run.sweep import Grid, expand, load_sweep, narrow, sweep, sweep_grids
from qdffdt_bench.store.runs import read_jsonl
from qdffdt_bench.util.errors import BenchError, SpecError

TINY = {"train.steps": 20, "train.eval_every": 10, "train.checkpoint_every": 10, "value.v_steps": 5,
        "value.alpha_steps": 5, "eval.episodes": 5}


def grid_file(tmp_path) -> Path:
    """2 variants × 2 option sets × 2 seeds of the toy."""
    tiny = ", ".join(f'"{k}" = {v}' for k, v in TINY.items())
    p = tmp_path / "grid.toml"
    p.write_text(f'''name = "tiny"
[[grid]]
suites = ["toy"]
tasks = ["stitch"]
variants = ["dt", "qrc-mlp"]
presets = ["smoke"]
seeds = 2
options = [{{ {tiny} }}, {{ {tiny}, "train.lambda_bc" = 10.0 }}]
''')
    return p


def test_shipped_sweep_files_resolve_to_their_cells(registry, tmp_path, monkeypatch):
    """Every sweep file a plugin ships (``sweeps/`` in its package) expands; ``fig4``, one file in each of two
    plugins, is both joined; a name no plugin ships is refused naming those that exist."""
    files = sorted((REPO / "plugins").glob("qdffdt_*/sweeps/*.toml"))
    assert {f.stem for f in files} >= {"table1", "fig4", "fig5", "antmaze_cpu", "kitchen_cpu", "adroit_cpu"}
    for f in files:
        assert expand(list(load_sweep(f).grid), tmp_path, registry), f
    fig4 = sweep_grids("fig4", registry)
    assert [g.suites for g in fig4] == [["maze2d"], ["mujoco"]]  # in plugin order
    assert sweep_grids(REPO / "plugins" / "qdffdt_maze" / "sweeps" / "fig4.toml", registry) == fig4[:1]  # a path
    with pytest.raises(BenchError, match=r"sweep 'fig44': not a file, and no installed plugin ships .*fig4, fig5"):
        sweep_grids("fig44", registry)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "fig4").mkdir()  # a directory of that name (a sweep's --out) is not the sweep file
    assert sweep_grids("fig4", registry) == fig4
    with pytest.raises(SpecError, match=r"fig4: not a regular file"):
        load_sweep(tmp_path / "fig4")
    cells = expand(sweep_grids("table1", registry), tmp_path, registry)
    assert len(cells) == 2 * 10 + 2 * 4 * 10  # DT, SSDT; QT-style variants at four λ (η = 1/λ); 10 seeds each
    assert len({c.run_dir for c in cells}) == len(cells)


def test_part_of_a_joined_sweep_file_runs_alone(registry, tmp_path):
    """--suites / --tasks / --variants keep only a sweep file's cells on those (each grid split per suite); a
    name the file does not hold, or names no cell holds together, is one line."""
    grids = sweep_grids("table2_cpu", registry)
    part = narrow(grids, registry, None, ["umaze", "partial"], ["dt"], "table2_cpu")
    assert sorted((g.suites, g.tasks, g.variants) for g in part) == [
        (["antmaze"], ["umaze"], ["dt"]), (["kitchen"], ["partial"], ["dt"]), (["maze2d"], ["umaze"], ["dt"])]
    cells = expand(part, tmp_path, registry)
    assert {(c.suite, c.task, c.variant) for c in cells} == {("maze2d", "umaze", "dt"), ("antmaze", "umaze", "dt"),
                                                            ("kitchen", "partial", "dt")}
    assert len(cells) == 3 * 5  # 5 seeds each, as the file says
    with pytest.raises(BenchError, match=r"--tasks: umazex not in table2_cpu \(its tasks: .*partial"):
        narrow(grids, registry, None, ["umazex"], None, "table2_cpu")
    with pytest.raises(BenchError, match=r"table2_cpu: no cell has these --suites, --tasks and --variants together"):
        narrow(grids, registry, ["kitchen"], ["umaze"], None, "table2_cpu")


def test_a_bad_sweep_file_is_one_line_per_error(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text('name = "x"\n[[grid]]\nsuites = ["toy"]\nvariant = ["dt"]\n')
    with pytest.raises(SpecError) as e:
        load_sweep(p)
    assert e.value.lines == [f"{p}: grid.0.variants: Field required", f"{p}: grid.0.variant: Extra inputs are not "
                                                                      'permitted (got ["dt"])']


@pytest.mark.slow  # ~45 s on an AVX2 CPU: a long end-to-end test (`nox -s slow`, which CI runs)
@pytest.mark.kernels
def test_local_sweep_killed_and_rerun_matches_the_cells_run_one_by_one(tmp_path, registry):
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cli = [sys.executable, "-m", "qdffdt_bench.cli", "sweep", str(grid_file(tmp_path)), "--out", str(tmp_path / "a"),
           "--jobs", "2"]
    proc = subprocess.Popen(cli, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    while time.time() < deadline and len(list((tmp_path / "a").glob("toy/stitch/*/seed*/summary.json"))) < 2:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert len(list((tmp_path / "a").glob("toy/stitch/*/seed*/summary.json"))) < 8, "finished before the kill"
    time.sleep(1)  # the workers die with the driver (PR_SET_PDEATHSIG): nothing is writing now
    before = {p: p.stat().st_mtime_ns for p in (tmp_path / "a").rglob("*") if p.is_file()}
    time.sleep(1)
    assert before == {p: p.stat().st_mtime_ns for p in (tmp_path / "a").rglob("*") if p.is_file()}
    res = subprocess.run(cli, env=env, capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "sweep: 8 of 8 cells done, 0 failed" in res.stdout
    done = sorted((tmp_path / "a").glob("toy/stitch/*/seed*/summary.json"))
    assert len(done) == 8
    # the same cells, one by one, in this process
    one = sweep(list(load_sweep(grid_file(tmp_path)).grid), tmp_path / "b", jobs=1, registry=registry)
    assert all(r["ok"] for r in one) and len(one) == 8
    for s in done:
        twin = tmp_path / "b" / s.relative_to(tmp_path / "a")
        a, b = json.loads(s.read_text()), json.loads(twin.read_text())
        for key in ("final_score", "best_score_during_training", "alpha_hat"):
            assert a[key] == b[key], key
        assert read_jsonl(s.parent / "eval.jsonl") == read_jsonl(twin.parent / "eval.jsonl")
        steps = [r["step"] for r in read_jsonl(s.parent / "metrics.jsonl")]
        assert steps == sorted(set(steps))  # every row once, in order


def test_a_failed_cell_is_reported_with_its_log_and_the_others_go_on(tmp_path, registry, capsys):
    grids = [Grid(suites=["toy"], tasks=["stitch"], variants=["qrc-mlp"], presets=["smoke"], seeds=1,
                  options=[TINY, {**TINY, "data.reward_scale": 1e38}])]  # the second one's critic overflows
    results = sweep(grids, tmp_path, jobs=1, registry=registry)
    ok, bad = [r for r in results if r["ok"]], [r for r in results if not r["ok"]]
    assert len(ok) == 1 and len(bad) == 1 and "training diverged at policy step 1" in bad[0]["error"]
    assert "training diverged" in Path(bad[0]["log"]).read_text()
    out = capsys.readouterr().out
    assert f"(log: {bad[0]['log']})" in out and "sweep: 1 of 2 cells done, 1 failed" in out


def test_a_local_sweep_collects_each_dataset_when_its_first_cell_starts(tmp_path, registry, capsys, monkeypatch):
    """From an empty store, the first task trains before the second task's dataset is collected (collecting all of
    a sweep's datasets first kept Table 2's first cell waiting for hours); a dataset no source can give is refused
    in one line before anything is collected or trained."""
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "store"))
    grids = [Grid(suites=["toy"], tasks=["stitch", "stitch-fixed"], variants=["dt"], presets=["smoke"], seeds=1,
                  options=[TINY])]
    results = sweep(grids, tmp_path / "runs", jobs=1, registry=registry)
    assert [r["ok"] for r in results] == [True, True]
    out = capsys.readouterr().out
    order = ["dataset qdffdt/toy/stitch-v0: collected", "done toy/stitch dt", "dataset qdffdt/toy/stitch-fixed-v0: "
             "collected", "done toy/stitch-fixed dt"]
    assert [out.index(line) for line in order] == sorted(out.index(line) for line in order), out
    # finished cells need no data: with the store emptied, the same sweep collects nothing and skips them
    shutil.rmtree(tmp_path / "store")
    again = sweep(grids, tmp_path / "runs", jobs=1, registry=registry)
    assert [r["ok"] for r in again] == [True, True] and "collected" not in capsys.readouterr().out
    assert not (tmp_path / "store").exists() or not list((tmp_path / "store").rglob("*.json"))

    missing = tmp_path / "absent.hdf5"
    bad = [Grid(suites=["toy"], tasks=["stitch-fixed"], variants=["dt"], presets=["smoke"], seeds=1,
                options=[TINY, {**TINY, "data.hdf5_path": str(missing)}])]
    with pytest.raises(BenchError, match="absent.hdf5"):
        sweep(bad, tmp_path / "runs2", jobs=1, registry=registry)
    assert not list((tmp_path / "runs2").glob("toy/*"))  # nothing ran, not even the good cell


RAY_SCRIPT = """
set -u
ip link set lo up
ip -o link show > "$SHORT/links.txt"
MINARI_DATASETS_PATH="$CLUSTER_STORE" ray start --head --node-ip-address 127.0.0.1 --port 6391 --num-cpus 2 \\
    --include-dashboard=false --disable-usage-stats --temp-dir "$SHORT" > "$SHORT/start.txt" 2>&1 || exit 90
trap 'ray stop --force > /dev/null 2>&1' EXIT
"$PYTHON" -m qdffdt_bench.cli sweep "$@"
rc=$?
ss -ltnH > "$SHORT/listening.txt" 2>&1
exit $rc
"""


def test_ray_sweep_on_a_local_cluster(tmp_path, toy, monkeypatch):
    """A real Ray cluster in a network namespace of its own (only loopback exists there, whatever Ray binds),
    started with another dataset store than the driver's, holding another dataset at the same id: every cell
    trains on the driver's dataset (the driver sends its location and hash), and both cells finish."""
    pytest.importorskip("ray")
    import tempfile

    from conftest import make_spec
    from qdffdt_bench.data.sources import collect_dataset

    if subprocess.run(["unshare", "-n", "true"], capture_output=True).returncode != 0:
        pytest.skip("needs `unshare -n` (root, or user namespaces) to keep the cluster on loopback")
    cluster_store, driver_store = tmp_path / "cluster-store", tmp_path / "driver-store"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(cluster_store))
    collect_dataset(make_spec(toy, sets=["options.copies=3"]), toy)  # 6 episodes, where the workers would look
    short = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # Ray's sockets live here: AF_UNIX paths are short
    token = Path(short) / "token"  # Ray's token authentication: the head and the driver share this file
    token.write_text(os.urandom(16).hex())
    env = dict(os.environ, OMP_NUM_THREADS="1", RAY_AUTH_TOKEN_PATH=str(token), SHORT=short, PYTHON=sys.executable,
               CLUSTER_STORE=str(cluster_store), MINARI_DATASETS_PATH=str(driver_store),
               PATH=f"{Path(sys.executable).parent}:{os.environ['PATH']}")
    tiny = [arg for k, v in TINY.items() for arg in ("--set", f"{k}={v}")]
    try:
        res = subprocess.run(["unshare", "-n", "bash", "-c", RAY_SCRIPT, "ray-test", "--suites", "toy", "--tasks",
                              "stitch", "--variants", "dt,qrc-mlp", "--preset", "smoke", "--seeds", "1", *tiny,
                              "--out", str(tmp_path / "runs"), "--backend", "ray", "--address", "127.0.0.1:6391"],
                             env=env, capture_output=True, text=True, timeout=600)
        start = (Path(short) / "start.txt").read_text() if (Path(short) / "start.txt").exists() else ""
        assert res.returncode == 0, res.stdout + res.stderr + start
        assert "sweep: 2 of 2 cells done, 0 failed" in res.stdout
        assert [line.split(":")[1].strip() for line in (Path(short) / "links.txt").read_text().splitlines()] == ["lo"]
        provs = [json.loads(p.read_text()) for p in (tmp_path / "runs").glob("toy/stitch/*/seed0/provenance.json")]
        assert len(provs) == 2
        assert all(p["dataset_episodes"] == 2 * toy.options(make_spec(toy)).copies for p in provs)  # the driver's
    finally:
        shutil.rmtree(short, ignore_errors=True)
