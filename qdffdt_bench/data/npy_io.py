"""The one reader of NumPy files (.npy, .npz, gzip'ed .npy): every array's header read and checked before its data.

A header is a few bytes that can declare 10¹² elements or an object dtype (whose data would be pickles). So each
array's declared shape and dtype are read first (numpy's own header parser, a literal reader), object dtypes are
refused, an .npz member must hold what its header declares (its zip entry's size: decompression is bounded by it),
and the declared bytes of the whole file are set against the memory free now — all before anything is allocated.
Pickles are never loaded (``allow_pickle=False``). Errors are one line naming the file, the array and the value.
"""

from __future__ import annotations

import zipfile
from pathlib import Path
from typing import IO

import numpy as np

from ..util.errors import DatasetError

MAX_MEMBERS = 100_000  # arrays an .npz may hold (a collector's chunk: 4 per episode, ≤ ~25k episodes)
HEADER_MAX = 1 << 16  # numpy writes headers of a few hundred bytes; version 2's length field allows 4 GiB


def _header(f: IO[bytes], where: str) -> tuple[tuple[int, ...], bool, np.dtype]:
    """(shape, Fortran order, dtype) from an .npy stream's header, refusing what cannot be data (pickled objects)."""
    fmt = np.lib.format
    try:
        version = fmt.read_magic(f)
        read = {(1, 0): fmt.read_array_header_1_0, (2, 0): fmt.read_array_header_2_0}.get(version)
        if read is None:
            raise ValueError(f"format version {version} is not one this reader knows")
        shape, fortran, dtype = read(f, max_header_size=HEADER_MAX)
    except (ValueError, OSError, EOFError, SyntaxError) as exc:
        raise DatasetError(f"{where}: not a readable .npy header ({str(exc).splitlines()[0][:120]})") from None
    if dtype.hasobject:
        raise DatasetError(f"{where}: dtype {dtype}: holds Python objects (pickles), which are never loaded")
    return tuple(int(n) for n in shape), bool(fortran), dtype


def _nbytes(shape: tuple[int, ...], dtype: np.dtype) -> int:
    return int(np.prod(shape, dtype=np.float64)) * dtype.itemsize


def _check_memory(need: float, where: str) -> None:
    from ..util.memory import refuse_beyond_free

    refuse_beyond_free(need, f"{where}: its arrays declare")


def _regular(path: Path) -> None:
    import stat

    try:
        st = path.lstat()
    except OSError as exc:
        raise DatasetError(f"{path}: cannot be read ({exc.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        raise DatasetError(f"{path}: not a regular file (a link, a directory or a FIFO is never read)")


def read_npz(path: str | Path) -> dict[str, np.ndarray]:
    """Every array of the .npz at ``path``, by name, each checked as the module says first."""
    path = Path(path)
    _regular(path)
    try:
        z = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as exc:
        raise DatasetError(f"{path}: not a readable .npz ({str(exc)[:120]})") from None
    with z:
        infos = z.infolist()
        if len(infos) > MAX_MEMBERS:
            raise DatasetError(f"{path}: {len(infos):,} members, more than the {MAX_MEMBERS:,} an .npz here may hold")
        need = 0
        for info in infos:
            where = f"{path}: array {info.filename!r}"
            if not info.filename.endswith(".npy") or info.is_dir():
                raise DatasetError(f"{where}: not an .npy member")
            with z.open(info) as f:
                shape, _, dtype = _header(f, where)
                header = f.tell()
            nbytes = _nbytes(shape, dtype)
            if info.file_size != header + nbytes:  # what decompression yields is bounded by file_size
                raise DatasetError(f"{where}: its header declares shape {shape} of {dtype} ({nbytes:,} bytes) but "
                                   f"the member holds {max(info.file_size - header, 0):,}")
            need += nbytes
        _check_memory(need, str(path))
        try:
            with np.load(path, allow_pickle=False) as f:
                return {k: f[k] for k in f.files}
        except (ValueError, OSError, zipfile.BadZipFile, EOFError) as exc:
            raise DatasetError(f"{path}: unreadable ({type(exc).__name__}: {str(exc)[:120]})") from None


def read_npy_stream(f: IO[bytes], where: str) -> np.ndarray:
    """One array from an .npy stream (e.g. a gzip'ed file, whose size is known only once read): the header is
    checked as the module says, then exactly the declared bytes are read."""
    shape, fortran, dtype = _header(f, where)
    nbytes = _nbytes(shape, dtype)
    _check_memory(nbytes, where)
    buf = bytearray(nbytes)
    got = 0
    view = memoryview(buf)
    while got < nbytes:
        n = f.readinto(view[got:])  # type: ignore[attr-defined]
        if not n:
            break
        got += n
    if got != nbytes:
        raise DatasetError(f"{where}: its header declares {nbytes:,} bytes of data; the file holds {got:,}")
    return np.frombuffer(buf, dtype=dtype).reshape(shape, order="F" if fortran else "C")

