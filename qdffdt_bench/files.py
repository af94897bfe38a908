"""The ground floor of file handling: the one bounded read of a regular file (no link, FIFO, device or
directory; a size limit), which every reader of a file the harness is handed goes through. Imports nothing of
the package but its errors, so any layer may use it."""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path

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
