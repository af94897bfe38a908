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
import hashlib
import io
import json
import re
import stat
import subprocess
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..util.errors import BenchError
from ..util.files import (
    atomic_write_bytes,
    make_dir,
    parse_json,
    pid_lock,
    read_json,
    read_regular,
    under,
    write_json,
    write_jsonl,
)
from . import summary as run_summary

if TYPE_CHECKING:
    from ..specs.schema import TaskSpec


def read_summary(path: Path) -> dict:
    """A run's summary.json, validated (:mod:`qdffdt_bench.store.summary`; an older version migrated)."""
    return run_summary.parse(read_json(path, dict), path)


JSONL_MAX_BYTES = 1 << 30  # a run's eval.jsonl at the paper's settings: a few MB


def read_jsonl(path: Path) -> list[dict]:
    """The rows of a JSONL file (none if it is absent), each a JSON object fitting its file's row model
    (:data:`qdffdt_bench.store.summary.ROWS`: eval, metrics and value rows), or one line naming file, line and field."""
    if not Path(path).exists() and not Path(path).is_symlink():
        return []
    rows = []
    text = read_regular(Path(path), JSONL_MAX_BYTES).decode(errors="replace")
    for n, line in enumerate(text.splitlines(), 1):
        if line.strip():
            try:
                row = parse_json(line.encode(), f"{path}: line {n}")
            except BenchError as exc:
                raise BenchError(f"{exc}; delete the file (or the run directory) to start over") from None
            rows.append(run_summary.check_row(row, Path(path).name, f"{path}: line {n}"))
    return rows


CHECKPOINT_FORMAT = 2  # 2: plain data only (tensors, numbers, strings, lists, dicts), loadable with weights_only
CHECKPOINT_KEYS = ("learner", "learner_init", "normalizer", "rng", "torch_rng", "state", "spec_hash")


def plain_data(obj: Any) -> Any:
    """``obj`` with every numpy array made a tensor and every numpy scalar a Python number, so that
    ``torch.load(weights_only=True)`` reads it back: a checkpoint then holds only data, never code."""
    import numpy as np
    import torch

    if isinstance(obj, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(obj))
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):
        return {k: plain_data(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(plain_data(v) for v in obj)
    return obj


def save_checkpoint(path: Path, state: dict) -> None:
    import torch  # here, not at import: the CLI's --help and spec commands need no torch

    buf = io.BytesIO()
    torch.save(plain_data({**state, "format": CHECKPOINT_FORMAT}), buf)
    atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path: Path) -> dict:
    """A checkpoint read with ``weights_only=True``: torch's restricted unpickler builds tensors and plain
    containers only, so a crafted file cannot run code. A file that needs more (one an older version wrote
    with numpy objects inside, or a crafted one) is refused in one line; ``qdffdt-bench trust-checkpoint``
    converts one whose origin the user trusts."""
    import pickle
    import zipfile

    import torch

    path = Path(path)
    st = path.lstat()
    if not stat.S_ISREG(st.st_mode):  # a FIFO would hang the zip check below; a link may point anywhere
        raise BenchError(f"{path}: not a regular file; delete it to restart the run from its beginning")
    # torch.load aborts the whole process on some truncated files: check the zip container first
    if not zipfile.is_zipfile(path):
        raise BenchError(f"{path}: not a readable checkpoint (empty or truncated, {st.st_size} bytes); "
                         "delete it to restart the run from its beginning")
    with zipfile.ZipFile(path) as z:  # torch.save stores its members uncompressed: a deflated one can be a bomb
        packed = [i.filename for i in z.infolist() if i.compress_type != zipfile.ZIP_STORED]
    if packed:
        raise BenchError(f"{path}: member {packed[0]} is compressed, which torch.save never writes (decompressing "
                         "it could take any amount of memory); refused")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        # torch names the first forbidden global ("Unsupported global: GLOBAL posix.system ..."): say which
        found = re.search(r"GLOBAL ([\w.]+)", str(exc))
        name = found.group(1) if found else ""
        if name.startswith("numpy"):  # what older qdffdt-bench checkpoints hold: converting is the way out
            raise BenchError(f"{path}: refused: it holds Python objects beyond tensors and plain data ({name}), and "
                             "loading those can run code (an older qdffdt-bench wrote it, or it was crafted); if you "
                             f"trust where it came from, convert it once: `qdffdt-bench trust-checkpoint {path} "
                             "--yes`") from None
        raise BenchError(f"{path}: refused: it names {name or 'a Python object'}, which no qdffdt-bench checkpoint "
                         "holds and whose loading can run code; do not load it, delete it") from None
    except Exception as exc:  # noqa: BLE001 - any other read failure is the same user-facing problem
        raise BenchError(f"{path}: not a readable checkpoint ({type(exc).__name__}: {exc}); delete it to restart "
                         "the run from its beginning") from None
    if not isinstance(ck, dict):
        raise BenchError(f"{path}: not a qdffdt-bench checkpoint (a {type(ck).__name__}, not a dict); delete it to "
                         "restart the run from its beginning")
    if "learner" in ck and "spec_hash" not in ck:
        raise BenchError(f"{path}: written by an older qdffdt-bench: it carries no spec hash, so nothing shows which "
                         "spec it belongs to; if it is this run's, adopt it: `qdffdt-bench trust-checkpoint "
                         f"{path} --yes`")
    missing = [k for k in CHECKPOINT_KEYS if k not in ck]
    if missing:
        raise BenchError(f"{path}: not a qdffdt-bench checkpoint (no '{missing[0]}' key); delete it to restart the "
                         "run from its beginning")
    return run_summary.check_checkpoint(ck, path)


@contextlib.contextmanager
def restoring(path: Path, part: str):
    """Around putting a checkpoint's ``part`` back into live objects (networks, optimisers, RNGs): a tensor of
    the wrong shape, a missing key or an RNG state of the wrong type is one line naming the file and the part,
    not a traceback from deep in torch or numpy."""
    try:
        yield
    except (TypeError, ValueError, KeyError, RuntimeError, AttributeError, IndexError) as exc:
        first = str(exc).strip().splitlines()[0][:160] if str(exc).strip() else ""
        raise BenchError(f"{path}: field {part}: cannot be restored ({type(exc).__name__}: {first}); delete it to "
                         "restart the run from its beginning") from None


def trust_checkpoint(path: Path, spec_hash: str | None) -> None:
    """Rewrite a checkpoint the user trusts in today's plain-data format (this *does* unpickle it fully: only
    for files whose origin is known). ``spec_hash``: the run's, for checkpoints written before they carried it."""
    import torch

    path = Path(path)
    try:
        ck = torch.load(path, map_location="cpu", weights_only=False)  # the user said --yes
    except Exception as exc:  # noqa: BLE001
        raise BenchError(f"{path}: not a readable checkpoint ({type(exc).__name__}: {exc})") from None
    if not isinstance(ck, dict) or "learner" not in ck:
        raise BenchError(f"{path}: not a qdffdt-bench checkpoint (no 'learner' key)")
    if "spec_hash" not in ck and spec_hash is not None:
        ck["spec_hash"] = spec_hash
    save_checkpoint(path, ck)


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


def _short(value: Any, width: int = 40) -> str:
    text = json.dumps(value) if not isinstance(value, str) else value
    return text if len(text) <= width else text[:width - 1] + "…"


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


def run_dir(out: str | Path, suite: str, task: str, label: str, seed: int) -> Path:
    return under(out, suite, task, label, f"seed{seed}", what="run directory name")


class RunDir:
    """Every file of one run (suite, task, variant, seed): resume, checkpoints, logs, summary, provenance.

    A run directory belongs to one spec: opening it with another spec's hash is an error. It is *done*
    once summary.json exists; otherwise a checkpoint, if any, is where a re-run resumes."""

    SPEC, PROVENANCE, METRICS, EVAL, VALUE = "spec.json", "provenance.json", "metrics.jsonl", "eval.jsonl", \
        "value.jsonl"
    CHECKPOINT, SUMMARY, ALPHA_HIST = "checkpoint.pt", "summary.json", "alpha_hist"

    def __init__(self, path: str | Path, spec_hash: str | None = None, spec: TaskSpec | None = None):
        """``spec`` (or its ``spec_hash``): the spec this directory must hold; a run of another is refused in one
        line that names the keys that differ (with ``spec``)."""
        if spec is not None:
            spec_hash = spec.hash()
        self.path, self.spec_hash = Path(path), spec_hash
        held = self.provenance().get("spec_hash") if spec_hash is not None else None
        if held is not None and held != spec_hash:
            differ = self._differences(spec) if spec is not None else ""
            raise BenchError(f"{self.path}: holds a run of a different spec (hash {held} vs {spec_hash}"
                             f"{differ}); use another --out or delete it")

    def _differences(self, spec: TaskSpec) -> str:
        """``; differs in a.b: old → new, …`` between this directory's spec.json and ``spec`` (the first few)."""
        from ..specs.overrides import flatten

        try:
            held = flatten(read_json(self.file(self.SPEC), dict))
        except BenchError:
            return ""
        mine = flatten(spec.model_dump(mode="json"))
        keys = sorted(k for k in set(held) | set(mine) if held.get(k, "(absent)") != mine.get(k, "(absent)"))
        if not keys:
            return ""
        shown = ", ".join(f"{k}: {_short(held.get(k, '(absent)'))} → {_short(mine.get(k, '(absent)'))}"
                          for k in keys[:5])
        return f"; differs in {shown}" + (f" and {len(keys) - 5} more" if len(keys) > 5 else "")

    def file(self, name: str) -> Path:
        return under(self.path, name, what="run file")

    # ---------------------------------------------------------------- state
    @property
    def done(self) -> bool:
        return self.file(self.SUMMARY).exists()

    def summary(self) -> dict:
        return read_summary(self.file(self.SUMMARY))

    def provenance(self) -> dict:
        p = self.file(self.PROVENANCE)
        return run_summary.check_provenance(read_json(p, dict), p) if p.exists() or p.is_symlink() else {}

    def read_spec(self):
        """The run's resolved spec (a TaskSpec; suite options are revalidated by the suite when used)."""
        from pydantic import ValidationError

        from ..specs import TaskSpec

        p = self.file(self.SPEC)
        if not p.exists():
            raise BenchError(f"{self.path}: not a run directory (no {self.SPEC})")
        try:
            return TaskSpec.model_validate(read_json(p, dict))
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
        created = not self.path.exists()
        make_dir(self.path)

        def busy(holder: str) -> None:
            raise BenchError(f"{self.path}: another process (pid {holder}) is writing this run; wait for it to "
                             "finish or stop it")

        # a .lock that is a symbolic link (a copied run dir) is refused by pid_lock, never truncated through
        with pid_lock(self.file(".lock"), busy):
            for tmp in self.path.glob(".*.tmp*"):
                tmp.unlink(missing_ok=True)
            try:
                yield self
            finally:
                if created and [q.name for q in self.path.iterdir()] == [".lock"]:
                    self.file(".lock").unlink()
                    self.path.rmdir()

    def begin(self, spec: TaskSpec, provenance: dict[str, Any], session: dict[str, Any]) -> None:
        """Record the spec and this session: the first session writes ``provenance``; every later one
        (a resume) appends its ``session`` record, so each commit that touched the run stays visible."""
        write_json(self.file(self.SPEC), spec.model_dump(mode="json"))
        prov = self.provenance() or dict(provenance, sessions=[])
        prov.setdefault("sessions", []).append(session)
        write_json(self.file(self.PROVENANCE), prov)

    def save_checkpoint(self, state: dict) -> None:
        save_checkpoint(self.file(self.CHECKPOINT), state)

    KEPT = "checkpoints"

    def save_kept(self, state: dict, step: int) -> None:
        """An evaluation's checkpoint, kept (``train.keep_checkpoints``): ``checkpoints/step_<N>.pt``."""
        save_checkpoint(under(self.path, self.KEPT, f"step_{step:08d}.pt", what="kept checkpoint"), state)

    def kept(self) -> list[Path]:
        """The kept checkpoints, by step."""
        d = under(self.path, self.KEPT)
        if not d.is_dir():
            return []
        found = [p for p in d.glob("step_*.pt") if not p.is_symlink() and p.stem[5:].isdigit()]
        return sorted(found, key=lambda p: int(p.stem[5:]))  # step_10000 after step_2000

    @staticmethod
    def kept_step(path: Path) -> int:
        """The policy step a kept checkpoint's name gives (``step_<N>.pt``)."""
        return int(Path(path).stem[5:])

    def load_checkpoint(self, path: Path | None = None) -> dict | None:
        """The checkpoint (``path``: a kept one instead), if any. It must belong to this run's spec: the hash it
        carries is compared with the spec this RunDir was opened for (a resume), else with spec.json's (a load),
        whatever else is missing or was rewritten in the directory."""
        p = self.file(self.CHECKPOINT) if path is None else path
        if not p.exists():
            return None
        ck = load_checkpoint(p)
        expected = self.spec_hash or self.read_spec().hash()
        if ck["spec_hash"] != expected:
            whose = "the spec it is resumed under" if self.spec_hash else f"{self.SPEC}'s"
            raise BenchError(f"{p}: trained under another spec (hash {ck['spec_hash']}) than {whose} ({expected}); "
                             "use another --out, or delete the run directory to start over")
        return ck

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

    def write_summary(self, summary: dict) -> dict:
        """Validated against :class:`qdffdt_bench.store.summary.RunSummary`; returns what was written."""
        path = self.file(self.SUMMARY)
        out = run_summary.check(summary, path)
        write_json(path, out)
        return out
