"""Every path the harness writes stays inside its run directory, its --out or its store, whatever name it was
built from (issue 44, item 2): names read from files are one plain component each, and no link planted on the
way is written through (files.under). Each test plants a decoy outside and checks it is untouched."""

import json
import shutil

import numpy as np
import pytest
from test_reliability import finished_toy_run, one_error_line  # noqa: F401
from typer.testing import CliRunner

from conftest import make_spec
from qdffdt_bench.cli import app_with_plugins
from qdffdt_bench.data.chunks import collect_in_chunks, partial_dir
from qdffdt_bench.data.trajectories import Trajectory
from qdffdt_bench.run.api import train_one
from qdffdt_bench.util.errors import BenchError
from qdffdt_bench.util.files import check_name, under

app = app_with_plugins()


@pytest.mark.parametrize("name", ["", ".", "..", "a/b", "x/../../victim", "a\0b", "x" * 256])
def test_a_name_that_is_not_one_path_component_is_refused(name, tmp_path):
    with pytest.raises(BenchError, match="not a plain file name"):
        check_name(name)
    with pytest.raises(BenchError, match="not a plain file name"):
        under(tmp_path, "ok", name)
    assert under(tmp_path, "ok", "seed0") == tmp_path / "ok" / "seed0"


def test_report_never_writes_outside_its_out_dir_whatever_a_summary_names(finished_toy_run, tmp_path):  # noqa: F811
    """A summary.json whose task climbs out (``x/../../../victim``) is refused in one line naming the file and
    field; the PNG it aimed at, outside --out, is untouched (before: overwritten, exit 0)."""
    runs = tmp_path / "deep" / "runs"
    d = runs / "toy" / "stitch" / finished_toy_run.parent.name / "seed0"
    shutil.copytree(finished_toy_run, d)
    summary = json.loads((d / "summary.json").read_text())
    summary["task"] = "x/../../../victim"
    (d / "summary.json").write_text(json.dumps(summary))
    out = tmp_path / "deep" / "out"
    victim = tmp_path / "victim.png"  # where out / "curves_toy_x/../../../victim.png" lands
    victim.write_bytes(b"decoy")
    res = CliRunner().invoke(app, ["report", str(runs), "--out", str(out), "--no-stats"])
    one_error_line(res, "summary.json: field task", "not a plain file name")
    assert victim.read_bytes() == b"decoy"


def small_chunks(n, seed):
    g = np.random.default_rng(seed)
    return [Trajectory(g.normal(size=(n + 1, 3)).astype(np.float32), np.zeros((n, 1), np.float32),
                       np.ones(n, np.float32), True)], {"n": n}


def test_a_link_planted_in_a_collections_chunk_folder_is_never_written_through(fake, tmp_path):
    """The chunk folder ``.partial/<id>/<key>/`` has a predictable name: a link planted there, or as its
    key.json, is refused in one line, and the outside directory and file it points to stay as they were."""
    spec = make_spec(fake)
    first = tmp_path / "first"
    with partial_dir(first):
        collect_in_chunks(spec, 20, 0, 10, small_chunks)
    (key,) = [p.name for p in first.iterdir()]  # what the folder is called for this spec and seed
    outside = tmp_path / "outside"
    outside.mkdir()
    planted = tmp_path / "planted"
    planted.mkdir()
    (planted / key).symlink_to(outside, target_is_directory=True)
    with partial_dir(planted), pytest.raises(BenchError, match=f"{key}: is a symbolic link; refusing to write"):
        collect_in_chunks(spec, 20, 0, 10, small_chunks)
    assert list(outside.iterdir()) == []

    (planted / key).unlink()
    (planted / key).mkdir()
    decoy = outside / "file"
    decoy.write_text("decoy")
    (planted / key / "key.json").symlink_to(decoy)
    with partial_dir(planted), pytest.raises(BenchError, match="key.json: is a symbolic link; refusing to write"):
        collect_in_chunks(spec, 20, 0, 10, small_chunks)
    assert decoy.read_text() == "decoy" and list(outside.iterdir()) == [decoy]


def test_a_run_dirs_tb_that_is_a_link_gets_no_event_files(fake, fake_registry, tmp_path):
    """``--logger tensorboard`` into a run directory whose ``tb`` is a planted link: refused in one line, the
    directory it points to stays empty."""
    pytest.importorskip("tensorboard")
    spec = make_spec(fake, sets=["train.steps=20", "train.eval_every=20", "value.v_steps=5", "value.alpha_steps=5"])
    run = tmp_path / "run"
    run.mkdir()
    outside = tmp_path / "outside"
    outside.mkdir()
    (run / "tb").symlink_to(outside, target_is_directory=True)
    with pytest.raises(BenchError, match="tb: is a symbolic link; refusing to write through it"):
        train_one(spec, fake, fake_registry, run, seed=0, loggers=("csv", "tensorboard"))
    assert list(outside.iterdir()) == []


def test_private_stores_of_killed_collectors_are_removed_and_no_others(tmp_path, monkeypatch):
    """Issue 44, item 10: a collector killed with SIGKILL leaves its ``.collect-<host>-<pid>-*`` store behind; the
    next collection removes those of this host whose process is gone, and none of a live process or another host."""
    import os
    import subprocess
    import sys

    from qdffdt_bench.data import minari_io

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()  # a pid that no longer exists
    host = minari_io._host()
    dead = tmp_path / f".collect-{host}-{gone.pid}-abc"
    alive = tmp_path / f".collect-{host}-{os.getpid()}-def"
    other = tmp_path / f".collect-otherhost-{gone.pid}-ghi"
    for d in (dead, alive, other):
        (d / "qdffdt").mkdir(parents=True)
    with minari_io.private_store() as mine:
        assert mine.name.startswith(f".collect-{host}-{os.getpid()}-")
        assert not dead.exists() and alive.exists() and other.exists()
