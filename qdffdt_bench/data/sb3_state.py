"""Resumable stable-baselines3 training without unpickling anything, for plugins that train their behaviour
policies with SB3 (the ``behavior`` extra; imported only by those commands).

SB3's own ``load``, ``load_replay_buffer`` and ``VecNormalize.load`` unpickle their files, so a crafted
checkpoint directory would run code when a training run resumes from it. Here a resume builds a fresh model
with the run's own settings and takes from the checkpoint only data:

- ``last.zip`` (``model.save``): its tensors through SB3's ``load_from_zip_file(load_data=False)``, which reads
  them with torch's weights-only loader, and its counters from the archive's ``data`` entry parsed as plain
  JSON (its serialised objects are never decoded);
- ``replay.npz`` (:func:`save_buffer`): an off-policy algorithm's replay buffer as arrays;
- ``vecnormalize.npz`` (:func:`save_vecnormalize`): the observation and return normaliser's running
  statistics.

Not restored (a resumed run is a continuation, not a bit-identical replay): the RNG states (the run re-seeds),
episodes in progress (cut at the checkpoint) and the logger's episode buffer. Needs stable-baselines3 ≥ 2.4,
whose ``load_from_zip_file`` reads tensors with ``weights_only=True`` (:func:`resume` checks its source).

:func:`quiet_logger` gives a model a logger that writes nothing: SB3's default logger makes a
``SB3-<date>`` directory in the system's temporary directory on every ``learn``.
"""

from __future__ import annotations

import re
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

BUFFER_ARRAYS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")
RMS = ("obs_rms", "ret_rms")  # VecNormalize's RunningMeanStd statistics


def quiet_logger(model: Any) -> None:
    """A logger without outputs (no directory made), set before ``learn`` so SB3 keeps it."""
    from stable_baselines3.common.logger import Logger

    model.set_logger(Logger(folder=None, output_formats=[]))


def save_buffer(buf: Any, path: Any) -> None:
    """SB3's replay buffer as plain arrays (what it holds so far, and its position)."""
    held = buf.buffer_size if buf.full else buf.pos
    np.savez(path, pos=buf.pos, full=buf.full, **{k: getattr(buf, k)[:held] for k in BUFFER_ARRAYS})


def read_buffer(path: Path) -> dict[str, np.ndarray]:
    """A saved replay buffer's arrays (:func:`~qdffdt_bench.data.npy_io.read_npz`: headers checked, no pickles)."""
    from .npy_io import read_npz

    return read_npz(path)


# what SB3's save_to_zip_file writes: the JSON "data", "<name>.pth" tensors (read weights-only), its version and
# system info; nothing else is read from a zip, and a member of another name refuses the file
ZIP_MEMBER = re.compile(r"^(data|_stable_baselines3_version|system_info\.txt|[A-Za-z0-9_.]+\.pth)$")
ZIP_DATA_MAX = 16 << 20  # the JSON "data" entry: ~10 kB for our models


def check_zip(zip_path: Path) -> None:
    """Refuse an SB3 zip before any of it is read: a member SB3 does not write (a planted pickle, a path), or
    members whose declared sizes exceed the memory free (their decompression is bounded by what they declare,
    so the declaration is what is checked). One line naming the file and member."""
    from ..util.errors import BenchError
    from ..util.memory import refuse_beyond_free

    try:
        with zipfile.ZipFile(zip_path) as z:
            infos = z.infolist()
    except (zipfile.BadZipFile, OSError) as exc:
        raise BenchError(f"{zip_path}: not a readable zip ({str(exc)[:120]})") from None
    for info in infos:
        if not ZIP_MEMBER.match(info.filename):
            raise BenchError(f"{zip_path}: member {info.filename!r}: not one that stable-baselines3 writes; the file "
                             "is not read")
        if info.filename == "data" and info.file_size > ZIP_DATA_MAX:
            raise BenchError(f"{zip_path}: member 'data': {info.file_size:,} bytes, more than {ZIP_DATA_MAX:,}")
    refuse_beyond_free(sum(i.file_size for i in infos), f"{zip_path}: its members declare")


def checkpoint_counters(zip_path: Path) -> dict[str, Any]:
    """``last.zip``'s ``data`` entry as plain JSON (never decoded: its serialised objects stay strings)."""
    from ..util.errors import BenchError
    from ..util.files import parse_json

    check_zip(zip_path)
    with zipfile.ZipFile(zip_path) as z:
        data = parse_json(z.read("data"), f"{zip_path}: member 'data'")
    if not isinstance(data, dict):
        raise BenchError(f"{zip_path}: member 'data': a JSON {type(data).__name__}, not an object")
    return data


def resume(model: Any, out: Path) -> None:
    """Restore a freshly built model from ``out``'s checkpoint: parameters and optimiser states from
    ``last.zip`` (weights-only), ``num_timesteps`` and ``_n_updates`` from its JSON, and, for an off-policy
    model, its replay buffer from ``replay.npz``. A checkpoint of a version that saved pickles (``last.zip``
    without its ``.npz`` beside it) is refused in one line, never read."""
    import inspect

    import stable_baselines3
    from stable_baselines3.common.save_util import load_from_zip_file

    from ..util.errors import BenchError

    # what safety rests on, checked in the code itself: older releases torch.load these tensors without
    # weights_only (a full unpickle where torch's default is not weights-only, before torch 2.6)
    if "weights_only=True" not in inspect.getsource(load_from_zip_file):
        raise BenchError(f"stable-baselines3 {stable_baselines3.__version__}: its load_from_zip_file does not read "
                         "tensors weights-only, so a resume would unpickle them; pip install 'stable-baselines3>=2.4'")
    if getattr(model, "replay_buffer", None) is not None and not (out / "replay.npz").exists():
        raise BenchError(f"{out}: last.zip has no replay.npz beside it (a checkpoint that saved pickles is not "
                         "resumed: they are never unpickled); start again in a new --out")

    check_zip(out / "last.zip")
    _, params, variables = load_from_zip_file(out / "last.zip", load_data=False, device=model.device)
    model.set_parameters(params, exact_match=True, device=model.device)
    for name, value in (variables or {}).items():  # SAC's log_ent_coef (a leaf the entropy optimiser holds)
        getattr(model, name).data.copy_(value)
    data = checkpoint_counters(out / "last.zip")
    model.num_timesteps, model._n_updates = int(data["num_timesteps"]), int(data["_n_updates"])
    if getattr(model, "replay_buffer", None) is not None:
        buf, held = model.replay_buffer, read_buffer(out / "replay.npz")
        n = len(held["observations"])
        for k in BUFFER_ARRAYS:
            getattr(buf, k)[:n] = held[k]
        buf.pos, buf.full = int(held["pos"]), bool(held["full"])


def save_vecnormalize(vecnorm: Any, path: Any) -> None:
    """VecNormalize's running statistics (mean, var, count of observations and returns) and each env's
    running return, as arrays; its settings are the run's own and are not saved."""
    arrays: dict[str, Any] = {f"{r}_{k}": np.asarray(getattr(getattr(vecnorm, r), k)) for r in RMS
                              for k in ("mean", "var", "count")}
    arrays["returns"] = np.asarray(vecnorm.returns)
    np.savez(path, **arrays)


def restore_vecnormalize(vecnorm: Any, path: Path) -> None:
    """Put :func:`save_vecnormalize`'s statistics back into a VecNormalize built with the run's settings."""
    held = read_buffer(path)
    for r in RMS:
        rms = getattr(vecnorm, r)
        rms.mean, rms.var, rms.count = held[f"{r}_mean"], held[f"{r}_var"], float(held[f"{r}_count"])
    vecnorm.returns = held["returns"]
