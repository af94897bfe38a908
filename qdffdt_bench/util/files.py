"""The ground floor of file handling, which any layer may use (it imports nothing of the package but its
errors): the one bounded read of a regular file (no link, FIFO, device or directory; a size limit) that every
reader of a file the harness is handed goes through; the one way a path is built from names (:func:`under`:
plain names, no symbolic link on the way); atomic writes (a temporary file renamed into place, so a killed
process never leaves a half-written file); strict JSON; and the locks of run directories and dataset stores.
Run directories themselves are :mod:`qdffdt_bench.store.runs`."""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import stat
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .errors import BenchError


def read_regular(path: Path, max_bytes: int, error: type[BenchError] = BenchError, follow_links: bool = False) -> bytes:
    """The bytes of ``path`` if it is a regular file (not a link, FIFO, device or directory: a FIFO would hang
    the reader) of at most ``max_bytes``; else a one-line ``error`` naming it. Opened without following a link
    (unless ``follow_links``: a file the user names, such as a sweep file, may be a link to one) and without
    blocking, then checked on the open descriptor (no swap between the check and the read)."""
    try:
        fd = os.open(path, os.O_RDONLY | (0 if follow_links else os.O_NOFOLLOW) | os.O_NONBLOCK)
    except OSError as exc:
        why = "a symbolic link" if exc.errno == errno.ELOOP else (exc.strerror or type(exc).__name__).lower()
        raise error(f"{path}: cannot be read ({why})") from None
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):
        os.close(fd)
        raise error(f"{path}: not a regular file")
    with os.fdopen(fd, "rb") as f:
        if st.st_size > max_bytes:
            raise error(f"{path}: {st.st_size} bytes, more than the {max_bytes} a file of its kind may hold")
        data = f.read(max_bytes + 1)
    if len(data) > max_bytes:  # grew while read
        raise error(f"{path}: more than the {max_bytes} bytes a file of its kind may hold")
    return data


NAME_MAX_BYTES = 255  # a file name's limit on Linux filesystems


def plain_name(v: str) -> str:
    """``v`` if it is one plain path component (not empty, not ``.`` or ``..``, no ``/`` or NUL, at most 255
    bytes), else ValueError: the one rule for every name a path is built from (:func:`check_name`) and for the
    names report joins into file names (``curves_<suite>_<task>.png``), read from a summary."""
    if (not isinstance(v, str) or v in ("", ".", "..") or "/" in v or "\0" in v
            or len(v.encode(errors="replace")) > NAME_MAX_BYTES):
        raise ValueError("not a plain file name (one path component of at most 255 bytes, no '/', not '.' or '..')")
    return v


def atomic_save(path: Path, save: Callable[[Path], object]) -> None:
    """Write ``path`` by ``save(tmp)`` on a temporary file beside it, then rename it over ``path``: a
    reader (or a resumed run) sees the old file or the new one, never a torn one. The temporary name
    ends in ``path``'s suffix, for writers that add or check one (numpy, stable-baselines3)."""
    path = Path(path)
    tmp = None
    make_dir(path.parent)
    try:
        # mkstemp creates the file exclusively (never through a symbolic link), mode 0600: give it the mode any
        # other file gets (0666 less the umask), so results stay readable by the people they are shared with
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}")
        os.fchmod(fd, 0o666 & ~_umask())
        os.close(fd)
        save(Path(tmp))
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, OSError) and exc.errno == errno.ENOSPC:
            raise BenchError(f"{path}: disk full while writing it; the previous version of the file (if any) is "
                             "intact") from None
        if isinstance(exc, OSError) and exc.errno == errno.EISDIR:
            raise BenchError(f"{path}: is a directory, not a file; delete it (or the run directory) to start "
                             "over") from None
        if isinstance(exc, OSError) and exc.errno in UNWRITABLE:
            raise unwritable(path, exc) from None
        raise


UNWRITABLE = (errno.EACCES, errno.EPERM, errno.EROFS, errno.ENOTDIR, errno.EEXIST)


def unwritable(path: Path, exc: OSError) -> BenchError:
    return BenchError(f"{path}: cannot write it ({exc.strerror}); choose another --out or fix the directory's "
                      "permissions")


def check_name(part: str, what: str = "name") -> str:
    """``part`` if it is one plain path component (:func:`plain_name`), else a one-line
    refusal: a name read from a file (a summary's task, a dataset id, a label) never becomes a path outside
    the directory it is joined under."""
    try:
        return plain_name(part)
    except ValueError:
        raise BenchError(f"{what} {str(part)[:80]!r}: not a plain file name (one path component of at most "
                         f"{NAME_MAX_BYTES} bytes, no '/', not '.' or '..'); refusing to build a path "
                         "from it") from None


def under(root: str | Path, *parts: str, what: str = "name") -> Path:
    """``root / part / …``: the one way the harness builds a path it writes from names. Each part is checked
    (:func:`check_name`) and no component below ``root`` may be a symbolic link (checked on each that exists;
    ``root`` itself is the user's choice and may be one). A planted link anywhere on the way — a run's ``tb/``,
    a collector's chunk folder — is refused in one line instead of written through."""
    path = Path(root)
    for part in parts:
        path = path / check_name(part, what)
        if path.is_symlink():
            raise BenchError(f"{path}: is a symbolic link; refusing to write through it (delete it)")
    return path


def make_dir(path: Path) -> Path:
    """``path`` as a directory (made with its parents), or a one-line error saying it cannot be written."""
    try:
        Path(path).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise unwritable(path, exc) from None
    return Path(path)


_TEMPDIR_LOCK = threading.RLock()  # re-entrant: a block inside a block (each restores the one outside)


@contextlib.contextmanager
def contained_tempdir():
    """Within the block, the temp dir (``tempfile.gettempdir()``) is a private one, removed with all it holds on
    exit: for library code that leaves files there. gymnasium-robotics 1.4's ``Maze.make_maze`` writes every maze
    env's MJCF to ``dirname(TemporaryDirectory())``, the system temp dir itself (``ant_maze<time>.xml``, PointMaze's
    too), and never deletes it: one file per env made, by us or by Minari writing a dataset. The model is read
    from the file in the env's constructor and never again. ``tempfile.tempdir`` is process-wide: one block at a
    time (a lock; one may nest in another), and other threads' temp files made meanwhile land in it too, so keep
    the block to the call."""
    with _TEMPDIR_LOCK:
        private, before = tempfile.mkdtemp(prefix="qdffdt-tmp-"), tempfile.tempdir
        tempfile.tempdir = private
        try:
            yield Path(private)
        finally:
            tempfile.tempdir = before
            shutil.rmtree(private, ignore_errors=True)


@contextlib.contextmanager
def pid_lock(path: Path, busy: Callable[[str], object]):
    """Hold an exclusive flock on ``path`` (released when the process exits, however it exits, so never stale),
    with this process's pid written in it. The file is opened without following a symbolic link (one is refused
    in one line). If another process holds the lock, ``busy(its pid)`` is called first: raise to give up, return
    to wait for it. The run directory's lock and the dataset store's locks."""
    import fcntl

    with os.fdopen(_lock_file(path), "r+") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            busy(f.read().strip() or "unknown")
            fcntl.flock(f, fcntl.LOCK_EX)
        f.seek(0)
        f.truncate()
        f.write(f"{os.getpid()}\n")
        f.flush()
        yield


@contextlib.contextmanager
def shared_lock(path: Path, exclusive: bool = False):
    """Hold an flock on ``path``, shared (readers: many at once) or ``exclusive`` (a writer: alone, after every
    reader is done), released with the process however it ends. Opened without following a symbolic link."""
    import fcntl

    with os.fdopen(_lock_file(path), "r+") as f:
        fcntl.flock(f, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
        yield


def _lock_file(path: Path) -> int:
    """A lock file's descriptor, opened (made if absent) without following a symbolic link: one is refused."""
    try:
        return os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o666)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise BenchError(f"{path}: is a symbolic link; refusing to follow it (delete it)") from None
        raise unwritable(path, exc) from None


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: Path, data: bytes) -> None:
    atomic_save(path, lambda tmp: tmp.write_bytes(data))


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def write_json(path: Path, obj: Any) -> None:
    """Strict JSON (a NaN or inf is an error here, never an invalid file)."""
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True, allow_nan=False) + "\n")


JSON_NAMES = {dict: "an object", list: "an array"}


JSON_MAX_BYTES = 64 << 20  # no JSON file the harness reads is near this (a maze2d-large metadata.json: ~10 kB)


def parse_json(data: bytes, where: str, error: type[BenchError] = BenchError) -> Any:
    """JSON from bytes, or a one-line ``error`` naming ``where`` (also for nesting too deep to parse)."""
    try:
        return json.loads(data)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise error(f"{where}: not valid JSON ({exc})") from None
    except RecursionError:
        raise error(f"{where}: not valid JSON (nested too deep)") from None


def read_json(path: Path, expect: type | None = None) -> Any:
    """A JSON file (of type ``expect``, when given), or a one-line error naming it."""
    try:
        obj = parse_json(read_regular(Path(path), JSON_MAX_BYTES), str(path))
    except BenchError as exc:
        raise BenchError(f"{exc}; delete it (or the run directory) to start over") from None
    if expect is not None and not isinstance(obj, expect):
        want = JSON_NAMES.get(expect, expect.__name__)
        raise BenchError(f"{path}: holds a JSON {type(obj).__name__}, not {want}; delete it (or the run directory) "
                         "to start over")
    return obj


def write_jsonl(path: Path, rows: list[dict]) -> None:
    atomic_write_text(path, "".join(json.dumps(r, sort_keys=True, allow_nan=False) + "\n" for r in rows))
