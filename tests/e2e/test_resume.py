"""Kill a run with SIGKILL after a checkpoint; the same command resumes and ends with the same numbers."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from qdffdt_bench.store.runs import read_jsonl

CLI = [sys.executable, "-m", "qdffdt_bench.cli", "run", "--suite", "toy", "--task", "stitch", "--variant", "qdffdt",
       "--preset", "smoke", "--set", "train.steps=500", "--set", "train.checkpoint_every=100",
       "--set", "train.eval_every=100", "--set", "value.v_steps=100", "--set", "value.alpha_steps=100"]


def run_dir(out: Path) -> Path:
    return next(out.glob("toy/stitch/*/seed0"))


@pytest.mark.slow  # ~75 s on an AVX2 CPU: a long end-to-end test (`nox -s slow`, which CI runs)
@pytest.mark.kernels
def test_kill_and_resume_matches_uninterrupted(tmp_path):
    env = dict(os.environ, OMP_NUM_THREADS="1")
    subprocess.run(CLI + ["--out", str(tmp_path / "a")], check=True, env=env, capture_output=True)

    proc = subprocess.Popen(CLI + ["--out", str(tmp_path / "b")], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    while time.time() < deadline:  # wait until a policy-stage checkpoint exists, then kill -9
        rows = list((tmp_path / "b").glob("toy/stitch/*/seed0/eval.jsonl"))
        if rows and read_jsonl(rows[0]) and read_jsonl(rows[0])[-1]["step"] >= 200:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    b = run_dir(tmp_path / "b")
    assert not (b / "summary.json").exists(), "the run finished before it was killed"
    res = subprocess.run(CLI + ["--out", str(tmp_path / "b")], env=env, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert "resuming" in res.stdout

    a = run_dir(tmp_path / "a")
    sa, sb = (json.loads((d / "summary.json").read_text()) for d in (a, b))
    for key in ("final_score", "final_return", "best_score_during_training", "alpha_hat"):
        assert sa[key] == sb[key], key
    assert read_jsonl(a / "eval.jsonl") == read_jsonl(b / "eval.jsonl")
    assert read_jsonl(a / "metrics.jsonl") == read_jsonl(b / "metrics.jsonl")
    pa, pb = (torch.load(d / "checkpoint.pt", weights_only=True)["learner"]["policy"] for d in (a, b))
    assert all(torch.equal(pa[k], pb[k]) for k in pa)


def test_atomic_save_keeps_the_old_file_when_the_writer_fails(tmp_path):
    from qdffdt_bench.util.files import atomic_save

    path = tmp_path / "replay.npz"
    path.write_bytes(b"old")
    seen = []

    def failing(tmp):
        seen.append(tmp)
        tmp.write_bytes(b"half")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        atomic_save(path, failing)
    assert path.read_bytes() == b"old" and list(tmp_path.iterdir()) == [path]  # no torn file, no temp left
    assert seen[0].parent == tmp_path and seen[0].suffix == ".npz"  # beside the target, with its suffix
    atomic_save(path, lambda tmp: tmp.write_bytes(b"new"))
    assert path.read_bytes() == b"new" and list(tmp_path.iterdir()) == [path]
