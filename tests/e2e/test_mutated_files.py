"""Every file of a real run tree, mutated, through every command that reads it (issue 44, item 7): a wrong type,
a missing key, nesting too deep to parse, an empty or binary file, a directory or a FIFO in its place. Each
command either works or ends in one `error:` line with exit code 2: no traceback, no hang, nothing written
outside the tree it was given. Hypothesis draws the mutations (derandomized: the same cases on every run)."""

import json
import os
import shutil
import signal

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_reliability import TOY, finished_toy_run  # noqa: F401
from typer.testing import CliRunner

from qdffdt_bench.cli import app_with_plugins

app = app_with_plugins()
FILES = ["spec.json", "provenance.json", "summary.json", "alpha_hist.json", "eval.jsonl", "metrics.jsonl",
         "value.jsonl", "checkpoint.pt"]
WHOLE = ["deep", "list", "empty", "binary", "fifo", "dir"]
VALUES = st.one_of(st.none(), st.booleans(), st.integers(-2**70, 2**70), st.floats(allow_nan=False, width=32),
                   st.text(max_size=4), st.lists(st.integers(), max_size=3),
                   st.dictionaries(st.text(max_size=3), st.integers(), max_size=2))
DELETE = object()
MUTATION = st.one_of(st.tuples(st.just("whole"), st.sampled_from(WHOLE)),
                     st.tuples(st.just("field"), st.integers(0, 10_000), st.one_of(VALUES, st.just(DELETE))))


def places(obj, at=()):
    """Every place in a JSON value (a path of keys and indices), the root included."""
    yield at
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from places(v, (*at, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj[:3]):
            yield from places(v, (*at, i))


def put(obj, at, value):
    if not at:
        return None if value is DELETE else value
    parent = obj
    for k in at[:-1]:
        parent = parent[k]
    if value is DELETE:
        del parent[at[-1]]
    else:
        parent[at[-1]] = value
    return obj


def mutate(path, mutation):
    if mutation[0] == "whole":
        path.unlink()
        kind = mutation[1]
        if kind == "deep":
            path.write_text("[" * 100_000 + "]" * 100_000)
        elif kind in ("list", "empty", "binary"):
            path.write_bytes({"list": b"[1, 2]", "empty": b"", "binary": bytes(range(256)) * 4}[kind])
        elif kind == "fifo":
            os.mkfifo(path)
        else:
            path.mkdir()
        return
    _, pick, value = mutation
    if path.suffix == ".pt":
        ck = torch.load(path, weights_only=True)
        at = list(places({k: v for k, v in ck.items() if not isinstance(v, torch.Tensor)}))
        put(ck, at[pick % len(at)] or ("state",), value)
        torch.save(ck, path)
        return
    lines = path.read_text().splitlines() if path.suffix == ".jsonl" else [path.read_text()]
    i = pick % len(lines)
    obj = json.loads(lines[i])
    at = list(places(obj))
    lines[i] = json.dumps(put(obj, at[(pick // len(lines)) % len(at)], value))
    path.write_text("\n".join(lines) + "\n")


def hung(signum, frame):
    raise TimeoutError("the command hung")


@pytest.mark.slow  # ~25 s a file: 6 mutations × 3 commands, each a real evaluation, report or resume
@pytest.mark.parametrize("name", FILES)
def test_a_mutated_run_file_is_one_line_or_nothing_through_every_reading_command(finished_toy_run, tmp_path_factory,  # noqa: F811
                                                                               name):
    @settings(max_examples=6, derandomize=True, deadline=None, database=None,
              suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
    @given(mutation=MUTATION)
    def check(mutation):
        tmp = tmp_path_factory.mktemp("mutated")
        root = tmp / "runs"
        d = root / "toy" / "stitch" / finished_toy_run.parent.name / "seed0"
        shutil.copytree(finished_toy_run, d)
        mutate(d / name, mutation)
        commands = {"evaluate": ["evaluate", str(d), "--episodes", "1"],
                    "report": ["report", str(root), "--out", str(tmp / "report"), "--no-stats"],
                    "resume": [*TOY, "--out", str(root)]}
        previous = signal.signal(signal.SIGALRM, hung)
        try:
            for what, args in commands.items():
                if what == "resume":  # an unfinished run: the same command resumes it from the checkpoint
                    s = d / "summary.json"
                    shutil.rmtree(s) if s.is_dir() else s.unlink(missing_ok=True)
                signal.alarm(120)
                res = CliRunner().invoke(app, args)
                signal.alarm(0)
                errors = [line for line in res.output.splitlines() if line.startswith("error:")]
                assert res.exit_code in (0, 2), (what, mutation, res.output[-2000:])
                assert res.exception is None or isinstance(res.exception, SystemExit), (what, mutation, res.exception)
                assert "Traceback" not in res.output and len(errors) <= 1, (what, mutation, res.output[-2000:])
                assert (res.exit_code == 2) == bool(errors), (what, mutation, res.output[-2000:])
        finally:
            signal.alarm(0)
            signal.signal(signal.SIGALRM, previous)
        assert sorted(p.name for p in tmp.iterdir()) in (["runs"], ["report", "runs"]), list(tmp.iterdir())

    check()
