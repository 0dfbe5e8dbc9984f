"""``occmatch._npz``: every array header is checked before any array data is read."""

from __future__ import annotations

import os
import threading

import numpy as np
import pytest

from occmatch._npz import ArchiveError, open_arrays
from tests.npz_files import npy_bytes, write_zeros_member, write_zip


def test_npy_declaring_more_than_the_file_is_refused(tmp_path):
    # before: np.load allocated the declared 56 TB and raised numpy's MemoryError
    path = tmp_path / "bomb.npy"
    path.write_bytes(npy_bytes((10**12, 7), data=bytes(64)))
    with pytest.raises(ArchiveError, match=r"declares shape \(1000000000000, 7\) float64") as e:
        open_arrays(path)
    assert "64 bytes" in str(e.value) and e.value.field is None


def test_stored_member_declaring_more_than_it_holds_is_refused(tmp_path):
    path = write_zip(
        tmp_path / "a.npz",
        {"ok": npy_bytes((2,), data=bytes(16)), "big": npy_bytes((10**9, 3), data=bytes(8))},
    )
    with pytest.raises(ArchiveError, match="stored member holds only 8 bytes") as e:
        open_arrays(path)
    assert e.value.field == "big" and "'big'" in str(e.value)
    with open_arrays(path, ["ok"]) as arrays:  # only the arrays asked for are checked
        assert arrays.names == ["ok", "big"] and list(arrays.headers) == ["ok"]
        assert arrays.read("ok").tolist() == [0.0, 0.0]
        with pytest.raises(KeyError, match="big"):
            arrays.read("big")


def test_compressed_members_are_capped_together(tmp_path):
    path = tmp_path / "z.npz"
    np.savez_compressed(path, a=np.zeros(1000), b=np.zeros(1000))
    with open_arrays(path, max_bytes=16000) as arrays:
        assert arrays.headers["a"].compressed and arrays.headers["b"].nbytes == 8000
    with pytest.raises(ArchiveError, match=r"more than the limit of 15999 \(raise it with X\)"):
        open_arrays(path, max_bytes=15999, raise_with="X")
    with pytest.raises(ArchiveError) as e:
        open_arrays(path, max_bytes=15999)
    assert e.value.field == "b"
    with pytest.raises(ValueError, match="max_bytes must be positive"):
        open_arrays(path, max_bytes=0)
    with pytest.raises(TypeError, match="max_bytes must be an integer"):
        open_arrays(path, max_bytes=1.5)


def test_a_deflated_bomb_is_refused_without_decompressing_it(tmp_path):
    import tracemalloc

    path = write_zeros_member(tmp_path / "bomb.npz", "x", (1_000_000, 7))
    assert path.stat().st_size < 200_000
    tracemalloc.start()
    try:
        with pytest.raises(ArchiveError, match="limit"):
            open_arrays(path, max_bytes=10**6)
        with open_arrays(path) as arrays:
            assert arrays.headers["x"].shape == (1_000_000, 7)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 5_000_000  # the 56 MB array was never made


@pytest.mark.parametrize(
    ("data", "needle"),
    [
        (b"", "it is empty"),
        (bytes(range(7, 71)), "not an .npz or .npy"),
        (b"observations,actions\n0.1,0.2\n", "starts with b'observ'"),
        (b"PK\x03\x04 but not a zip", "not a readable .npz archive"),
        (b"\x93NUMPY\x01\x00\xff\xff{", "unreadable .npy header"),
        (npy_bytes((-3, 2), data=b""), "negative dimension"),
        (npy_bytes((2,), dtype=object, data=bytes(16)), "Python objects"),
    ],
    ids=["empty", "random", "text", "bad zip", "bad header", "negative", "objects"],
)
def test_what_is_not_an_archive_gets_our_message(tmp_path, data, needle):
    path = tmp_path / "x.npz"
    path.write_bytes(data)
    with pytest.raises(ArchiveError) as e:
        open_arrays(path)
    assert needle in str(e.value) and "allow_pickle" not in str(e.value)


def test_version_2_headers_are_read_and_truncated_data_is_an_archive_error(tmp_path):
    path = tmp_path / "v2.npy"
    path.write_bytes(npy_bytes((3,), version=(2, 0), data=np.arange(3.0).tobytes()))
    with open_arrays(path) as arrays:
        assert arrays.is_npy and arrays.read("array").tolist() == [0.0, 1.0, 2.0]
    good = tmp_path / "good.npz"
    np.savez_compressed(good, a=np.random.default_rng(0).normal(size=5000))
    raw = bytearray(good.read_bytes())
    raw[200:300] = bytes(100)  # corrupt the deflated data, keep the directory
    bad = tmp_path / "bad.npz"
    bad.write_bytes(bytes(raw))
    with pytest.raises(ArchiveError) as e, open_arrays(bad) as arrays:
        arrays.read("a")
    assert e.value.field == "a"


def test_only_regular_files_are_opened(tmp_path):
    with pytest.raises(ArchiveError, match="does not exist"):
        open_arrays(tmp_path / "none.npz")
    with pytest.raises(ArchiveError, match="is a directory"):
        open_arrays(tmp_path)
    if not hasattr(os, "mkfifo"):
        pytest.skip("no FIFOs here")
    fifo = tmp_path / "fifo.npz"
    os.mkfifo(fifo)
    errors = []

    def attempt():
        try:
            open_arrays(fifo)
        except ArchiveError as exc:
            errors.append(str(exc))

    # before: np.load blocked forever opening the FIFO, waiting for a writer
    t = threading.Thread(target=attempt, daemon=True)
    t.start()
    t.join(10)
    if t.is_alive():  # release the blocked reader before failing
        os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
        t.join(5)
        pytest.fail("opening a FIFO blocked")
    assert errors and "not a regular file" in errors[0]
