"""The NumPy reader (issue 44, items 5 and 7): headers checked before data, no pickles, one line each."""

import gzip
import io
import zipfile

import numpy as np
import pytest

from qdffdt_bench.data.npy_io import read_npy_stream, read_npz
from qdffdt_bench.util.errors import DatasetError


def header_only(shape, dtype=np.float32) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": np.lib.format.dtype_to_descr(np.dtype(dtype)),
                                               "fortran_order": False, "shape": shape})
    return buf.getvalue()


def one_line(exc, *says):
    text = str(exc.value)
    assert "\n" not in text
    for s in says:
        assert s in text, text


def test_arrays_come_back_as_written(tmp_path):
    a, b = np.arange(12, dtype=np.float32).reshape(3, 4), np.asfortranarray(np.arange(6.0).reshape(2, 3))
    np.savez_compressed(tmp_path / "x.npz", a=a, b=b, s=np.array("text"))
    got = read_npz(tmp_path / "x.npz")
    assert set(got) == {"a", "b", "s"} and np.array_equal(got["a"], a) and np.array_equal(got["b"], b)
    buf = io.BytesIO()
    np.save(buf, b)
    buf.seek(0)
    assert np.array_equal(read_npy_stream(buf, "b.npy"), b)


def test_a_header_declaring_a_trillion_elements_is_refused_before_any_allocation(tmp_path):
    path = tmp_path / "huge.npz"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("x.npy", header_only((10**12,)))
    assert path.stat().st_size < 1000
    with pytest.raises(DatasetError) as exc:
        read_npz(path)
    one_line(exc, str(path), "array 'x.npy'", "declares shape (1000000000000,)", "the member holds 0")
    gz = tmp_path / "huge.npy.gz"
    with gzip.open(gz, "wb") as f:
        f.write(header_only((10**12, 8)))
    with gzip.open(gz, "rb") as f, pytest.raises(DatasetError) as exc:
        read_npy_stream(f, str(gz))
    one_line(exc, str(gz), "GiB, more than the", "refused before reading")


def test_object_arrays_and_non_arrays_are_refused_unread(tmp_path):
    np.savez(tmp_path / "obj.npz", x=np.array([{"a": 1}, None], dtype=object))  # pickled members
    with pytest.raises(DatasetError) as exc:
        read_npz(tmp_path / "obj.npz")
    one_line(exc, "array 'x.npy'", "dtype object", "never loaded")
    with zipfile.ZipFile(tmp_path / "odd.npz", "w") as z:
        z.writestr("payload.pkl", b"\x80\x04K\x01.")
    with pytest.raises(DatasetError) as exc:
        read_npz(tmp_path / "odd.npz")
    one_line(exc, "array 'payload.pkl'", "not an .npy member")
    (tmp_path / "short.npy").write_bytes(header_only((4,)) + b"\0" * 8)  # declares 16 bytes, holds 8
    with open(tmp_path / "short.npy", "rb") as f, pytest.raises(DatasetError) as exc:
        read_npy_stream(f, "short.npy")
    one_line(exc, "declares 16 bytes", "holds 8")
    (tmp_path / "text.npz").write_text("not a zip")
    with pytest.raises(DatasetError) as exc:
        read_npz(tmp_path / "text.npz")
    one_line(exc, "not a readable .npz")


def test_links_and_fifos_are_not_read(tmp_path):
    import os

    np.savez(tmp_path / "real.npz", a=np.zeros(2))
    (tmp_path / "link.npz").symlink_to(tmp_path / "real.npz")
    os.mkfifo(tmp_path / "fifo.npz")
    for name in ("link.npz", "fifo.npz"):
        with pytest.raises(DatasetError) as exc:
            read_npz(tmp_path / name)
        one_line(exc, "not a regular file")
