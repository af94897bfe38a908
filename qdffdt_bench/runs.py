"""Run directories (:class:`RunDir`), atomic writes, provenance and checkpoints.

    <out>/<suite>/<task>/<label>/seed<k>/
        spec.json          the resolved spec (every key)
        provenance.json    git commit, spec hash, seed, dataset id and whether it is a local stand-in, and
                           one record per session (start and every resume: commit, time, stage and step)
        metrics.jsonl      training metrics every train.log_every steps (metrics.csv: the same, as CSV)
        value.jsonl        V and alpha losses of stages 1-2, every train.log_every updates (value.csv)
        eval.jsonl         every evaluation: step, score, returns
        tb/                TensorBoard event files (with --logger tensorboard)
        alpha_hist.json / alpha_hist.png   the distribution of α̂ over the dataset
        checkpoint.pt      the latest checkpoint (everything needed to resume bit-for-bit)
        summary.json       written last: final and best-during-training score

Every file is written to a temporary file in the same directory and renamed into place, so a
killed run never leaves a half-written file.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import io
import json
import os
import subprocess
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .errors import BenchError


def atomic_save(path: Path, save: Callable[[Path], None]) -> None:
    """Write ``path`` by ``save(tmp)`` on a temporary file beside it, then rename it over ``path``: a
    reader (or a resumed run) sees the old file or the new one, never a torn one. The temporary name
    ends in ``path``'s suffix, for writers that add or check one (numpy, stable-baselines3)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}")
    os.close(fd)
    try:
        save(Path(tmp))
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, OSError) and exc.errno == errno.ENOSPC:
            raise BenchError(f"{path}: disk full while writing it; the previous version of the file (if any) is "
                             "intact") from None
        raise


def atomic_write_bytes(path: Path, data: bytes) -> None:
    atomic_save(path, lambda tmp: tmp.write_bytes(data))


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def write_json(path: Path, obj: Any) -> None:
    """Strict JSON (a NaN or inf is an error here, never an invalid file)."""
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True, allow_nan=False) + "\n")


def read_json(path: Path) -> Any:
    """A JSON file, or a one-line error naming it."""
    try:
        return json.loads(Path(path).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise BenchError(f"{path}: not valid JSON ({exc}); delete it (or the run directory) to start over") from None


def read_jsonl(path: Path) -> list[dict]:
    if not Path(path).exists():
        return []
    rows = []
    for n, line in enumerate(Path(path).read_text(errors="replace").splitlines(), 1):
        if line.strip():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError as exc:
                raise BenchError(f"{path}: line {n} is not valid JSON ({exc}); delete the file (or the run "
                                 "directory) to start over") from None
    return rows


def write_jsonl(path: Path, rows: list[dict]) -> None:
    atomic_write_text(path, "".join(json.dumps(r, sort_keys=True, allow_nan=False) + "\n" for r in rows))


def save_checkpoint(path: Path, state: dict) -> None:
    import torch  # here, not at import: the CLI's --help and spec commands need no torch

    buf = io.BytesIO()
    torch.save(state, buf)
    atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path: Path) -> dict:
    import zipfile

    import torch

    # torch.load aborts the whole process on some truncated files: check the zip container first
    if not zipfile.is_zipfile(path):
        raise BenchError(f"{path}: not a readable checkpoint (empty or truncated, {Path(path).stat().st_size} bytes); "
                         "delete it to restart the run from its beginning")
    try:
        return torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # noqa: BLE001 - any unpickling failure is the same user-facing problem
        raise BenchError(f"{path}: not a readable checkpoint ({type(exc).__name__}: {exc}); delete it to restart "
                         "the run from its beginning") from None


def git_commit() -> str:
    """The commit of the source tree (with ``-dirty`` when it has local changes)."""
    root = Path(__file__).resolve().parent.parent
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                             timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=10).stdout.strip()
        return sha + ("-dirty" if dirty else "")
    except Exception:  # noqa: BLE001 - not a git checkout (an installed wheel)
        return "unknown"


MAX_LABEL = 200


def run_label(variant: str, extra: dict[str, Any]) -> str:
    """Directory name of a variant with its options, e.g. ``qdffdt`` or ``qrc-transformer_train.lambda_bc=100``.

    Spec overrides keep their whole dotted key, so two keys with the same last segment never collide;
    a label that still maps two different specs to one directory is caught by :class:`RunDir`'s spec
    hash check."""
    parts = [variant] + [f"{k}={v}" for k, v in sorted(extra.items())]
    label = "_".join(str(p).replace("/", "-").replace(" ", "") for p in parts)
    if len(label.encode()) > MAX_LABEL:  # a file name is at most 255 bytes: keep a prefix and a hash of the whole
        digest = hashlib.sha256(label.encode()).hexdigest()[:12]
        label = label.encode()[:MAX_LABEL - 13].decode(errors="ignore") + "~" + digest
    return label


def run_dir(out: Path, suite: str, task: str, label: str, seed: int) -> Path:
    return Path(out) / suite / task / label / f"seed{seed}"


class RunDir:
    """Every file of one run (suite, task, variant, seed): resume, checkpoints, logs, summary, provenance.

    A run directory belongs to one spec: opening it with another spec's hash is an error. It is *done*
    once summary.json exists; otherwise a checkpoint, if any, is where a re-run resumes."""

    SPEC, PROVENANCE, METRICS, EVAL, VALUE = "spec.json", "provenance.json", "metrics.jsonl", "eval.jsonl", \
        "value.jsonl"
    CHECKPOINT, SUMMARY, ALPHA_HIST = "checkpoint.pt", "summary.json", "alpha_hist"

    def __init__(self, path: Path, spec_hash: str | None = None):
        self.path = Path(path)
        held = self.provenance().get("spec_hash") if spec_hash is not None else None
        if held is not None and held != spec_hash:
            raise BenchError(f"{self.path}: holds a run of a different spec (hash {held} vs {spec_hash}); "
                             "use another --out or delete it")

    def file(self, name: str) -> Path:
        return self.path / name

    # ---------------------------------------------------------------- state
    @property
    def done(self) -> bool:
        return self.file(self.SUMMARY).exists()

    def summary(self) -> dict:
        return read_json(self.file(self.SUMMARY))

    def provenance(self) -> dict:
        p = self.file(self.PROVENANCE)
        return read_json(p) if p.exists() else {}

    def read_spec(self):
        """The run's resolved spec (a TaskSpec; suite options are revalidated by the suite when used)."""
        from pydantic import ValidationError

        from .specs import TaskSpec

        p = self.file(self.SPEC)
        if not p.exists():
            raise BenchError(f"{self.path}: not a run directory (no {self.SPEC})")
        try:
            return TaskSpec.model_validate(read_json(p))
        except ValidationError as exc:
            first = exc.errors(include_url=False)[0]
            raise BenchError(f"{p}: not a spec this version can read ({'.'.join(map(str, first['loc']))}: "
                             f"{first['msg']})") from None

    # ---------------------------------------------------------------- writing
    @contextlib.contextmanager
    def writer(self):
        """Hold the run directory's lock (``.lock``, an flock: released when this process exits, however it
        exits, so it is never stale) while writing it; a second writer fails in one line naming the
        holder. Temporary files a killed writer left behind are removed. A directory this call created
        and nothing else wrote into (e.g. the dataset failed to load) is removed again."""
        import fcntl

        created = not self.path.exists()
        self.path.mkdir(parents=True, exist_ok=True)
        f = open(self.file(".lock"), "a+")
        try:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                f.seek(0)
                holder = f.read().strip() or "unknown"
                raise BenchError(f"{self.path}: another process (pid {holder}) is writing this run; wait for it to "
                                 "finish or stop it") from None
            f.seek(0)
            f.truncate()
            f.write(f"{os.getpid()}\n")
            f.flush()
            for tmp in self.path.glob(".*.tmp*"):
                tmp.unlink(missing_ok=True)
            try:
                yield self
            finally:
                if created and [q.name for q in self.path.iterdir()] == [".lock"]:
                    self.file(".lock").unlink()
                    self.path.rmdir()
        finally:
            f.close()

    def begin(self, spec, provenance: dict[str, Any], session: dict[str, Any]) -> None:
        """Record the spec and this session: the first session writes ``provenance``; every later one
        (a resume) appends its ``session`` record, so each commit that touched the run stays visible."""
        write_json(self.file(self.SPEC), spec.model_dump(mode="json"))
        prov = self.provenance() or dict(provenance, sessions=[])
        prov.setdefault("sessions", []).append(session)
        write_json(self.file(self.PROVENANCE), prov)

    def save_checkpoint(self, state: dict) -> None:
        save_checkpoint(self.file(self.CHECKPOINT), state)

    def load_checkpoint(self) -> dict | None:
        p = self.file(self.CHECKPOINT)
        return load_checkpoint(p) if p.exists() else None

    def append(self, name: str, rows: list[dict]) -> None:
        """Append rows to a JSONL file atomically (rewritten whole: these files are small)."""
        if rows:
            write_jsonl(self.file(name), read_jsonl(self.file(name)) + rows)

    def read(self, name: str) -> list[dict]:
        return read_jsonl(self.file(name))

    def write_stage_rows(self, stage: str, rows: list[dict]) -> None:
        """value.jsonl: replace the rows of ``stage`` (a stage re-run after a kill writes them anew)."""
        write_jsonl(self.file(self.VALUE), [r for r in self.read(self.VALUE) if r["stage"] != stage] + rows)

    def truncate_logs(self, step: int) -> None:
        """Drop log rows past ``step`` (the resumed checkpoint's): they will be produced again."""
        for name in (self.METRICS, self.EVAL):
            write_jsonl(self.file(name), [r for r in self.read(name) if r["step"] <= step])

    def write_alpha_hist(self, stats: dict, png: bytes) -> None:
        write_json(self.file(self.ALPHA_HIST + ".json"), stats)
        atomic_write_bytes(self.file(self.ALPHA_HIST + ".png"), png)

    def write_summary(self, summary: dict) -> None:
        write_json(self.file(self.SUMMARY), summary)
