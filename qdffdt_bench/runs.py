"""Run directories, atomic writes, provenance and checkpoints.

    <out>/<suite>/<task>/<label>/seed<k>/
        spec.json          the resolved spec (every key)
        provenance.json    git commit, spec hash, seed, dataset id and whether it is a local stand-in
        metrics.jsonl      training metrics every train.log_every steps
        eval.jsonl         every evaluation: step, score, returns
        alpha_hist.json / alpha_hist.png   the distribution of α̂ over the dataset
        checkpoint.pt      the latest checkpoint (everything needed to resume bit-for-bit)
        summary.json       written last: final and best-during-training score

Every file is written to a temporary file in the same directory and renamed into place, so a
killed run never leaves a half-written file.
"""

from __future__ import annotations

import io
import json
import os
import subprocess
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any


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
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: Path, data: bytes) -> None:
    atomic_save(path, lambda tmp: tmp.write_bytes(data))


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def write_json(path: Path, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True) + "\n")


def read_jsonl(path: Path) -> list[dict]:
    if not Path(path).exists():
        return []
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


def write_jsonl(path: Path, rows: list[dict]) -> None:
    atomic_write_text(path, "".join(json.dumps(r, sort_keys=True) + "\n" for r in rows))


def save_checkpoint(path: Path, state: dict) -> None:
    import torch  # here, not at import: the CLI's --help and spec commands need no torch

    buf = io.BytesIO()
    torch.save(state, buf)
    atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path: Path) -> dict:
    import torch

    return torch.load(path, map_location="cpu", weights_only=False)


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


def run_label(variant: str, extra: dict[str, Any]) -> str:
    """Directory name of a variant with its options, e.g. ``qdffdt`` or ``qrc-transformer_lambda_bc=100``."""
    parts = [variant] + [f"{k}={v}" for k, v in sorted(extra.items())]
    return "_".join(str(p).replace("/", "-").replace(" ", "") for p in parts)


def run_dir(out: Path, suite: str, task: str, label: str, seed: int) -> Path:
    return Path(out) / suite / task / label / f"seed{seed}"
